"""Hip-yaw zero calibration from a body-shift routine, the estimator's pose and the encoders.

The principle: a foot that stays on the ground stays where it is in the world. Its world
position is the body pose (the estimator's north, east and yaw, fused from an external pose,
leg odometry and the FC's yaw; roll and pitch from the FC) composed with the forward kinematics
of the joint angles. If a joint's zero is off, the kinematics put the foot in the wrong place in
the body frame, by an error that turns with the joint, so the "fixed" foot appears to move as
the body moves over it. :func:`identify_hip_yaw` finds the per-leg hip-yaw corrections that
make the four feet stand still (nonlinear least squares, ``scipy.optimize.least_squares``),
with the standard error of each from the fit's Jacobian and residual.

Why a routine of slow body shifts on four feet (:data:`ROUTINE_POSES`), not the trot itself:
in the trot the stance feet creep (in the MuJoCo model, a median 20 mm/s in stance, up to 9 cm
over one stance), while a 1 deg hip-yaw error moves the apparent foot by 2-4 mm over a stance;
fitting a walk recovered one diagonal pair within 0.15 deg and the other only within 2-3 deg.
With all four feet loaded and the body moving slowly between held poses, the feet stay within
1-3 mm and each held pose is averaged over ``average_s`` (mocap, estimator and encoders
together), which brings every leg within a few tenths of a degree. The routine ends where it
began (back on the standing pose), so on the robot it needs no room.

What it does not identify: hip-pitch and knee zeros. They enter mostly through the feet's
height, which is confounded with the servos' load sag and the foot's contact geometry (a fit of
all twelve joints in the MuJoCo model put a common +4 deg on every hip pitch and -4 deg on every
knee, which is not in the model's errors); they are left as they are.

Bad input raises :class:`CalibrationError` (a :class:`foundation.errors.MorphoGearError`): too
few holds, a fit that does not converge, a correction whose standard error is above
``max_sigma_deg`` (not observable from this data) or beyond the calibration file's range.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.odometry import level_rotation
from foundation.params import (
    CALIBRATION_LIMIT_DEG,
    LEG_JOINTS,
    ParamsError,
    calibration_toml,
    check_params_writable,
    load_calibration,
)
from modes.calibrate.routine import (
    ROUTINE_POSES,
    CalibrationError,
    RoutinePlan,
    RoutineTiming,
    routine_feet,
)
from modes.walk.kinematics import LegKinematics

__all__ = ["ROUTINE_POSES", "CalibrationError", "Hold", "HoldAverager", "HipYawFit", "RoutinePlan",
           "RoutineTiming", "combine", "feet_world_m", "identify_hip_yaw", "routine_feet", "write_calibration"]


class HoldAverager:
    """Collects samples (joints with the calibration in use, the estimator's pose, the FC's
    roll and pitch) inside a plan's hold windows and averages each window into a :class:`Hold`."""

    def __init__(self, windows: list[tuple[float, float]]):
        self.windows = list(windows)
        self._rows: list[list[np.ndarray]] = [[] for _ in self.windows]

    def add(self, time_s: float, joints_rad: np.ndarray, north_m: float, east_m: float, yaw_rad: float,
            roll_rad: float, pitch_rad: float) -> bool:
        """Add one sample taken ``time_s`` after the routine's start; True if a window took it."""
        taken = False
        for i, (a, b) in enumerate(self.windows):
            if a <= time_s <= b:
                self._rows[i].append(np.concatenate([np.ravel(joints_rad), [north_m, east_m, yaw_rad,
                                                                             roll_rad, pitch_rad]]))
                taken = True
        return taken

    def counts(self) -> list[int]:
        return [len(r) for r in self._rows]

    def holds(self, min_samples: int = 1) -> list[Hold]:
        """One Hold per window with at least ``min_samples`` samples (yaw averaged on the circle)."""
        out = []
        for rows in self._rows:
            if len(rows) < min_samples:
                continue
            a = np.array(rows)
            r = a.mean(axis=0)
            yaw = math.atan2(float(np.mean(np.sin(a[:, 14]))), float(np.mean(np.cos(a[:, 14]))))
            out.append(Hold(r[:12].reshape(4, 3), float(r[12]), float(r[13]), yaw, float(r[15]), float(r[16])))
        return out


