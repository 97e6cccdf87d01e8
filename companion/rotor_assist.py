"""Rotor assist while walking, real time: the companion's side of GUIDED_NOGPS + SET_ATTITUDE_TARGET.

:class:`RotorAssistController` runs in the router's loop thread (``router.call_every``); the
body's executor calls :meth:`set` with the supervisor's ``SetRotorAssist`` actions and the
leg loop asks :meth:`ready` before it starts a gait. On ``set(f > 0)`` it

1. reads the FC's current values of the ``[fc]`` params of ``params_data/assist.toml``
   (PARAM_REQUEST_READ), then sets the walking values (PARAM_SET: GUID_OPTIONS bit 3 so the
   thrust field is a thrust fraction, MOT_SPIN_MIN, the roll/pitch attitude gains),
2. switches the FC to GUIDED_NOGPS (DO_SET_MODE) and arms it (COMPONENT_ARM_DISARM), each
   repeated every 0.5 s until the FC's HEARTBEAT shows it,
3. streams SET_ATTITUDE_TARGET to 1/1 at ``stream_rate_hz``: level at the FC's current yaw,
   thrust ramping 0 -> :func:`modes.stabilise.assist.thrust_fraction` over ``spin_up_s``;
   :meth:`ready` is True once the ramp holds.

``set(0)`` ramps down over ``spin_down_s``, sends thrust 0, disarms (only if it armed the FC
itself) and restores the FC params it changed. ``set(0, cut=True)`` (failsafe) sends thrust 0
and disarms at once. The thrust sent is checked against ``lift_cap_weight_fraction`` (< 1) on
every message: a value above it raises instead of reaching the FC. If the FC does not enter
GUIDED_NOGPS or arm within ``engage_timeout_s``, :attr:`failure` says why (the walk waiting for
it then fails with that reason) and the controller stands down.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.ardupilot import CopterMode
from foundation.assist_params import AssistParams
from modes.stabilise.assist import (
    GRAVITY_M_S2,
    AssistError,
    AssistRamp,
    level_quaternion,
    thrust_fraction,
)

log = logging.getLogger(__name__)

MODE_GUIDED_NOGPS = int(CopterMode.GUIDED_NOGPS)
RETRY_S = 0.5


class RotorAssistController:
    """See the module docstring.

    Args:
        params: validated ``params_data/assist.toml``.
        mass_kg, rotor_count, max_thrust_n: the robot's (params_data/robot.toml) for the thrust.
        send: sends one pymavlink message built with ``mav`` (the component's encoder) to the FC.
        mav: the component's MAVLink encoder (source 1/191).
        telemetry: () -> the latest :class:`companion.supervisor.FcTelemetry` or None.
        engage_timeout_s: how long the FC may take to switch mode and arm.
    """

    def __init__(self, params: AssistParams, *, mass_kg: float, rotor_count: int, max_thrust_n: float,
                 send: Callable, mav, telemetry: Callable, fc_sysid: int = 1, fc_compid: int = 1,
                 engage_timeout_s: float = 4.0, clock: Callable[[], float] = time.monotonic):
        self.params = params
        self._weight = dict(mass_kg=mass_kg, rotor_count=rotor_count, max_thrust_n=max_thrust_n)
        self._cap_thrust = params.lift_cap_weight_fraction * mass_kg * GRAVITY_M_S2 / (rotor_count * max_thrust_n)
        self.send = send
        self.mav = mav
        self.telemetry = telemetry
        self.fc_sysid, self.fc_compid = fc_sysid, fc_compid
        self.engage_timeout_s = engage_timeout_s
        self.clock = clock
        self.ramp = AssistRamp(params.spin_up_s, params.spin_down_s)
        self.state = "off"          # off | reading | engaging | on | down | disarming
        self.target = 0.0
        self.failure = ""
        self.we_armed = False
        self.sent_targets = 0
        self.last_thrust = 0.0
        self._t_state = 0.0
        self._t_retry = -1e9
        self._t_arm = -1e9
        self._saved: dict[str, float] = {}
        self._changed = False

    # ---- from the executor (router thread) --------------------------------------------------

    def set(self, weight_fraction: float, cut: bool = False) -> None:
        """Spin up to / ramp to ``weight_fraction``, or spin down (0); ``cut`` = at once.

        Raises:
            AssistError: a fraction above ``max_weight_fraction`` (nothing is sent).
        """
        now = self.clock()
        if weight_fraction > 0 and not cut:
            thrust_fraction(weight_fraction, **self._weight, max_weight_fraction=self.params.max_weight_fraction)
            self.target, self.failure = float(weight_fraction), ""
            if self.state in ("on", "down"):
                self.ramp.spin_up(self.target, now)
                self.state = "on"
            elif self.state in ("off", "disarming"):
                self._enter("reading" if not self._changed else "engaging", now)
            return
        self.target = 0.0
        if cut:
            self.ramp.cut()
            if self.state != "off":
                self._attitude(0.0)
                self._disarm()
                self._enter("disarming", now)
            return
        if self.state == "on":
            self.ramp.spin_down(now)
            self._enter("down", now)
        elif self.state in ("reading", "engaging"):
            self._stand_down(now)

    def ready(self) -> bool:
        """True while the rotors carry the target fraction (the gait may start)."""
        return self.state == "on" and self.ramp.phase == "hold"

    @property
    def engaged(self) -> bool:
        return self.target > 0

    # ---- FC messages (router thread) -------------------------------------------------------

    def on_fc_message(self, msg) -> None:
        if msg.get_type() == "PARAM_VALUE" and self.state == "reading":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
            if name in self.params.fc_params and name not in self._saved:
                self._saved[name] = float(msg.param_value)

    # ---- loop (router thread, stream_rate_hz) ------------------------------------------------

    def tick(self) -> None:
        """One step of the loop; an error here stands the assist down (thrust 0, disarm)."""
        try:
            self._tick()
        except Exception as exc:       # never kill the router's loop; the walk fails with this
            log.exception("rotor assist tick failed")
            self._fail(str(exc), self.clock())

    def _tick(self) -> None:
        now = self.clock()
        fc = self.telemetry()
        st = self.state
        if st == "off":
            return
        if st == "reading":
            if len(self._saved) == len(self.params.fc_params):
                for name, value in self.params.fc_params.items():
                    self._param_set(name, value)
                self._changed = True
                self._enter("engaging", now)
            elif now - self._t_retry >= RETRY_S:
                self._t_retry = now
                for name in self.params.fc_params:
                    if name not in self._saved:
                        msg = self.mav.param_request_read_encode(self.fc_sysid, self.fc_compid, name.encode(), -1)
                        self.send(msg)
            if now - self._t_state > self.engage_timeout_s:
                self._fail(f"FC did not report its params within {self.engage_timeout_s:g} s", now)
            return
        if st == "engaging":
            in_mode = fc is not None and fc.custom_mode == MODE_GUIDED_NOGPS
            if fc is not None and in_mode and fc.armed:
                self.ramp.spin_up(self.target, now)
                self._enter("on", now)
            else:
                if not in_mode and now - self._t_retry >= RETRY_S:
                    self._t_retry = now
                    self._command(176, (1.0, float(MODE_GUIDED_NOGPS)))        # DO_SET_MODE, custom
                elif in_mode and now - self._t_arm >= RETRY_S:
                    self._t_arm = now
                    self._command(400, (1.0,))                                 # arm
                    self.we_armed = True
                if now - self._t_state > self.engage_timeout_s:
                    why = "switch to GUIDED_NOGPS" if not in_mode else "arm"
                    self._fail(f"FC did not {why} within {self.engage_timeout_s:g} s", now)
                return
        if self.state in ("on", "down"):
            frac = self.ramp.fraction(now)
            self._attitude(frac * self._per_fraction())
            if self.state == "down" and self.ramp.phase == "off":
                self._attitude(0.0)
                self._disarm()
                self._enter("disarming", now)
            return
        if self.state == "disarming":
            if fc is None or not fc.armed or not self.we_armed:
                self.we_armed = False
                self._restore()
                self._enter("off", now)
            elif now - self._t_retry >= RETRY_S:
                self._disarm()
            elif now - self._t_state > self.engage_timeout_s:
                log.warning("FC still armed %.1f s after the rotor-assist disarm", now - self._t_state)

    # ---- helpers --------------------------------------------------------------------------

    def _per_fraction(self) -> float:
        w = self._weight
        return w["mass_kg"] * GRAVITY_M_S2 / (w["rotor_count"] * w["max_thrust_n"])

    def _enter(self, state: str, now: float) -> None:
        self.state, self._t_state, self._t_retry, self._t_arm = state, now, -1e9, -1e9

    def _fail(self, reason: str, now: float) -> None:
        self.failure = f"rotor assist: {reason}"
        log.warning(self.failure)
        self.target = 0.0
        self.ramp.cut()
        self._stand_down(now)

    def _stand_down(self, now: float) -> None:
        """Leave the rotors as they were found: disarm if we armed them, else restore the params."""
        if self.we_armed:
            self._disarm()
            self._enter("disarming", now)
        else:
            self._restore()
            self._enter("off", now)

    def _attitude(self, thrust: float) -> None:
        if not (math.isfinite(thrust) and 0.0 <= thrust <= self._cap_thrust + 1e-12):
            raise AssistError(f"thrust {thrust!r} above the lift cap {self._cap_thrust:.3f}: not sent")
        fc = self.telemetry()
        yaw = fc.yaw_rad if fc is not None and fc.yaw_rad is not None else 0.0
        boot_ms = int(self.clock() * 1000) & 0xFFFFFFFF
        msg = self.mav.set_attitude_target_encode(boot_ms, self.fc_sysid, self.fc_compid, 0b0000_0111,
                                                  level_quaternion(yaw), 0.0, 0.0, 0.0, float(thrust))
        self.send(msg)
        self.sent_targets += 1
        self.last_thrust = float(thrust)

    def _command(self, command: int, params: tuple[float, ...]) -> None:
        p = (tuple(params) + (0.0,) * 7)[:7]
        msg = self.mav.command_long_encode(self.fc_sysid, self.fc_compid, command, 0, *p)
        self.send(msg)

    def _disarm(self) -> None:
        self._t_retry = self.clock()
        if self.we_armed:
            self._command(400, (0.0,))

    def _param_set(self, name: str, value: float) -> None:
        ptype = mavlink.MAV_PARAM_TYPE_INT32 if name == "GUID_OPTIONS" else mavlink.MAV_PARAM_TYPE_REAL32
        self.send(self.mav.param_set_encode(self.fc_sysid, self.fc_compid, name.encode(), float(value), ptype))

    def _restore(self) -> None:
        if self._changed:
            for name, value in self._saved.items():
                self._param_set(name, value)
            self._changed = False
        self._saved = {}
