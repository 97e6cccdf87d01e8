"""The typed messages between the companion's two sides: the leg loop and the rest.

The leg loop (the 200 Hz body tick, the gait engine, the servo driver: :mod:`.host`) and the
supervisor side (the router, the component and its supervisor, the estimator, line keeping,
rotor assist, calibration: :mod:`.proxy`) exchange only these frozen dataclasses, over a pipe
between two processes on the robot, or in process in the lockstep runner (:mod:`.channel`).

Supervisor side -> leg loop: :class:`Execute` (a motion action of the supervisor),
:class:`Trim`, :class:`Correct` (line keeping), :class:`AssistState` (what rotor assist is
doing), :class:`PlayRoutine` / :class:`AbortRoutine` (calibration), :class:`Attitude` (the FC's
roll and pitch, which a landing levels by), :class:`Heartbeat`, :class:`Stop`.

Leg loop -> supervisor side: :class:`Started` / :class:`StartFailed` (once), :class:`Tick`
(every control tick: the engine's state, fresh feedback, the loop's counters), and the events:
:class:`Done`, :class:`RoutineDone`, :class:`Fault`, :class:`FaultCleared`,
:class:`FeetLoaded`, :class:`GripperChanged` (a gripper's state as judged from its servo),
:class:`LegsReport` (what a landing found, for the operator).
"""

from __future__ import annotations

from dataclasses import dataclass, field

# The types the messages carry are imported here, with the messages: the leg loop imports this
# module before it ticks, so unpickling a message never imports a module mid-run (an import
# holds the interpreter: a first PlayRoutine once stalled the loop and its heartbeat reader
# for over a second while it imported the calibration's optimiser on a busy computer).
from modes.calibrate.routine import RoutinePlan

# ---- supervisor side -> leg loop -------------------------------------------------------------


@dataclass(frozen=True)
class Execute:
    """A supervisor action the leg loop carries out (StartGait, StartTurn, StopGait, HaltAndStand,
    MoveToPose, MoveLimb, SetGripper)."""

    action: object


@dataclass(frozen=True)
class Trim:
    total_lateral_m: float
    total_yaw_rad: float


@dataclass(frozen=True)
class Correct:
    lateral_m: float
    heading_rad: float


@dataclass(frozen=True)
class AssistState:
    """What the rotor-assist controller (supervisor side) is doing, for the gait's hand-over."""

    engaged: bool = False
    ready: bool = False
    failure: str = ""
    target: float = 0.0


@dataclass(frozen=True)
class PlayRoutine:
    token: int
    plan: RoutinePlan


@dataclass(frozen=True)
class AbortRoutine:
    token: int
    reason: str


@dataclass(frozen=True)
class Attitude:
    """The FC's latest roll and pitch (rad, ATTITUDE)."""

    roll_rad: float
    pitch_rad: float


@dataclass(frozen=True)
class Heartbeat:
    """The supervisor side is alive (the leg loop's watchdog reads it)."""


@dataclass(frozen=True)
class Stop:
    """Stop the loop and close the bus with its shutdown torque policy."""


# ---- leg loop -> supervisor side -------------------------------------------------------------


@dataclass(frozen=True)
class Started:
    note: str                   # what the start-up did ("standing", "returning to stance ...")
    offset_m: float             # farthest foot from its stance position at start-up
    standing: bool              # the engine stands (no return under way)
    holding: bool = False       # out of stance, holding the measured pose until a MoveToPose(STANCE)


@dataclass(frozen=True)
class StartFailed:
    kind: str                   # the exception's class name
    message: str
    servo: tuple | None = None  # a ServoFault's (servo_id, kind, detail)

    @classmethod
    def of(cls, exc: BaseException) -> StartFailed:
        servo = (exc.servo_id, exc.kind, exc.detail) if hasattr(exc, "kind") and hasattr(exc, "detail") else None
        return cls(type(exc).__name__, str(exc), servo)


@dataclass(frozen=True)
class LoopCounters:
    """The leg loop's counters since its start, as each tick reports them (the supervisor side
    keeps the latest as ``BodyProxy.stats``; ``morphogear companion`` prints them)."""

    ticks: int = 0
    deadline_misses: int = 0
    servo_errors: int = 0
    trims: int = 0
    trims_saturated: int = 0
    trims_refused: int = 0
    corrections: int = 0
    corrections_refused: int = 0
    bus_retries: int = 0
    bus_reads_missed: int = 0       # split reads whose replies were late or corrupt (asked again next tick)
    bus_stale_replies: int = 0      # status packets read past: another servo's, or a late reply to an earlier read
    bus_io_lag_p99_ms: float = 0.0  # with the bus on an I/O thread: a tick's goals to the wire, p99 (0: no thread)
    lateness_p99_ms: float = 0.0
    lateness_max_ms: float = 0.0
    lateness_samples: int = 0
    duration_p50_ms: float = 0.0           # how long a tick takes (the real-time loop only)
    duration_p99_ms: float = 0.0
    duration_max_ms: float = 0.0


@dataclass(frozen=True)
class Tick:
    """One control tick's report."""

    time_s: float
    engine: object                          # modes.walk.commands.GaitOutput of this tick
    trim: object                            # modes.walk.trim.TrimStatus
    walk_direction_rad: float | None
    limb_leg: int | None
    feedback: object | None                 # JointFeedback, when this tick read fresh positions
    joint_samples: tuple = ()               # (time, legs (4, 3), planned contacts (4,)) for the estimator
    progress: tuple[int, float] | None = None   # (token, fraction) of the running motion
    routine_clock: tuple[int, float] | None = None
    counters: LoopCounters = field(default_factory=LoopCounters)
    health: tuple = ()                      # ServoHealth read since the last Tick (one servo per health read)


@dataclass(frozen=True)
class Done:
    token: int
    ok: bool
    reason: str


@dataclass(frozen=True)
class RoutineDone:
    token: int
    ok: bool
    reason: str


@dataclass(frozen=True)
class Fault:
    reason: str


@dataclass(frozen=True)
class FaultCleared:
    pass


@dataclass(frozen=True)
class FeetLoaded:
    count: int


@dataclass(frozen=True)
class GripperChanged:
    leg_index: int
    state: int                  # foundation.protocol.GripperState
    reason: str


@dataclass(frozen=True)
class LegsReport:
    text: str
    severity: int = 6           # MAV_SEVERITY


def percentiles_ms(values_s: list[float], window: int = 2000) -> tuple[float, float, float, int]:
    """(p50, p99, max) in ms and the count, of the last ``window`` values (s)."""
    v = sorted(values_s[-window:]) or [0.0]
    def q(f):
        return float(v[min(len(v) - 1, int(f * len(v)))] * 1e3)
    return q(0.5), q(0.99), float(v[-1] * 1e3), len(values_s[-window:])


__all__ = ["AbortRoutine", "AssistState", "Attitude", "Correct", "Done", "Execute", "Fault", "FaultCleared",
           "FeetLoaded", "GripperChanged", "Heartbeat", "LegsReport", "LoopCounters", "PlayRoutine", "RoutineDone",
           "StartFailed", "Started", "Stop", "Tick", "Trim", "percentiles_ms"]