@dataclass(frozen=True)
class Hold:
    """One held pose, averaged: measured joints (4, 3) rad with the calibration in use applied,
    the estimator's planar pose (NED m, yaw rad) and the FC's roll and pitch (rad)."""

    joints_rad: np.ndarray
    north_m: float
    east_m: float
    yaw_rad: float
    roll_rad: float
    pitch_rad: float


def feet_world_m(kin: LegKinematics, holds: list[Hold], hip_yaw_rad: np.ndarray) -> np.ndarray:
    """Horizontal world positions (K, 4, 2) of the feet at each hold, with ``hip_yaw_rad`` (4,)
    added to the measured hip yaws."""
    off = np.zeros((len(kin.names), 3))
    off[:, 0] = hip_yaw_rad
    out = np.zeros((len(holds), len(kin.names), 2))
    for k, h in enumerate(holds):
        f = kin.fk(h.joints_rad + off) @ level_rotation(h.roll_rad, h.pitch_rad).T
        c, s = math.cos(h.yaw_rad), math.sin(h.yaw_rad)
        out[k, :, 0] = h.north_m + c * f[:, 0] - s * f[:, 1]
        out[k, :, 1] = h.east_m + s * f[:, 0] + c * f[:, 1]
    return out


def _spread_m(world: np.ndarray) -> float:
    """RMS distance of each foot from its mean world position over the holds."""
    return float(np.sqrt(np.mean(np.sum((world - world.mean(axis=0)) ** 2, axis=-1))))


def _where_feet_moved(names, resid: np.ndarray) -> str:
    """What the fit could not explain (``resid`` (K, 4, 2) m, each foot about its mean), in
    words: the RMS, the foot that moved most and the hold where it was furthest off. A foot
    that slipped, or a pose source that jumped, shows as one foot or one hold well above the rest."""
    per_foot = np.sqrt(np.mean(np.sum(resid ** 2, axis=-1), axis=0))
    i = int(np.argmax(per_foot))
    k = int(np.argmax(np.linalg.norm(resid[:, i], axis=-1)))
    return (f"feet spread {math.sqrt(float(np.mean(np.sum(resid ** 2, axis=-1)))) * 1e3:.2f} mm RMS after the fit, "
            f"most {names[i]} {per_foot[i] * 1e3:.2f} mm (furthest at hold {k}: "
            f"{float(np.linalg.norm(resid[k, i])) * 1e3:.2f} mm)")


@dataclass(frozen=True)
class HipYawFit:
    """What :func:`identify_hip_yaw` found: corrections to add to the hip-yaw zeros (4,) rad, their
    standard errors, and the feet's RMS world spread before and after (m)."""

    correction_rad: np.ndarray
    sigma_rad: np.ndarray
    spread_before_m: float
    spread_after_m: float
    holds: int
    iterations: int


def identify_hip_yaw(kin: LegKinematics, holds: list[Hold], *, max_sigma_deg: float = 0.5) -> HipYawFit:
    """The hip-yaw corrections that keep every foot in one place over the holds.

    Raises:
        CalibrationError: fewer than 6 holds, non-finite data, a fit that does not converge, a
            standard error above ``max_sigma_deg``, or a correction beyond the file's limit.
    """
    if len(holds) < 6:
        raise CalibrationError(f"{len(holds)} held poses; the fit needs at least 6", retryable=True)
    for k, h in enumerate(holds):
        vals = np.concatenate([np.ravel(h.joints_rad), [h.north_m, h.east_m, h.yaw_rad, h.roll_rad, h.pitch_rad]])
        if not np.all(np.isfinite(vals)):
            raise CalibrationError(f"hold {k}: non-finite joints or pose")
    n = len(kin.names)

    def resid(x):
        w = feet_world_m(kin, holds, x)
        return (w - w.mean(axis=0)).ravel()

    before = _spread_m(feet_world_m(kin, holds, np.zeros(n)))
    from scipy.optimize import least_squares  # the fit's alone: the routine's plan needs none of it

    sol = least_squares(resid, np.zeros(n), x_scale=math.radians(1.0), xtol=1e-10, ftol=1e-12)
    if not sol.success:
        raise CalibrationError(f"the fit did not converge: {sol.message}")
    dof = sol.fun.size - n
    s2 = float(sol.fun @ sol.fun) / max(dof, 1)
    try:
        cov = s2 * np.linalg.inv(sol.jac.T @ sol.jac)
    except np.linalg.LinAlgError:
        raise CalibrationError("the hip yaws are not observable from these poses (singular fit)") from None
    sigma = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    worst = int(np.argmax(sigma))
    if not np.all(np.isfinite(sigma)) or sigma[worst] > math.radians(max_sigma_deg):
        raise CalibrationError(f"leg {kin.names[worst]} hip yaw not determined: standard error "
                               f"{math.degrees(sigma[worst]):.2f} deg > {max_sigma_deg:g} deg; "
                               f"{_where_feet_moved(kin.names, sol.fun.reshape(len(holds), n, 2))}", retryable=True)
    big = int(np.argmax(np.abs(sol.x)))
    if abs(sol.x[big]) > math.radians(CALIBRATION_LIMIT_DEG):
        raise CalibrationError(f"leg {kin.names[big]} hip yaw correction {math.degrees(sol.x[big]):.2f} deg is "
                               f"beyond +-{CALIBRATION_LIMIT_DEG} deg: a horn off its spline tooth, not a zero")
    after = _spread_m(feet_world_m(kin, holds, sol.x))
    return HipYawFit(sol.x.copy(), sigma, before, after, len(holds), int(sol.nfev))


