"""The paper's walking experiments, run by the companion's own program on the simulated clock.

:mod:`.config` says what one experiment is (gaits, path, trials, the robot's errors, the
companion's options), :mod:`.trial` runs one trial as a client script against the lockstep
runner (:mod:`mav_sim_stub.lockstep`), :mod:`.metrics` defines the error and the paper's
overall figures, :mod:`.report` writes the tables and plots, :mod:`.run` runs whole
experiments, variants side by side and rotor-assist sweeps.
"""

from .config import (
    ASSIST_SUFFIX,
    CLOSED_LOOP_MODES,
    DEFAULT_VARIANTS,
    GAITS,
    PAPER,
    PATHS,
    POSE_SOURCES,
    TARGETS,
    VARIANTS,
    ExperimentConfig,
    ExperimentError,
    experiment_gait_params,
    reference_path,
    split_variant,
    variant_config,
    variant_label,
)
from .metrics import assist_summary, overall, path_errors, planned_path_error
from .report import comparison_markdown, results_markdown
from .run import run_comparison, run_experiment
from .trial import TrialResult, run_trial

__all__ = ["ASSIST_SUFFIX", "CLOSED_LOOP_MODES", "DEFAULT_VARIANTS", "GAITS", "PAPER", "PATHS", "POSE_SOURCES",
           "TARGETS", "VARIANTS", "ExperimentConfig", "ExperimentError", "TrialResult", "assist_summary",
           "comparison_markdown", "experiment_gait_params", "overall", "path_errors", "planned_path_error",
           "reference_path", "results_markdown", "run_comparison", "run_experiment", "run_trial", "split_variant",
           "variant_config", "variant_label"]
