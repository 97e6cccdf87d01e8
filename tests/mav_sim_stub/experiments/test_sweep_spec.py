"""Sweep specs without physics: dotted keys, grid and random points, errors that name the file
and the key, the pools' error reporting."""

from __future__ import annotations

import pytest

from mav_sim_stub.experiments.pool import LocalPool, PoolError, TaskFailed
from mav_sim_stub.experiments.sweep import SweepError, SweepSpec


def _spec(tmp_path, text: str, name: str = "s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_grid_is_the_product_of_its_lists_and_sets_config_and_gait_params(tmp_path):
    p = _spec(tmp_path, """
version = 1
[fixed]
experiment.gaits = ["trot"]
experiment.trials = 2
gait.trot.cycle_s = 3.0
[grid]
experiment.backlash_deg = [0.0, 1.0]
experiment.seed = [0, 1, 2]
""")
    spec = SweepSpec.load(p)
    points = spec.points()
    assert spec.mode == "grid" and spec.varied == ("experiment.backlash_deg", "experiment.seed")
    assert len(points) == 6 and len({pt.id for pt in points}) == 6
    assert [(pt.config.backlash_deg, pt.config.seed) for pt in points][:3] == [(0.0, 0), (0.0, 1), (0.0, 2)]
    assert all(pt.gait_params.trot.cycle_s == 3.0 and pt.config.gaits == ("trot",) for pt in points)
    # the experiment's standing angle, not gait.toml's, is what the point walks with
    assert all(pt.gait_params.common.theta1_init_rad == pytest.approx(0.5235987756) for pt in points)
    assert sum(len(pt.tasks()) for pt in points) == 12
    # ids hash what is simulated: the same spec gives the same ids
    assert [pt.id for pt in SweepSpec.load(p).points()] == [pt.id for pt in points]


def test_random_points_are_drawn_in_range_and_repeat_for_the_seed(tmp_path):
    p = _spec(tmp_path, """
version = 1
[random]
samples = 12
seed = 4
experiment.hip_yaw_zero_sigma_deg = {uniform = [0.5, 2.0]}
experiment.servo_saturation_error_deg = {log_uniform = [1.0, 8.0]}
experiment.seed = {int = [0, 3]}
experiment.terrain = {choice = ["plane", "bumps"]}
""")
    a = SweepSpec.load(p).assignments()
    assert a == SweepSpec.load(p).assignments()
    assert len(a) == 12
    assert all(0.5 <= x["experiment.hip_yaw_zero_sigma_deg"] <= 2.0 for x in a)
    assert all(1.0 <= x["experiment.servo_saturation_error_deg"] <= 8.0 for x in a)
    assert {x["experiment.seed"] for x in a} <= {0, 1, 2, 3} and len({x["experiment.seed"] for x in a}) > 1
    assert {x["experiment.terrain"] for x in a} == {"plane", "bumps"}
    other = SweepSpec.load(_spec(tmp_path, p.read_text().replace("seed = 4", "seed = 5"), "t.toml")).assignments()
    assert other != a


def test_a_spec_names_its_robot_relative_to_itself_and_the_varied_keys_change_it(tmp_path):
    from pathlib import Path

    from foundation.params import bundled_params_dir

    (tmp_path / "robots").mkdir()
    text = (bundled_params_dir() / "sim_robot.toml").read_text()
    (tmp_path / "robots" / "mine.toml").write_text(text.replace("saturation_error_deg = ", "saturation_error_deg = 7.5 #", 1))
    spec = SweepSpec.load(_spec(tmp_path, """
version = 1
robot = "robots/mine.toml"
[fixed]
experiment.trials = 1
[grid]
experiment.seed = [0]
experiment.backlash_deg = [0.0, 0.5]
"""))
    points = spec.points()
    assert Path(spec.robot) == tmp_path / "robots" / "mine.toml"
    assert all(pt.config.servo_saturation_error_deg == pytest.approx(7.5) for pt in points)
    assert [pt.config.backlash_deg for pt in points] == [0.0, 0.5]
    assert "mine.toml" in spec.base_point().config.sim_robot_label()
    # the same experiment on the params folder's robot is another point
    plain = SweepSpec.load(_spec(tmp_path, "version = 1\n[grid]\nexperiment.seed = [0]\n", "p.toml")).points()[0]
    assert plain.id != spec.base_point().id
    for bad, words in (('robot = "robots/none.toml"', "file not found"), ("robot = 3", "expected the path"),
                       ('robot = "s.toml"', "unknown section")):
        with pytest.raises(SweepError) as exc:
            SweepSpec.load(_spec(tmp_path, f"version = 1\n{bad}\n[grid]\nexperiment.seed = [0]\n", "b.toml"))
        assert "robot" in str(exc.value) and words in str(exc.value)


@pytest.mark.parametrize("text, key, words", [
    ("[grid]\nexperiment.bogus = [1]", "grid.experiment.bogus", "unknown experiment field"),
    ("[grid]\ngait.trot.cycle_ms = [1.0]", "gait.trot.cycle_ms", "wrong unit"),
    ("[grid]\ngait.trot.cycle_s = [100.0]", "gait.trot.cycle_s", "outside the allowed range"),
    ("[grid]\ngait.common.theta1_init_deg = [20]", "grid.gait.common.theta1_init_deg", "experiment.theta1_init_deg"),
    ("[grid]\nrobot.mass_kg = [9]", "grid.robot.mass_kg", "starts with experiment."),
    ("[grid]\nexperiment.seed = 3", "grid.experiment.seed", "non-empty list"),
    ("[random]\nsamples = 2\nexperiment.seed = {normal = [0, 1]}", "random.experiment.seed", "expected one of"),
    ("[random]\nsamples = 2\nexperiment.backlash_deg = {uniform = [2, 1]}", "random.experiment.backlash_deg", "low <= high"),
    ("[random]\nsamples = 0\nexperiment.seed = {int = [0, 1]}", "random.samples", ">= 1"),
    ("[grid]\nexperiment.backlash_deg = [-1.0]", "experiment.backlash_deg", "backlash_deg must be >= 0"),
    ("[fixed]\nexperiment.gaits = ['trot', 'canter']\n[grid]\nexperiment.path = ['right-angle']",
     "experiment.gaits, experiment.path", "right-angle path is walked with the trot only"),
    ("[fixed]\nexperiment.seed = 1\n[grid]\nexperiment.seed = [1]", "experiment.seed", "both fixed and varied"),
    ("[grid]\nexperiment.seed = [1]\n[random]\nsamples = 1", None, "exactly one of [grid] and [random]"),
    ("[sweep]\nx = 1", "sweep", "unknown table"),
])
def test_bad_specs_name_the_file_and_the_key(tmp_path, text, key, words):
    p = _spec(tmp_path, "version = 1\n" + text)
    with pytest.raises(SweepError) as exc:
        SweepSpec.load(p)
    assert str(p) in str(exc.value) and words in str(exc.value)
    if key:
        assert key in str(exc.value)


def test_unreadable_specs(tmp_path):
    with pytest.raises(SweepError, match="no such file"):
        SweepSpec.load(tmp_path / "missing.toml")
    with pytest.raises(SweepError, match="not valid TOML"):
        SweepSpec.load(_spec(tmp_path, "version = 1\n[grid\n"))
    with pytest.raises(SweepError, match="version"):
        SweepSpec.load(_spec(tmp_path, "version = 2\n[grid]\nexperiment.seed = [0]", "v.toml"))


def _boom(x):
    if x == 2:
        raise ValueError("two is right out")
    return x * 10


def test_local_pool_returns_every_outcome_and_reports_what_raised():
    with LocalPool(2) as pool:
        got = dict(pool.run(_boom, [1, 2, 3]))
    assert got[1] == 10 and got[3] == 30
    assert isinstance(got[2], TaskFailed) and "ValueError: two is right out" in got[2].error
    assert "_boom" in got[2].traceback
    with pytest.raises(PoolError):
        LocalPool(0)