def combine(current_rad: np.ndarray, current_sigma_rad: float, fit: HipYawFit) -> tuple[np.ndarray, float]:
    """The new hip-yaw zeros (4,) and their sigma: the current ones (known to
    ``current_sigma_rad``) and this fit's measurement of what is left, weighed by their
    variances (a scalar Kalman update per leg). A first calibration from zeros set by eye (1
    deg) takes almost all of the fit; a repeat takes about half of its (noisy) correction
    instead of chasing the noise, and the sigma shrinks with every run."""
    p = current_sigma_rad ** 2
    r = fit.sigma_rad ** 2
    gain = p / (p + r)
    new = np.asarray(current_rad, dtype=float) + gain * fit.correction_rad
    sigma = float(np.sqrt(np.max(p * r / (p + r))))
    return new, sigma


def write_calibration(path: str | os.PathLike[str], offsets_rad: np.ndarray, leg_names: tuple[str, ...], *,
                      source: str, method: str, hip_yaw_sigma_rad: float, comment: str = "",
                      now: float | None = None) -> Path | None:
    """Write ``calibration.toml`` at ``path``, keeping the previous file as
    ``calibration.toml.bak-YYYYmmdd-HHMMSS`` (UTC). The new text is written to a temporary file
    beside it and loaded back through :func:`foundation.params.load_calibration` before it
    replaces anything, so a bad value never lands half-way. Returns the backup path (None if
    there was no previous file).

    Raises:
        CalibrationError: the offsets would not validate (shape, range) or the write failed.
    """
    path = Path(path)
    try:
        check_params_writable(path.parent)
    except ParamsError as exc:
        raise CalibrationError(f"nothing written: {exc}") from None
    offsets = np.asarray(offsets_rad, dtype=float)
    if offsets.shape != (len(leg_names), len(LEG_JOINTS)):
        raise CalibrationError(f"offsets must be ({len(leg_names)}, 3), got {offsets.shape}")
    stamp = time.gmtime(time.time() if now is None else now)
    created = time.strftime("%Y-%m-%dT%H:%M:%SZ", stamp)
    if not (math.isfinite(hip_yaw_sigma_rad) and hip_yaw_sigma_rad > 0):
        raise CalibrationError(f"hip_yaw_sigma_rad must be positive, got {hip_yaw_sigma_rad!r}")
    text = calibration_toml(offsets, leg_names, source=source, created_utc=created, method=method,
                            hip_yaw_sigma_rad=hip_yaw_sigma_rad, comment=comment)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        try:
            load_calibration(tmp, leg_names)
        except ParamsError as exc:
            raise CalibrationError(f"the new calibration does not validate, nothing written: {exc}") from None
        backup = None
        if path.exists():
            backup = path.with_name(f"{path.name}.bak-{time.strftime('%Y%m%d-%H%M%S', stamp)}")
            k = 1
            while backup.exists():
                backup = path.with_name(f"{path.name}.bak-{time.strftime('%Y%m%d-%H%M%S', stamp)}-{k}")
                k += 1
            shutil.copy2(path, backup)
        os.replace(tmp, path)
        return backup
    except OSError as exc:
        raise CalibrationError(f"cannot write {path}: {exc}") from None
    finally:
        if tmp.exists():
            tmp.unlink()
