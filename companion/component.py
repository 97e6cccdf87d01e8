"""The companion's own MAVLink component (1/191): commands in, acks and telemetry out.

:class:`CompanionComponent` is the router's local endpoint (:class:`companion.router.Router`).
It

* answers the companion commands of :mod:`foundation.protocol` (addressed to 1/191) and
  ``MAV_CMD_DO_GRIPPER`` (MAVSDK's gripper plugin sends it to component 0; the router hands it
  here instead of to the FC): decodes them, asks the :class:`companion.supervisor.Supervisor`,
  carries out the actions through an :class:`Executor`, and acknowledges -- ``IN_PROGRESS``
  with progress every 0.4 s for motion commands, one final ``ACCEPTED`` / ``FAILED`` /
  ``CANCELLED``, ``DENIED`` / ``UNSUPPORTED`` for refusals, each refusal with a STATUSTEXT
  reason. A retried command (the sender's latest command of that id, same params, still
  running or received under 1.6 s ago) is re-acknowledged, never started twice.
* guards the flight commands that need the legs' consent (arm, NAV_TAKEOFF): allowed ones are
  forwarded to the FC byte for byte; refused ones are answered DENIED *on the FC's behalf*
  (source 1/1, since MAVSDK matches an ack to the component it addressed) with a STATUSTEXT
  reason from 1/191. All other flight commands pass straight through.
* feeds the supervisor FC telemetry (:class:`companion.fc_link.FcMonitor`), FC and GCS link
  changes (heartbeat timeouts and transport drops), servo faults, touchdown from the feet, and
  motion completions reported by the executor.
* publishes a 1 Hz HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER; base and custom mode 0, as they are
  the autopilot's; system_status STANDBY idle on the ground, ACTIVE otherwise, CRITICAL while a
  fault is active), a STATUSTEXT on every state change and report, the dialect's
  MORPHOGEAR_STATUS at ``status_rate_hz`` (5 Hz: supervisor state, gait engine, the 12 joints and
  their loads, feet, grippers, faults, ground estimate; :meth:`status`), and, for ground stations
  without the dialect (QGroundControl shows them), NAMED_VALUE_FLOATs at ``named_values_rate_hz``
  (1 Hz, 0 = none): ``mg_state``, ``mg_faults``, ``mg_phase``, ``mg_walked`` (m), ``mg_prog``
  (%), ``mg_cmd``, and the joint angles ``mg_q<leg><y|p|k>`` (rad) when the executor supplies them.
* accepts the deprecated command ids (31010-31017, :data:`foundation.protocol.LEGACY_COMMANDS`)
  as their new ones, acknowledged under the id they came with, and says once per id, by
  STATUSTEXT, which id replaces it (every use is counted in ``deprecated_uses``).
* decodes only the broadcasts it reads (:data:`WANTED_BROADCASTS`, the router's ``wanted_ids``):
  the rest are forwarded undecoded.

Threading: everything here runs in the router's loop thread. The executor's callbacks
(:meth:`motion_done`, :meth:`progress`, :meth:`servo_fault`, :meth:`feet_loaded`,
:meth:`set_gait_status`, :meth:`set_joints`) are safe from any thread.

Size: about 750 lines, because the command table (decode, guard, retry detection, acks and
long-running progress) and the telemetry (MORPHOGEAR_STATUS, the named values, the heartbeat)
are one MAVLink component's state; the decoding and bounds are :mod:`foundation.protocol`,
the decisions :mod:`companion.supervisor`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.fc_link import FcMonitor, HeartbeatWatch, command_long
from companion.router import Router
from companion.signing import COMMAND_IDS as SIGNED_COMMAND_IDS
from companion.signing import EndpointSigning
from companion.supervisor import (
    GUARDED_FLIGHT_COMMANDS,
    Ack,
    Action,
    CommandFc,
    CommandReceived,
    Event,
    FcUpdate,
    FeetLoaded,
    FlightCommand,
    ForwardToFc,
    LinkChanged,
    MotionDone,
    Report,
    ServoFault,
    ServoFaultCleared,
    StartupReturn,
    Supervisor,
)
from foundation import dialect
from foundation import protocol as P
from foundation.protocol import GripperState, MavResult, ProtocolError

log = logging.getLogger(__name__)

MSG_COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
MSG_COMMAND_INT = mavlink.MAVLINK_MSG_ID_COMMAND_INT
EXTERNAL_POSE_IDS = frozenset({mavlink.MAVLINK_MSG_ID_ATT_POS_MOCAP, mavlink.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE,
                               mavlink.MAVLINK_MSG_ID_ODOMETRY})
STATUSTEXT_CHUNK = 50
REFUSAL_TEXT_PERIOD_S = 1.0    # signing refusals: at most one STATUSTEXT per endpoint and reason
_FINAL = frozenset(MavResult) - {MavResult.IN_PROGRESS}
_JOINT_LETTERS = ("y", "p", "k")
_JOINTS = ("hip_yaw", "hip_pitch", "knee")
# the broadcasts the component reads (the router decodes no others for it): the FC telemetry
# FcMonitor follows (HEARTBEAT also from scripts and ground stations: the GCS link), what the ground
# estimator (ATTITUDE, LOCAL_POSITION_NED, EXTENDED_SYS_STATE, external poses) and rotor assist
# (PARAM_VALUE) listen to; messages addressed to 1/191 are handed over whatever their id
WANTED_BROADCASTS = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_PARAM_VALUE}) | EXTERNAL_POSE_IDS


def _command_name(command: int, params: tuple[float, ...] = ()) -> str:
    if command == 400:
        return "ARM" if params and params[0] == 1.0 else "DISARM"
    if command == 22:
        return "TAKEOFF"
    if command in P.COMMAND_NAMES:
        return P.COMMAND_NAMES[command]
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)


def _check_rates(status_rate_hz: float, named_values_rate_hz: float) -> None:
    if not (isinstance(status_rate_hz, (int, float)) and status_rate_hz > 0 and math.isfinite(status_rate_hz)):
        raise ValueError(f"status_rate_hz must be a positive number, got {status_rate_hz!r}")
    if not (isinstance(named_values_rate_hz, (int, float)) and named_values_rate_hz >= 0
            and math.isfinite(named_values_rate_hz)):
        raise ValueError(f"named_values_rate_hz must be a number >= 0 (0: none), got {named_values_rate_hz!r}")


class Executor(Protocol):
    """Carries out the supervisor's motion actions (the gait engine, servo bus, FC setpoints).

    ``execute`` gets StartGait, StartTurn, StopGait, HaltAndStand, MoveToPose, SetGripper,
    MoveLimb and SetRotorAssist actions; it must return quickly (hand the work to the control
    loop) and report the end of every action with a token through
    :meth:`CompanionComponent.motion_done`. Raising (a typed error with a reason) fails the
    action: a token's command ends FAILED, a tokenless one is treated as a servo fault.
    """

    def execute(self, action: Action) -> None: ...


def _request_id(p) -> int:
    """The request id (param7) a sender put on a companion command, 0 if none."""
    rid = p.params[6] if p.command in P.COMPANION_COMMANDS and p.command != P.CMD_DO_GRIPPER else 0.0
    return int(rid) if rid == rid and rid > 0 else 0


@dataclass
class _Pending:
    """A command the component owes acks for."""

    command: int
    requester: tuple[int, int]
    params: tuple[float, ...]
    received_s: float
    as_fc: bool = False               # ack on the FC's behalf (guarded flight command)
    last_result: MavResult | None = None
    progress: int = 0
    final_s: float | None = None
    repeat_reported: bool = False     # a repeat after the final ack got its STATUSTEXT


class CompanionComponent:
    """MAVLink component 1/191; attach to a router with :meth:`attach`.

    Args:
        supervisor: the state machine (its config decides the GCS-loss policy etc.).
        executor: carries out motions; None refuses nothing but does nothing (tests, dry runs).
            When it is the leg loop's :class:`companion.leg_loop.proxy.BodyProxy`, MORPHOGEAR_STATUS
            carries its engine state, measured joints and servo loads.
        fc_endpoint: the router endpoint name of the FC link.
        status_rate_hz: MORPHOGEAR_STATUS rate (Hz, > 0).
        named_values_rate_hz: NAMED_VALUE_FLOAT rate (Hz; 0: none).
        heartbeat_rate_hz: HEARTBEAT rate (Hz, > 0).
        fc_timeout_s, gcs_timeout_s: heartbeat timeouts of the FC and script/GCS links.
        clock: monotonic seconds.

    Raises:
        ValueError: a rate out of range. DialectError: the dialect could not be generated.
    """

    intercept_ids = frozenset({MSG_COMMAND_LONG, MSG_COMMAND_INT}) | EXTERNAL_POSE_IDS

    def __init__(self, supervisor: Supervisor | None = None, executor: Executor | None = None, *,
                 fc_endpoint: str = "fc", status_rate_hz: float = P.STATUS_RATE_HZ,
                 named_values_rate_hz: float = P.NAMED_VALUES_RATE_HZ,
                 heartbeat_rate_hz: float = 1.0, fc_timeout_s: float = 3.0,
                 gcs_timeout_s: float = 5.0, sysid: int = P.COMPANION_SYSID,
                 compid: int = P.COMPANION_COMPID, clock: Callable[[], float] = time.monotonic):
        if not heartbeat_rate_hz > 0:
            raise ValueError(f"heartbeat_rate_hz must be positive, got {heartbeat_rate_hz!r}")
        _check_rates(status_rate_hz, named_values_rate_hz)
        self.supervisor = supervisor or Supervisor()
        self.executor = executor
        self.fc_endpoint = fc_endpoint
        self.status_rate_hz = float(status_rate_hz)
        self.named_values_rate_hz = float(named_values_rate_hz)
        self._rates_epoch = 0
        self.heartbeat_rate_hz = heartbeat_rate_hz
        self.clock = clock
        self.fc = FcMonitor(timeout_s=fc_timeout_s)
        self.gcs = HeartbeatWatch(timeout_s=gcs_timeout_s)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.dialect = dialect.module()           # MORPHOGEAR_STATUS's encoder
        self.wanted_ids: frozenset[int] = WANTED_BROADCASTS
        self.deprecated_uses: dict[int, int] = {}   # deprecated command id -> how often it came
        self.status_sent = 0
        self._fc_proxy = mavlink.MAVLink(None, srcSystem=self.fc.fc_sysid, srcComponent=self.fc.fc_compid)
        self.router: Router | None = None
        self._pending: dict[int, _Pending] = {}
        self._progress_in: dict[int, float] = {}     # token -> latest fraction from the executor
        self._latest: dict[tuple[tuple[int, int], int], int] = {}   # (sender, command) -> token
        self._latest_any: dict[tuple[int, int], int] = {}   # sender -> token of its latest companion command
        self._next_token = 1
        self._statustext_id = 0
        self._queue: list[Event] = []
        self._busy = False
        self._forward_token: int | None = None
        self.gait_phase = 0.0
        self.walked_m = 0.0
        self.joints_rad = None
        self.fc_listeners: list[Callable] = []    # get every FC message (rotor assist: PARAM_VALUE)
        # external poses (ATT_POS_MOCAP, VISION_POSITION_ESTIMATE, ODOMETRY) from any endpoint:
        # (msg, source). With a listener, those from scripts/GCS are consumed (the estimator
        # forwards its fused pose to the FC instead; two ExternalNav streams would fight)
        self.pose_listeners: list[Callable] = []
        self.telemetry_sources: list[Callable] = []   # () -> [(name, value)] more NAMED_VALUE_FLOATs
        # () -> why the external pose will not do for CALIBRATE (None: fresh); None: not checked
        self.calibration_pose_check: Callable[[], str | None] | None = None
        # () -> (GroundPose, None) or (None, why not): the ground estimate WALK_TO walks from, and
        # that ends each of its legs (MotionDone.pose); None: WALK_TO is refused (no estimator)
        self.ground_pose: Callable[[], tuple[P.GroundPose | None, str | None]] | None = None
        self.sent_statustexts: list[str] = []     # last few, for diagnostics
        self.text_listeners: list[Callable[[str, int], None]] = []   # (text, severity) of every STATUSTEXT sent
        self._refusal_text_s: dict[tuple[str, str], float] = {}
        self.refusals_unreported = 0
        # SETUP_SIGNING to 1/191 sets this endpoint's key, once, if it comes from one of these
        self.signing_endpoint = "gcs"
        self.signing_setup_sources: frozenset[str] = frozenset({"scripts"})
        self.signing_setups_refused = 0
        self.events_handled = 0

    # -----------------------------------------------------------------------------------------
    # Wiring

    def attach(self, router: Router) -> CompanionComponent:
        """Become ``router``'s local component and start the periodic publications."""
        self.router = router
        router.attach(self)
        router.call_every(1.0 / self.heartbeat_rate_hz, self._send_heartbeat, first_s=0.0)
        self.set_publication_rates(self.status_rate_hz, self.named_values_rate_hz)
        router.call_every(P.PROGRESS_PERIOD_S * 0.8, self._keepalive)
        router.call_every(0.1, self._watch_links)
        return self

    def set_publication_rates(self, status_rate_hz: float, named_values_rate_hz: float) -> None:
        """Publish MORPHOGEAR_STATUS at ``status_rate_hz`` and the NAMED_VALUE_FLOATs at
        ``named_values_rate_hz`` (0: none) from now on (any thread).

        Raises:
            ValueError: a rate that is not a number, negative, or 0 for the status.
        """
        _check_rates(status_rate_hz, named_values_rate_hz)
        self.status_rate_hz, self.named_values_rate_hz = float(status_rate_hz), float(named_values_rate_hz)
        if self.router is None:
            return
        self._rates_epoch += 1
        epoch = self._rates_epoch

        def every(fn):            # the timers of older rates stay registered but do nothing
            return lambda: fn() if self._rates_epoch == epoch else None
        self.router.call_every(1.0 / self.status_rate_hz, every(self._send_status))
        if self.named_values_rate_hz > 0:
            self.router.call_every(1.0 / self.named_values_rate_hz, every(self._send_telemetry))

    # -----------------------------------------------------------------------------------------
    # Executor callbacks (any thread)

    def motion_done(self, token: int, ok: bool = True, reason: str = "") -> None:
        """The executor finished (or failed) the action that carried ``token``."""
        self._soon(MotionDone(token, ok, reason))

    def progress(self, token: int, fraction: float) -> None:
        """Progress 0..1 of the motion with ``token`` (sent in the next IN_PROGRESS ack). The
        leg loop reports it every tick, so it is only noted here (one dict item, safe from any
        thread) and taken into the command's record when an ack or the telemetry needs it."""
        self._progress_in[token] = fraction

    def _take_progress(self) -> None:
        """Fold the progress the executor noted into the pending commands (loop thread)."""
        while self._progress_in:
            token, fraction = self._progress_in.popitem()
            p = self._pending.get(token)
            if p is not None and p.final_s is None:
                p.progress = max(0, min(99, int(fraction * 100)))

    def servo_fault(self, reason: str) -> None:
        self._soon(ServoFault(reason))

    def servo_fault_cleared(self) -> None:
        self._soon(ServoFaultCleared())

    def feet_loaded(self, count: int) -> None:
        self._soon(FeetLoaded(count))

    def leg_event(self, event: Event) -> None:
        """An event the leg loop raises itself (a gripper's new state, what a landing found):
        to the supervisor, like the other callbacks (any thread)."""
        self._soon(event)

    def startup_return(self) -> None:
        """The body is bringing the legs back to stance from where it found them at start-up."""
        self._soon(StartupReturn())

    def set_gait_status(self, phase: float, walked_m: float) -> None:
        """Latest gait phase (0..1) and distance walked (m) for the telemetry."""
        self.gait_phase, self.walked_m = float(phase), float(walked_m)

    def set_joints(self, legs_rad) -> None:
        """Latest measured joint angles, (4, 3) rad, for the telemetry."""
        self.joints_rad = [[float(v) for v in row] for row in legs_rad]

    def _soon(self, event: Event) -> None:
        self._call(lambda: self._dispatch(event))

    def _call(self, fn) -> None:
        if self.router is None:
            fn()
        else:
            self.router.call_soon(fn)

    # -----------------------------------------------------------------------------------------
    # Router interface (loop thread)

    def intercept(self, msg, source: str) -> bool:
        if msg.get_msgId() in EXTERNAL_POSE_IDS:
            if not self.pose_listeners or source == self.fc_endpoint:
                return False        # FC-link poses reach the estimator through fc_listeners
            for listener in self.pose_listeners:
                listener(msg, source)
            return True
        ts = msg.target_system
        tc = msg.target_component
        cmd = msg.command
        if ts == self.mav.srcSystem and tc == self.mav.srcComponent:
            self._companion_command(msg, source)
            return True
        if cmd == P.CMD_DO_GRIPPER and ts in (0, self.mav.srcSystem) and tc == 0:
            self._companion_command(msg, source)
            return True
        if cmd in GUARDED_FLIGHT_COMMANDS and ts == self.fc.fc_sysid and tc in (0, self.fc.fc_compid) \
                and source != self.fc_endpoint:
            return not self._flight_command(msg)
        return False

    def handle_message(self, msg, source: str) -> None:
        now = self.clock()
        mtype = msg.get_type()
        if source == self.fc_endpoint:
            for listener in self.fc_listeners:
                listener(msg)
            if self.fc.update(msg, now):
                self._dispatch(FcUpdate(self.fc.telemetry))
        elif mtype == "HEARTBEAT":
            self.gcs.heartbeat(msg.get_srcSystem(), msg.get_srcComponent(), now)
        elif mtype == "SETUP_SIGNING" and msg.target_system == self.mav.srcSystem \
                and msg.target_component == self.mav.srcComponent:
            self._setup_signing(msg, source)

    def _setup_signing(self, msg, source: str) -> None:
        """SETUP_SIGNING addressed to 1/191: set the ground-station endpoint's key, once, from a
        trusted endpoint only (:attr:`signing_setup_sources`; the loopback-only scripts
        endpoint by default). Refusals are counted and get a STATUSTEXT."""
        ep = self.router.endpoints.get(self.signing_endpoint) if self.router is not None else None
        reason = None
        if source not in self.signing_setup_sources:
            reason = f"not accepted from {source}"
        elif ep is None:
            reason = f"no {self.signing_endpoint} endpoint"
        elif ep.signing is not None:
            reason = "key already set (restart to change it)"
        elif not any(msg.secret_key):
            reason = "all-zero key"
        if reason is not None:
            self.signing_setups_refused += 1
            self.statustext(f"SETUP_SIGNING refused: {reason}", 4)
            return
        signing = EndpointSigning(bytes(msg.secret_key), link_id=2)
        signing.timestamp_10us = max(signing.timestamp_10us, int(msg.initial_timestamp))
        ep.signing = signing
        self.statustext(f"{self.signing_endpoint}: signing required from now on", 5)

    def frame_refused(self, msg, source: str, reason: str) -> None:
        """A frame the router dropped on ``source`` for failing signing: a command among them
        gets a STATUSTEXT with the reason, at most one per endpoint and reason per
        :data:`REFUSAL_TEXT_PERIOD_S` (the rest are counted in ``refusals_unreported``)."""
        if msg.get_msgId() not in SIGNED_COMMAND_IDS:
            return
        now = self.clock()
        key = (source, reason)
        if now - self._refusal_text_s.get(key, -math.inf) < REFUSAL_TEXT_PERIOD_S:
            self.refusals_unreported += 1
            return
        self._refusal_text_s[key] = now
        self.statustext(f"{source}: {reason.replace('_', ' ')}, {msg.get_type()} "
                        f"{msg.get_srcSystem()}/{msg.get_srcComponent()} refused", 4)

    def link_event(self, source: str, up: bool) -> None:
        if source == self.fc_endpoint and not up:
            self.fc.disconnected()
            self._watch_links()

    # -----------------------------------------------------------------------------------------
    # Commands

    @staticmethod
    def _params(msg) -> tuple[float, ...]:
        if msg.get_msgId() == MSG_COMMAND_INT:
            return (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        return (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)

    def _duplicate(self, cmd: int, requester, params, now: float) -> _Pending | None:
        """The command this one retransmits, if any.

        MAVSDK retries a command every 0.5 s, three times, until an ack reaches it, always with
        ``confirmation`` 0. So a command is a retry when the latest command of the same id from
        the same sender has the same params and is still running, or came in less than
        ``DUPLICATE_WINDOW_S`` ago. Anything else in between (grab, release, grab) makes it new.
        A long-running command is also a retry up to ``DUPLICATE_AFTER_FINAL_S`` after its
        final ack (which a lossy link may have eaten: MAVSDK then resends it) as long as no other
        companion command came from that sender since, or, when it carries a request id
        (param7, nonzero: same params means same id), up to ``REQUEST_ID_WINDOW_S``; a repeat
        after the final ack is told so by STATUSTEXT.
        """
        token = self._latest.get((requester, cmd))
        p = self._pending.get(token) if token is not None else None
        if p is None:
            return None
        same = all((a == b) or (math.isnan(a) and math.isnan(b)) for a, b in zip(p.params, params, strict=True))
        if not same:
            return None
        if p.final_s is None or now - p.received_s <= P.DUPLICATE_WINDOW_S:
            return p
        if p.command not in P.LONG_RUNNING:
            return None
        if _request_id(p):
            return p if now - p.final_s <= P.REQUEST_ID_WINDOW_S else None
        if now - p.final_s <= P.DUPLICATE_AFTER_FINAL_S and self._latest_any.get(requester) == token:
            return p
        return None

    def _companion_command(self, msg, source: str) -> None:
        self._take_progress()
        now = self.clock()
        requester = (msg.get_srcSystem(), msg.get_srcComponent())
        cmd = int(msg.command)
        params = self._params(msg)
        self._expire(now)
        dup = self._duplicate(cmd, requester, params, now)
        if dup is not None:
            if dup.last_result is not None:
                if dup.final_s is not None and now - dup.received_s > P.DUPLICATE_WINDOW_S \
                        and not dup.repeat_reported:
                    dup.repeat_reported = True
                    window = P.REQUEST_ID_WINDOW_S if _request_id(dup) else P.DUPLICATE_AFTER_FINAL_S
                    self.statustext(f"{_command_name(dup.command, dup.params)}: repeat of the command that "
                                    f"ended {dup.last_result.name} {now - dup.final_s:.1f} s ago, answered "
                                    f"again, not run again (a retry for {window:g} s"
                                    f"{' with the same request id' if _request_id(dup) else ''})", 5)
                self._send_ack(dup, dup.last_result, dup.progress)
            return
        if cmd in P.LEGACY_COMMANDS:
            self._deprecated(cmd)
        token = self._new_token()
        pending = _Pending(cmd, requester, params, now)
        self._pending[token] = pending
        self._latest[(requester, cmd)] = token
        if cmd in P.COMPANION_COMMANDS:
            self._latest_any[requester] = token
        try:
            request = P.decode_command(cmd, params)
        except ProtocolError as exc:
            self._ack(Ack(token, exc.result, exc.reason))
            return
        if isinstance(request, P.CalibrateRequest) and self.calibration_pose_check is not None:
            request = replace(request, pose_problem=self.calibration_pose_check())
        if isinstance(request, P.WalkToRequest):
            pose, problem = (self.ground_pose() if self.ground_pose is not None
                             else (None, "no ground-pose estimator in this companion"))
            request = replace(request, pose=pose, pose_problem=problem)
        self._dispatch(CommandReceived(token, request))

    def _deprecated(self, cmd: int) -> None:
        """Count a command that came with a deprecated id; say the first time which id replaces it."""
        first = cmd not in self.deprecated_uses
        self.deprecated_uses[cmd] = self.deprecated_uses.get(cmd, 0) + 1
        if first:
            new = P.canonical_command(cmd)
            entry = self.dialect.enums["MAV_CMD"].get(new)
            self.statustext(f"{P.COMMAND_NAMES[cmd]}: command id {cmd} is deprecated, send {new} "
                            f"({entry.name if entry is not None else 'the morphogear dialect'}); "
                            f"{cmd} is accepted for this release only", 4)

    def _flight_command(self, msg) -> bool:
        """Ask the supervisor about an arm/takeoff; True if it may go to the FC."""
        token = self._new_token()
        self._pending[token] = _Pending(int(msg.command), (msg.get_srcSystem(), msg.get_srcComponent()),
                                        self._params(msg), self.clock(), as_fc=True)
        self._forward_token = None
        self._dispatch(FlightCommand(token, int(msg.command), self._params(msg)))
        allowed = self._forward_token == token
        if allowed:
            del self._pending[token]       # the FC answers it
        return allowed

    def _new_token(self) -> int:
        token = self._next_token
        self._next_token += 1
        return token

    def _expire(self, now: float) -> None:
        for token in [t for t, p in self._pending.items()
                      if p.final_s is not None and now - p.received_s > P.DUPLICATE_WINDOW_S
                      and (p.command not in P.LONG_RUNNING or now - p.final_s > (
                          P.REQUEST_ID_WINDOW_S if _request_id(p) else P.DUPLICATE_AFTER_FINAL_S))]:
            del self._pending[token]
        for key in [k for k, t in self._latest.items() if t not in self._pending]:
            del self._latest[key]
        for key in [k for k, t in self._latest_any.items() if t not in self._pending]:
            del self._latest_any[key]

    # -----------------------------------------------------------------------------------------
    # Supervisor events and actions

    def _dispatch(self, event: Event) -> None:
        """Run one event through the supervisor (and any events the actions raise)."""
        self._queue.append(event)
        if self._busy:
            return
        self._busy = True
        try:
            while self._queue:
                ev = self._queue.pop(0)
                if isinstance(ev, CommandReceived) and self.fc.telemetry is not None \
                        and self.fc.telemetry != self.supervisor.status.fc:
                    self._run(FcUpdate(self.fc.telemetry))   # freshest yaw for local-frame walks
                if isinstance(ev, MotionDone) and ev.pose is None and self.ground_pose is not None:
                    m = self.supervisor.status.motion
                    if m is not None and m.token == ev.token and m.goal is not None:
                        ev = replace(ev, pose=self.ground_pose()[0])   # where the WALK_TO leg ended
                self._run(ev)
        finally:
            self._busy = False

    def _run(self, event: Event) -> None:
        before = self.supervisor.state
        actions = self.supervisor.handle(event)
        self.events_handled += 1
        acks: list[Ack] = []
        for action in actions:
            if isinstance(action, Ack):
                acks.append(action)
            elif isinstance(action, Report):
                self.statustext(action.text, action.severity)
            elif isinstance(action, ForwardToFc):
                self._forward_token = action.token
            elif isinstance(action, CommandFc):
                frame, msg = command_long(self.mav, action.command, action.params,
                                          self.fc.fc_sysid, self.fc.fc_compid)
                self._send(frame, msg)
            else:
                self._execute(action, acks)
        after = self.supervisor.state
        if after != before and not any(isinstance(a, Report) and a.text == f"state {after.name}"
                                       for a in actions):
            self.statustext(f"state {after.name}", 6)
        for ack in acks:
            self._ack(ack)

    def _execute(self, action: Action, acks: list[Ack]) -> None:
        if self.executor is None:
            return
        try:
            self.executor.execute(action)
        except Exception as exc:  # the executor's typed errors carry the reason
            reason = str(exc) or type(exc).__name__
            token = getattr(action, "token", None)
            log.warning("executor refused %r: %s", action, reason)
            if token is not None:
                self._queue.append(MotionDone(token, False, reason))
            else:
                # e.g. a gripper write failed: the bus is at fault; the command did not happen
                for i, a in enumerate(acks):
                    if a.result == MavResult.ACCEPTED:
                        acks[i] = Ack(a.token, MavResult.FAILED, reason)
                self._queue.append(ServoFault(reason))

    def _ack(self, ack: Ack) -> None:
        self._take_progress()
        p = self._pending.get(ack.token)
        if p is None:
            return
        if p.final_s is not None:
            return              # a final ack was already sent: nothing after it
        if ack.result == MavResult.IN_PROGRESS:
            p.progress = max(p.progress, ack.progress)
        p.last_result = ack.result
        if ack.result in _FINAL:
            p.final_s = self.clock()
            p.progress = 100 if ack.result == MavResult.ACCEPTED else p.progress
            # a standard command a GCS probes every component with (REQUEST_MESSAGE, ...) gets
            # its UNSUPPORTED ack without a STATUSTEXT, so probes do not flood the consoles
            probe = ack.result == MavResult.UNSUPPORTED and p.command in mavlink.enums["MAV_CMD"] \
                and p.command not in P.COMPANION_COMMANDS
            if ack.reason and ack.result != MavResult.ACCEPTED and not probe:
                self.statustext(f"{_command_name(p.command, p.params)} {ack.result.name}: {ack.reason}", 4)
        self._send_ack(p, ack.result, p.progress)

    def _send_ack(self, p: _Pending, result: MavResult, progress: int) -> None:
        enc = self._fc_proxy if p.as_fc else self.mav
        msg = enc.command_ack_encode(p.command, int(result), progress, 0, p.requester[0], p.requester[1])
        self._send(msg.pack(enc), msg)

    # -----------------------------------------------------------------------------------------
    # Publication

    def send_message(self, msg) -> None:
        """Encode ``msg`` as 1/191 and route it (to the FC when it is addressed to 1/1)."""
        self._send(msg.pack(self.mav), msg)

    def _send(self, frame: bytes, msg) -> None:
        if self.router is not None:
            self.router.send_local(frame, msg)

    def statustext(self, text: str, severity: int = 6) -> None:
        """Send ``text`` as STATUSTEXT; longer than 50 characters goes in chunks (MAVLink 2 id)."""
        self.sent_statustexts = (self.sent_statustexts + [text])[-20:]
        for listener in self.text_listeners:
            listener(text, severity)
        raw = text.encode("utf-8")
        if len(raw) <= STATUSTEXT_CHUNK:
            msg = self.mav.statustext_encode(severity, raw, 0, 0)
            self._send(msg.pack(self.mav), msg)
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [raw[i:i + STATUSTEXT_CHUNK] for i in range(0, len(raw), STATUSTEXT_CHUNK)]
        if len(chunks[-1]) == STATUSTEXT_CHUNK:
            chunks.append(b"")     # a short final chunk marks the end
        for seq, chunk in enumerate(chunks):
            msg = self.mav.statustext_encode(severity, chunk, self._statustext_id, seq)
            self._send(msg.pack(self.mav), msg)

    def _send_heartbeat(self) -> None:
        # base_mode and custom_mode belong to the autopilot: MAVSDK reads a vehicle's flight mode
        # from any heartbeat of the system, so a companion custom_mode made it report UNKNOWN or
        # RTL and skip its switch to hold before re-arming from LAND (seen in the e2e run). They
        # stay 0, as MAVSDK's own non-autopilot components send them; the state travels in
        # system_status (coarse) and in MORPHOGEAR_STATUS (exact).
        st = self.supervisor.status
        if st.faults & (P.Faults.SERVO_FAULT | P.Faults.FC_LINK_LOST):
            status = mavlink.MAV_STATE_CRITICAL
        elif st.state in (P.SupervisorState.ON_GROUND, P.SupervisorState.LANDED):
            status = mavlink.MAV_STATE_STANDBY
        else:
            status = mavlink.MAV_STATE_ACTIVE
        msg = self.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                        0, 0, status)
        self._send(msg.pack(self.mav), msg)

    def _named(self, name: str, value: float, boot_ms: int) -> None:
        msg = self.mav.named_value_float_encode(boot_ms, name.encode(), float(value))
        self._send(msg.pack(self.mav), msg)

    def _send_telemetry(self) -> None:
        self._take_progress()
        st = self.supervisor.status
        boot_ms = int(self.clock() * 1000) & 0xFFFFFFFF
        active = [p for p in self._pending.values() if p.final_s is None and p.command in P.LONG_RUNNING]
        self._named(P.NV_STATE, int(st.state), boot_ms)
        self._named(P.NV_FAULTS, int(st.faults), boot_ms)
        self._named(P.NV_PHASE, self.gait_phase, boot_ms)
        self._named(P.NV_WALKED, self.walked_m, boot_ms)
        self._named(P.NV_PROGRESS, active[0].progress if active else 0, boot_ms)
        self._named(P.NV_COMMAND, active[0].command if active else 0, boot_ms)
        for source in self.telemetry_sources:
            for name, value in source():
                self._named(name, value, boot_ms)
        if self.joints_rad is not None:
            for leg, row in enumerate(self.joints_rad):
                for j, q in enumerate(row):
                    self._named(f"mg_q{leg + 1}{_JOINT_LETTERS[j]}", q, boot_ms)

    def status(self) -> P.CompanionStatus:
        """What MORPHOGEAR_STATUS says now (router thread): the supervisor's state and faults,
        the gait engine's latest tick, the measured joints and grippers while fresh, the servos'
        latest loads, the grippers as the leg loop judges them (UNKNOWN without fresh feedback), the
        ground estimate."""
        self._take_progress()
        st = self.supervisor.status
        body = self.executor
        engine = getattr(getattr(body, "engine", None), "status", None)
        fb = getattr(body, "feedback", None)
        health = getattr(body, "health", None) or {}
        robot = getattr(body, "robot", None)
        nan3 = (math.nan, math.nan, math.nan)
        joints = tuple(tuple(float(v) for v in row) for row in fb.legs_rad) if fb is not None else (nan3,) * 4
        grippers_rad = tuple(float(v) for v in fb.grippers_rad) if fb is not None else (math.nan,) * 4
        loads = [list(nan3) for _ in range(4)]
        knee_loaded = [False] * 4
        if robot is not None and health:
            for i, leg in enumerate(robot.leg_names):
                for j, joint in enumerate(_JOINTS):
                    h = health.get(robot.servo(leg, joint).id)
                    if h is not None:
                        loads[i][j] = float(h.load_fraction)
                knee_loaded[i] = math.isfinite(loads[i][2]) and abs(loads[i][2]) > P.FOOT_LOAD_FRACTION
        active = [p for p in self._pending.values() if p.final_s is None and p.command in P.LONG_RUNNING]
        pose = None
        if self.ground_pose is not None:
            pose, _ = self.ground_pose()
        fresh = pose is not None and self.calibration_pose_check is not None and self.calibration_pose_check() is None
        contacts = tuple(bool(c) for c in engine.contacts) if engine is not None else (True,) * 4
        return P.CompanionStatus(
            time_s=self.clock(), state=st.state, faults=st.faults,
            motion=engine.state if engine is not None else None,
            gait=engine.gait if engine is not None else None,
            phase=float(engine.phase) if engine is not None else self.gait_phase,
            cycle=int(engine.cycle) if engine is not None else 0,
            cycles_total=int(engine.cycles_total) if engine is not None else 0,
            walked_m=self.walked_m, command=active[0].command if active else 0,
            progress_pct=active[0].progress if active else 0,
            joints_rad=joints, joint_loads=tuple(tuple(r) for r in loads), grippers_rad=grippers_rad,
            grippers=tuple(st.grippers) if fb is not None else (GripperState.UNKNOWN,) * len(st.grippers),
            feet_in_contact=contacts, feet_loaded=tuple(knee_loaded), ground=pose, external_pose_fresh=fresh)

    def _send_status(self) -> None:
        msg = self.dialect.MAVLink_morphogear_status_message(**self.status().fields())
        self._send(msg.pack(self.mav), msg)
        self.status_sent += 1

    def _keepalive(self) -> None:
        """Re-send IN_PROGRESS for running motion commands (keeps MAVSDK waiting)."""
        self._take_progress()
        for p in list(self._pending.values()):
            if p.final_s is None and p.last_result == MavResult.IN_PROGRESS:
                self._send_ack(p, MavResult.IN_PROGRESS, p.progress)
        self._expire(self.clock())

    def _watch_links(self) -> None:
        now = self.clock()
        fc = self.fc.check_link(now)
        if fc is not None:
            self._dispatch(LinkChanged("fc", fc))
        gcs = self.gcs.check_link(now)
        if gcs is not None:
            self._dispatch(LinkChanged("gcs", gcs))
