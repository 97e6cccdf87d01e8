"""Loader for ``params_data/estimator.toml``: the ground-pose estimator's tuning as a frozen value.

Same rules as :mod:`foundation.params` (whose validation helpers it reuses): the file carries a
``version``, every key is checked against a schema with its unit and range, and an unknown key,
a missing key or an out-of-range value raises :class:`foundation.params.ParamsError` naming the
file and the key. Angles are degrees in the file and radians in the loaded value (``*_deg`` ->
``*_rad``, ``*_deg_s`` -> ``*_rad_s``, ``*_deg_s2_per_rt_hz`` -> ``*_rad_s2_per_rt_hz``,
``*_deg_per_rt_m`` -> ``*_rad_per_rt_m``); everything else is SI as written.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from foundation.params import _Choice, _Num, _read_toml, _section, _top, default_params_dir

__all__ = ["AttitudeNoise", "EstimatorParams", "ExternalNoise", "ForwardParams", "GatingParams", "InitialSigma",
           "OdometryNoise", "ProcessNoise", "load_estimator"]


@dataclass(frozen=True)
class ProcessNoise:
    """Continuous white acceleration driving the constant-velocity model: square roots of the
    spectral densities (the velocity's sigma grows by this much per square root of a second)."""

    accel_noise_m_s2_per_rt_hz: float
    yaw_accel_noise_rad_s2_per_rt_hz: float


@dataclass(frozen=True)
class InitialSigma:
    """One-sigma uncertainty of the starting state."""

    xy_sigma_m: float
    yaw_sigma_rad: float
    velocity_sigma_m_s: float
    yaw_rate_sigma_rad_s: float


@dataclass(frozen=True)
class OdometryNoise:
    """Leg-odometry noise model and fit settings (see :mod:`companion.odometry`)."""

    foot_sigma_m: float
    xy_sigma_m_per_rt_m: float       # random walk in distance walked: sigma after 1 m
    yaw_sigma_rad_per_rt_m: float
    min_stance_feet: int
    interval_s: float
    slip_gate_sigma: float


@dataclass(frozen=True)
class AttitudeNoise:
    """Noise of the flight controller's yaw and yaw rate."""

    yaw_sigma_rad: float
    yaw_rate_sigma_rad_s: float


@dataclass(frozen=True)
class ExternalNoise:
    """Noise of the external pose sources (motion capture, vision)."""

    mocap_xy_sigma_m: float
    mocap_yaw_sigma_rad: float
    vision_xy_sigma_m: float
    vision_yaw_sigma_rad: float


@dataclass(frozen=True)
class GatingParams:
    """Innovation gate, re-acquisition policy and the lateness limit."""

    gate_probability: float
    reacquire_after: int
    max_lag_s: float


@dataclass(frozen=True)
class ForwardParams:
    """How the running companion hands its estimate to the FC (``companion/ground_nav.py``)."""

    message: str            # "vision_position_estimate" or "odometry"
    rate_hz: float          # while on the ground (ArduPilot asks for 4 Hz or more)


@dataclass(frozen=True)
class EstimatorParams:
    path: str
    process: ProcessNoise
    initial: InitialSigma
    odometry: OdometryNoise
    attitude: AttitudeNoise
    external: ExternalNoise
    gating: GatingParams
    forward: ForwardParams


_PROCESS = {"accel_noise_m_s2_per_rt_hz": _Num(1e-4, 100.0),
            "yaw_accel_noise_deg_s2_per_rt_hz": _Num(1e-3, 10000.0)}
_INITIAL = {
    "xy_sigma_m": _Num(1e-4, 1000.0),
    "yaw_sigma_deg": _Num(1e-3, 360.0),
    "velocity_sigma_m_s": _Num(1e-4, 10.0),
    "yaw_rate_sigma_deg_s": _Num(1e-3, 360.0),
}
_ODOMETRY = {
    "foot_sigma_m": _Num(1e-6, 0.1),
    "xy_sigma_m_per_rt_m": _Num(0.0, 1.0),
    "yaw_sigma_deg_per_rt_m": _Num(0.0, 90.0),
    "min_stance_feet": _Num(2, 4, integer=True),
    "interval_s": _Num(0.0, 1.0),
    "slip_gate_sigma": _Num(1.0, 100.0),
}
_ATTITUDE = {"yaw_sigma_deg": _Num(1e-3, 90.0), "yaw_rate_sigma_deg_s": _Num(1e-3, 90.0)}
_EXTERNAL = {
    "mocap_xy_sigma_m": _Num(1e-6, 10.0),
    "mocap_yaw_sigma_deg": _Num(1e-4, 90.0),
    "vision_xy_sigma_m": _Num(1e-6, 10.0),
    "vision_yaw_sigma_deg": _Num(1e-4, 90.0),
}
_GATING = {
    "gate_probability": _Num(0.5, 0.999999),
    "reacquire_after": _Num(3, 10000, integer=True),
    "max_lag_s": _Num(0.0, 10.0),
}

_FORWARD = {
    "message": _Choice(("vision_position_estimate", "odometry")),
    "rate_hz": _Num(4.0, 50.0),
}

_DEG_SUFFIXES = (("_deg_s2_per_rt_hz", "_rad_s2_per_rt_hz"), ("_deg_s2", "_rad_s2"), ("_deg_s", "_rad_s"),
                 ("_deg_per_rt_m", "_rad_per_rt_m"))


def _radians(vals: dict) -> dict:
    """Turn the degree-rate keys that ``_section`` leaves alone into radians."""
    out = {}
    for key, val in vals.items():
        for deg, rad in _DEG_SUFFIXES:
            if key.endswith(deg):
                key, val = key[: -len(deg)] + rad, math.radians(val)
                break
        out[key] = val
    return out


def load_estimator(path: str | os.PathLike[str] | None = None) -> EstimatorParams:
    """Load and validate ``estimator.toml`` (default: the one in :func:`default_params_dir`).

    Raises:
        foundation.params.ParamsError: naming the file, the key and the allowed values.
    """
    path = Path(path) if path else default_params_dir() / "estimator.toml"
    data = _read_toml(path)
    _top(path, data, ("process", "initial", "odometry", "attitude", "external", "gating",
                           "forward"))

    def sec(name, schema):
        return _radians(_section(path, name, data[name], schema))

    return EstimatorParams(
        path=str(path),
        process=ProcessNoise(**sec("process", _PROCESS)),
        initial=InitialSigma(**sec("initial", _INITIAL)),
        odometry=OdometryNoise(**sec("odometry", _ODOMETRY)),
        attitude=AttitudeNoise(**sec("attitude", _ATTITUDE)),
        external=ExternalNoise(**sec("external", _EXTERNAL)),
        gating=GatingParams(**sec("gating", _GATING)),
        forward=ForwardParams(**sec("forward", _FORWARD)),
    )
