"""Missions as steps: fly, land, walk, grasp, with MAVSDK's own plugins and the companion client.

A mission is a list of :class:`Step` (from Python, or from a TOML file with
:func:`load_mission`); :func:`run_mission` connects MAVSDK, runs the steps in order with
progress output, records the vehicle's NED track, and returns a :class:`MissionReport` (each
step: ok or the error, and its time; where the robot ended). Flight steps use MAVSDK's
``action``/``telemetry`` plugins against the autopilot; walking, limb and stop steps use
:class:`morphogear.client.MorphoGearClient`; grasp and release use MAVSDK's ``gripper`` plugin.

A flight step is judged by the vehicle's state as its telemetry shows it (armed, flight mode,
landed state, altitude, position and velocity), not by an ack: on a lossy link an ack is lost as
often as the command, so :func:`command_until` resends a command until the state shows its
effect and fails only on a refusal the state does not contradict, or when the state never
changes. The fly step ends when the vehicle has arrived and slowed, not when it passes the
target.

Step kinds (TOML ``[[step]]`` tables, ``kind = "..."`` plus the keys shown)::

    wait_healthy  timeout_s=30            arm                      takeoff  altitude_m=3
    fly           north_m=5 east_m=0       land                     rtl
    walk          distance_m=1 direction_deg=0 gait="trot"          turn     yaw_deg=90
    walk_path     waypoints=[[1, 0], [1, 1]] gait="trot" accept_m=0.05   (m north/east of where
                  the robot stands as the step starts, by the companion's ground estimate;
                  one WALK_TO each, so the corners stay on the path)
    limb          leg=1 x_m y_m z_m        limb_return  leg=1       release  leg=1
    grasp         leg=1 must_hold=true     (the step fails if the gripper's servo shows it closed
                  on nothing; must_hold=false: closing is enough)
    pick          leg=1 north_m east_m height_m kg   an object standing at (north, east) m, local
                  NED (the FC's frame: where the robot started; its ground at the height of
                  that origin), height_m tall, kg heavy: fly
                  beside it if farther than PICK_WALK_MAX_M (arm, takeoff, fly, land), walk the
                  last centimetres (WALK, body frame) until it is at the leg's grasp point, grasp it (LIMB_MOVE
                  with its kg: done once the gripper's servo shows it holds)
    goto          north_m east_m up_m=0 gait="trot"   a ground point (local NED), up_m higher
                  than where the robot stands: walk there (WALK_TO) or hop-fly (arm, takeoff,
                  fly, land), by morphogear.client.choose_goto (fly when more than 0.4 m
                  higher, else the cheaper by the FC's battery model); says which and why
    prepare_takeoff                        disarm                   sleep    seconds=1

Size: about 720 lines: the steps' schema and checks, the flight commands judged by the
vehicle's state (:class:`FlightState`), the pick step's geometry, and :class:`MissionContext`,
which runs every step kind on one MAVSDK connection's state. The step kinds are the next to
move into a module each if more come.
"""

from __future__ import annotations

import asyncio
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foundation.errors import MorphoGearError
from foundation.protocol import GAITS, WALK_TO_ACCEPT_M

M_PER_DEG_LAT = math.radians(1.0) * 6_378_137.0   # spherical Earth of WGS-84's radius, as the FC stub's
MAX_WAYPOINTS = 50
MODE_KNOWN_TIMEOUT_S = 3.0
# a ground motion step waits this long for the companion to be free of a servo fault (one
# that passes as the feedback comes back, e.g. right after a landing) and is asked again
# after such a refusal (MorphoGearClient.send)
GROUND_READY_S = 20.0


class MissionError(MorphoGearError):
    """A mission file or step that cannot be run; names the file, line and key where known."""


@dataclass(frozen=True)
class Step:
    kind: str
    args: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> str:
        if not self.args:
            return self.kind
        return self.kind + " " + " ".join(f"{k}={v}" for k, v in self.args.items())


# kind -> {key: (type, required, low, high)}
STEP_SCHEMA: dict[str, dict[str, tuple[type, bool, float | None, float | None]]] = {
    "wait_healthy": {"timeout_s": (float, False, 1.0, 600.0)},
    "arm": {},
    "disarm": {},
    "takeoff": {"altitude_m": (float, True, 0.5, 100.0)},
    "fly": {"north_m": (float, False, -1000.0, 1000.0), "east_m": (float, False, -1000.0, 1000.0)},
    "land": {},
    "rtl": {},
    "walk": {"distance_m": (float, True, 0.01, 50.0), "direction_deg": (float, False, -360.0, 360.0),
             "gait": (str, False, None, None), "speed_fraction": (float, False, 0.05, 1.5)},
    "walk_path": {"waypoints": (list, True, -50.0, 50.0), "gait": (str, False, None, None),
                  "speed_fraction": (float, False, 0.05, 1.5), "accept_m": (float, False, 0.01, 1.0)},
    "turn": {"yaw_deg": (float, True, -360.0, 360.0)},
    "limb": {"leg": (int, True, 1, 4), "x_m": (float, True, -1.0, 1.0), "y_m": (float, True, -1.0, 1.0),
             "z_m": (float, True, -1.0, 1.0)},
    "limb_return": {"leg": (int, True, 1, 4)},
    "grasp": {"leg": (int, True, 1, 4), "must_hold": (bool, False, None, None)},
    "release": {"leg": (int, True, 1, 4)},
    "pick": {"leg": (int, True, 1, 4), "north_m": (float, True, -1000.0, 1000.0),
             "east_m": (float, True, -1000.0, 1000.0), "height_m": (float, True, 0.005, 0.3),
             "kg": (float, True, 0.001, 20.0)},
    "goto": {"north_m": (float, True, -1000.0, 1000.0), "east_m": (float, True, -1000.0, 1000.0),
             "up_m": (float, False, -20.0, 20.0), "gait": (str, False, None, None)},
    "prepare_takeoff": {},
    "sleep": {"seconds": (float, True, 0.0, 600.0)},
}


def check_step(step: Step, where: str = "") -> Step:
    """Validate a step's kind and arguments. Raises MissionError naming the key."""
    at = f"{where}: " if where else ""
    if step.kind not in STEP_SCHEMA:
        raise MissionError(f"{at}unknown step kind {step.kind!r} (one of {', '.join(STEP_SCHEMA)})")
    schema = STEP_SCHEMA[step.kind]
    for key in step.args:
        if key not in schema:
            raise MissionError(f"{at}{step.kind}: unknown key {key!r} (allowed: {', '.join(schema) or 'none'})")
    out = {}
    for key, (typ, required, lo, hi) in schema.items():
        if key not in step.args:
            if required:
                raise MissionError(f"{at}{step.kind}: missing key {key!r}")
            continue
        v = step.args[key]
        if typ is list:         # waypoints: [[north, east], ...] m
            if not isinstance(v, (list, tuple)) or not 1 <= len(v) <= MAX_WAYPOINTS:
                raise MissionError(f"{at}{step.kind}.{key}: expected a list of 1..{MAX_WAYPOINTS} "
                                   f"[north_m, east_m] pairs, got {v!r}")
            pts = []
            for j, pt in enumerate(v):
                if (not isinstance(pt, (list, tuple)) or len(pt) != 2
                        or any(isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c)
                               for c in pt)):
                    raise MissionError(f"{at}{step.kind}.{key}[{j}]: expected [north_m, east_m], got {pt!r}")
                if not all(lo <= c <= hi for c in pt):
                    raise MissionError(f"{at}{step.kind}.{key}[{j}]: {pt} is outside [{lo}, {hi}] m")
                pts.append((float(pt[0]), float(pt[1])))
            v = pts
        elif typ is bool:
            if not isinstance(v, bool):
                raise MissionError(f"{at}{step.kind}.{key}: expected true or false, got {v!r}")
        elif typ is str:
            if not isinstance(v, str):
                raise MissionError(f"{at}{step.kind}.{key}: expected a string, got {v!r}")
            if key == "gait" and v not in GAITS:
                raise MissionError(f"{at}{step.kind}.gait: {v!r} is not one of {', '.join(GAITS)}")
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or (typ is int and float(v) != int(v)):
                raise MissionError(f"{at}{step.kind}.{key}: expected a {'whole ' if typ is int else ''}number, got {v!r}")
            if not (lo <= v <= hi):
                raise MissionError(f"{at}{step.kind}.{key}: {v} is outside [{lo}, {hi}]")
            v = typ(v)
        out[key] = v
    return Step(step.kind, out)


def load_mission(path: str | Path) -> list[Step]:
    """Read a mission TOML file: ``version = 1`` and ``[[step]]`` tables.

    Raises:
        MissionError: with the file, the line (TOML syntax errors) or the step number and key.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionError(f"{path}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{path}: {exc}") from None
    for key in data:
        if key not in ("version", "step", "name"):
            raise MissionError(f"{path}: unknown key {key!r} (allowed: version, name, step)")
    if data.get("version") != 1:
        raise MissionError(f"{path}: version must be 1, got {data.get('version')!r}")
    raw = data.get("step")
    if not isinstance(raw, list) or not raw:
        raise MissionError(f"{path}: no [[step]] tables")
    lines = [n for n, line in enumerate(text.splitlines(), 1) if line.strip().startswith("[[step]]")]
    steps = []
    for i, table in enumerate(raw):
        where = f"{path}:{lines[i] if i < len(lines) else '?'} (step {i + 1})"
        if "kind" not in table:
            raise MissionError(f"{where}: missing key 'kind'")
        args = {k: v for k, v in table.items() if k != "kind"}
        steps.append(check_step(Step(str(table["kind"]), args), where))
    return steps


# ---------------------------------------------------------------------------------------------
# Running


@dataclass
class StepResult:
    step: Step
    ok: bool
    seconds: float
    error: str = ""


@dataclass
class MissionReport:
    results: list[StepResult] = field(default_factory=list)
    track_ned_m: list[tuple[float, float, float, float]] = field(default_factory=list)   # t, n, e, d
    walk_segments: list[tuple[int, int]] = field(default_factory=list)  # track index ranges walked
    final_ned_m: tuple[float, float, float] | None = None
    final_armed: bool | None = None

    @property
    def ok(self) -> bool:
        return bool(self.results) and all(r.ok for r in self.results)


async def wait_for(pred, timeout_s: float, period_s: float = 0.1) -> bool:
    """Poll an async predicate until true or timeout; returns whether it became true."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await pred():
            return True
        await asyncio.sleep(period_s)
    return False


async def vehicle_ready(telemetry) -> bool:
    """The vehicle reports itself healthy, and MAVSDK has read the autopilot's own heartbeat.

    MAVSDK learns the autopilot's kind (ArduPilot or PX4) from the heartbeat's ``autopilot``
    field, and until then takes PX4's way: its takeoff is then a bare NAV_TAKEOFF, without
    ArduPilot's switch to GUIDED first, which the FC refuses ("Takeoff: not in GUIDED"). It can
    find the autopilot from its telemetry before that heartbeat comes (ArduPilot sends one a
    second), and SYS_STATUS may already say healthy. The flight mode comes from the same
    heartbeat, so a known one means the kind is known too."""
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    return bool(await telemetry.health_all_ok()) and await telemetry.flight_mode() != FlightMode.UNKNOWN


async def arm_from_ground(action, telemetry) -> None:
    """Arm; on ArduPilot a landed vehicle sits in LAND (or RTL), which is not armable: MAVSDK
    normally switches to hold first, but if its view of the mode lags the arm is refused, so
    switch to hold and arm again once.

    Raises:
        ActionError: the arm (or the hold) timed out: no ack came back, and it may have
            happened; :func:`command_until` judges that by the vehicle's state.
        MissionError: the arm was refused outside LAND / RTL (the FC's reason as MAVSDK gives it).
    """
    from mavsdk.asyncio.plugins.action import ActionError
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    try:
        await action.arm()
    except ActionError as exc:
        if timed_out(exc):
            raise
        mode = await telemetry.flight_mode()
        for _ in range(int(MODE_KNOWN_TIMEOUT_S / 0.2)):
            # just connected: MAVSDK may not have decoded the mode yet (seen in the soak, on
            # the second mission of a session, which starts in RTL where the first one ended)
            if mode != FlightMode.UNKNOWN:
                break
            await asyncio.sleep(0.2)
            mode = await telemetry.flight_mode()
        if mode not in (FlightMode.LAND, FlightMode.RETURN_TO_LAUNCH):
            raise MissionError(f"arm refused ({exc}) in flight mode {FlightMode(mode).name}") from exc
        await action.hold()
        await asyncio.sleep(0.5)
        await action.arm()


COMMAND_TRIES = 4          # a flight command not seen to take effect is sent this often in all
TAKEOFF_TRIES = 6          # a takeoff is two commands (GUIDED, then NAV_TAKEOFF) and may need a re-arm
CONFIRM_S = 3.0            # time the vehicle's telemetry gets to show a command's effect: HEARTBEAT
                           # streams at 1 Hz, EXTENDED_SYS_STATE at 2 Hz, so a lossy link (30 %
                           # each way) still delivers at least one in 3 s but for ~3 % of the time
FLY_ARRIVED_M = 0.2        # the fly step is over this close to its target (horizontal) ...
FLY_SLOWED_M_S = 0.1       # ... and this slow (3D): arrived, not passing through
FLY_MOVING_M_S = 0.2       # a goto took effect once the vehicle closes on its target this fast
FLY_TIMEOUT_S = 60.0


def timed_out(exc: BaseException) -> bool:
    """True for MAVSDK's "no ack came back" (a lossy link): the command may have happened."""
    from mavsdk.asyncio.plugins.action import ActionError, ActionResult

    return isinstance(exc, ActionError) and exc.result == ActionResult.TIMEOUT


@dataclass(frozen=True)
class FlightState:
    """What the vehicle's telemetry says (MAVSDK's last values): the judge of a flight step."""

    armed: bool
    mode: str
    landed: str
    relative_alt_m: float

    def __str__(self) -> str:
        return (f"{'armed' if self.armed else 'disarmed'}, mode {self.mode}, landed state {self.landed}, "
                f"{self.relative_alt_m:.2f} m above home")


async def flight_state(telemetry) -> FlightState:
    """The vehicle's state as MAVSDK last heard it."""
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

    return FlightState(bool(await telemetry.armed()), FlightMode(await telemetry.flight_mode()).name,
                       LandedState(await telemetry.landed_state()).name,
                       float((await telemetry.position()).relative_altitude_m))


LEFT_GROUND_M = 0.5             # a takeoff is under way once the vehicle is this far above home


async def left_ground(telemetry) -> bool:
    """Whether a takeoff is under way: the landed state says so, or the position is already
    LEFT_GROUND_M above home. The landed state comes in its own message (EXTENDED_SYS_STATE),
    which a lossy link can hold back while the position shows the vehicle climbing."""
    from mavsdk.asyncio.plugins.telemetry import LandedState

    if await telemetry.landed_state() in (LandedState.TAKING_OFF, LandedState.IN_AIR):
        return True
    return (await telemetry.position()).relative_altitude_m > LEFT_GROUND_M


async def command_until(what: str, call, done, telemetry, *, tries: int = COMMAND_TRIES,
                        confirm_s: float = CONFIRM_S, transient=None, log=print) -> None:
    """Send an idempotent flight command (arm, takeoff, land, a mode, a goto) until the
    vehicle's state shows that it took effect; an ack alone decides nothing.

    Each try: if ``done()`` (telemetry) already holds, stop; else send ``call()`` and give the
    state ``confirm_s`` to show its effect. A timeout (MAVSDK saw no ack: on a lossy link the
    command may well have happened) is judged the same way. A refusal ends the step unless the
    state shows the effect anyway (a resend refused because the first copy worked, e.g.
    "already flying"), or unless ``transient()`` says the cause has passed and the next try
    deals with it (a takeoff refused because the FC disarmed itself meanwhile). Resending is safe: the FC answers a repeated arm, takeoff in progress,
    mode change or goto as a no-op. (Companion commands are resent by
    :class:`morphogear.client.MorphoGearClient` itself, with their request id.)

    Raises:
        MissionError: refused (MAVSDK's result and the vehicle's state in the message), or not
            in effect after ``tries`` sends.
    """
    from mavsdk.asyncio.plugins.action import ActionError

    last = "acked"
    for attempt in range(1, tries + 1):
        if await done():
            return
        try:
            await call()
        except ActionError as exc:
            if not timed_out(exc):
                if await wait_for(done, confirm_s):
                    return
                if transient is None or attempt == tries or not await transient():
                    raise MissionError(f"{what} refused ({exc}); vehicle {await flight_state(telemetry)}") from exc
                last = f"refused: {exc}"
                log(f"        {what}: refused ({exc}) for a passing cause; trying again ({attempt + 1}/{tries})",
                    flush=True)
                continue
            last = f"no ack: {exc}"
            log(f"        {what}: no ack ({exc}); judging by the vehicle's state", flush=True)
        if await wait_for(done, confirm_s):
            return
        if attempt < tries:
            log(f"        {what}: not in effect after {confirm_s:g} s; sending it again ({attempt + 1}/{tries})",
                flush=True)
    raise MissionError(f"{what}: not in effect after {tries} tries ({last}); vehicle {await flight_state(telemetry)}")


# ---- picking an object up -------------------------------------------------------------------

PICK_REACH_M = 0.509            # a leg's grasp point: this far out on its mount line (0.36, 0.36 for leg 1)
PICK_WALK_MAX_M = 1.5           # an object nearer than this: walk to it, else fly beside it
PICK_PLACE_M = 0.03             # how near the grasp point the object must be before the grasp
PICK_PLACE_TRIES = 4
PICK_ALTITUDE_M = 2.0
PICK_GEAR_WAIT_S = 20.0         # after the landing, for the landing gear's "landed ..." report


def grasp_point_body(leg: int) -> tuple[float, float]:
    """Leg 1..4's grasp point beside the body (x forward, y right, m): on its mount line
    (robot.toml's mount angles), PICK_REACH_M out."""
    from foundation.params import load_robot

    a = load_robot().legs[leg - 1].mount_angle_rad
    return PICK_REACH_M * math.cos(a), PICK_REACH_M * math.sin(a)


def stand_at(object_ne, yaw_rad: float, grasp_xy) -> tuple[float, float]:
    """Where the body must stand (NE, m) for a ground point at ``object_ne`` to be at the body
    frame point ``grasp_xy`` (x forward, y right) with the body heading ``yaw_rad``."""
    x, y = grasp_xy
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return object_ne[0] - (c * x - s * y), object_ne[1] - (s * x + c * y)


def in_body(point_ne, body_ne, yaw_rad: float) -> tuple[float, float]:
    """A ground point (NE, m) in the body frame (x forward, y right) of a body at ``body_ne``."""
    dn, de = point_ne[0] - body_ne[0], point_ne[1] - body_ne[1]
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * dn + s * de, -s * dn + c * de


async def still_pose(telemetry, seconds: float = 1.0) -> tuple[tuple[float, float], float]:
    """The FC's position (NE, m) and heading (rad), averaged over ``seconds`` (its noise)."""
    ns, es, ss, cs = [], [], [], []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end or len(ns) < 5:
        pv = await telemetry.position_velocity_ned()
        hdg = math.radians((await telemetry.heading()).heading_deg)
        ns.append(pv.position.north_m)
        es.append(pv.position.east_m)
        ss.append(math.sin(hdg))
        cs.append(math.cos(hdg))
        await asyncio.sleep(0.05)
    return (sum(ns) / len(ns), sum(es) / len(es)), math.atan2(sum(ss), sum(cs))


class MissionContext:
    """MAVSDK plugins and the companion client for one connected system."""

    def __init__(self, system, log=print):
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.gripper import GripperAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        from morphogear.client import MorphoGearClient

        self.system = system
        self.log = log
        self.action = ActionAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.gripper = GripperAsync(system)
        self.mg = MorphoGearClient(system, ready_wait_s=GROUND_READY_S, log=log)

    async def ned(self) -> tuple[float, float, float]:
        pv = await self.telemetry.position_velocity_ned()
        return pv.position.north_m, pv.position.east_m, pv.position.down_m

    async def landed_and_disarmed(self) -> bool:
        from mavsdk.asyncio.plugins.telemetry import LandedState

        t = self.telemetry
        return not await t.armed() and await t.landed_state() == LandedState.ON_GROUND

    async def until(self, what: str, call, done) -> None:
        """:func:`command_until` with this context's telemetry and log."""
        await command_until(what, call, done, self.telemetry, log=self.log)

    async def fly(self, north_m: float, east_m: float) -> None:
        """Fly ``north_m`` / ``east_m`` from here at the same altitude (MAVSDK goto_location,
        which is ArduPilot's DO_REPOSITION); over once the vehicle is within FLY_ARRIVED_M of
        the target and slower than FLY_SLOWED_M_S, by its own position and velocity estimate.

        Raises:
            MissionError: the goto refused, or not arrived and slowed within FLY_TIMEOUT_S.
        """
        t = self.telemetry
        pos = await t.position()
        lat = pos.latitude_deg + north_m / M_PER_DEG_LAT
        lon = pos.longitude_deg + east_m / (M_PER_DEG_LAT * math.cos(math.radians(pos.latitude_deg)))
        start = await self.ned()
        target = (start[0] + north_m, start[1] + east_m)

        async def offset() -> tuple[float, float, float]:
            """(distance to the target m, closing speed m/s, speed m/s), horizontal distance."""
            pv = await t.position_velocity_ned()
            dn, de = target[0] - pv.position.north_m, target[1] - pv.position.east_m
            v = pv.velocity
            dist = math.hypot(dn, de)
            closing = (v.north_m_s * dn + v.east_m_s * de) / dist if dist > 1e-6 else 0.0
            return dist, closing, math.sqrt(v.north_m_s ** 2 + v.east_m_s ** 2 + v.down_m_s ** 2)

        async def under_way():
            dist, closing, _ = await offset()
            return dist < FLY_ARRIVED_M or closing > FLY_MOVING_M_S

        async def arrived():
            dist, _, speed = await offset()
            return dist < FLY_ARRIVED_M and speed < FLY_SLOWED_M_S

        await self.until("goto", lambda: self.action.goto_location(lat, lon, pos.absolute_altitude_m, 0.0),
                         under_way)
        if not await wait_for(arrived, FLY_TIMEOUT_S):
            dist, _, speed = await offset()
            raise MissionError(f"did not arrive {north_m} m north, {east_m} m east within {FLY_TIMEOUT_S:g} s: "
                               f"{dist:.2f} m off at {speed:.2f} m/s")

    async def pick(self, leg: int, object_ne, height_m: float, kg: float) -> None:
        """Go beside the object standing at ``object_ne`` (local NED, m) and grasp it with leg
        1..4 (the ``pick`` step; see the module doc).

        Raises:
            MissionError: the object could not be brought within PICK_PLACE_M of the grasp point.
            CompanionCommandError: the grasp refused or closed on nothing (its reason).
        """
        grasp_xy = grasp_point_body(leg)
        here, yaw = await still_pose(self.telemetry)
        spot = stand_at(object_ne, yaw, grasp_xy)
        far = math.dist(here, spot)
        if far > PICK_WALK_MAX_M:
            self.log(f"        the object is {far:.1f} m away (over {PICK_WALK_MAX_M} m): fly beside it", flush=True)
            seen = len(self.mg.texts)
            for step in (Step("arm"), Step("takeoff", {"altitude_m": PICK_ALTITUDE_M}),
                         Step("fly", {"north_m": spot[0] - here[0], "east_m": spot[1] - here[1]}), Step("land")):
                await self.run_step(step)

            async def gear_done():
                return any(t.startswith("landed") for t in self.mg.texts[seen:])
            # the FC disarms before the landing gear has levelled and stood: measure after it
            if not await wait_for(gear_done, PICK_GEAR_WAIT_S):
                raise MissionError(f"the landing gear did not say how it landed within {PICK_GEAR_WAIT_S:g} s")
        for _ in range(PICK_PLACE_TRIES):
            here, yaw = await still_pose(self.telemetry)
            x, y = in_body(object_ne, here, yaw)
            off = math.hypot(x - grasp_xy[0], y - grasp_xy[1])
            if off <= PICK_PLACE_M:
                break
            # walk the offset in the body frame (a WALK, not a WALK_TO: the companion's ground
            # estimate may sit a few cm off the FC's position this is measured by)
            dx, dy = x - grasp_xy[0], y - grasp_xy[1]
            direction = math.degrees(math.atan2(dy, dx))
            self.log(f"        the object is {off * 100:.1f} cm from leg {leg}'s grasp point: walk "
                     f"{off * 100:.1f} cm at {direction:.0f} deg (body)", flush=True)
            await self.mg.walk(off, direction, "trot")
        else:
            raise MissionError(f"could not bring the object within {PICK_PLACE_M * 100:.0f} cm of leg {leg}'s "
                               f"grasp point ({off * 100:.1f} cm off after {PICK_PLACE_TRIES} walks)")
        # the ground under the object is taken to be at the height of the FC's local origin
        # (where the robot started): the body stands -down above it (FRD: the ground at +that)
        downs = []
        for _ in range(10):                     # averaged over half a second: the FC's noise
            downs.append((await self.ned())[2])
            await asyncio.sleep(0.05)
        top = (x, y, -sum(downs) / len(downs) - height_m)
        self.log(f"        grasp the {kg:g} kg object with leg {leg} at ({top[0]:.3f}, {top[1]:.3f}, "
                 f"{top[2]:.3f}) m body", flush=True)
        await self.mg.grasp_object(leg, *top, mass_kg=kg)

    async def goto_costs(self, gait: str):
        """What walking with ``gait`` and a hop flight cost, from the FC's params (its battery
        model's currents, its speeds) and gait.toml.

        Raises:
            MissionError: the FC has no such param (a real ArduCopter has no battery model).
        """
        from mavsdk.asyncio.plugins.param import ParamAsync, ParamError

        from foundation.params import load_gait
        from morphogear.client import GotoCosts

        param = ParamAsync(self.system)
        values = {}
        for name in ("SIM_BATT_HOVER_A", "SIM_BATT_IDLE_A", "WPNAV_SPEED", "WPNAV_SPEED_UP", "LAND_SPEED"):
            try:
                values[name] = float(await param.get_param_float(name))
            except ParamError as exc:
                raise MissionError(f"goto: the FC has no {name} ({exc}): no battery model to weigh walking "
                                   "against flying") from None
        g = load_gait()
        spec = getattr(g, "canter" if gait == "canter_assisted" else gait)
        return GotoCosts(walk_speed_m_s=g.common.step_length_m / spec.cycle_s, walk_extra_s=2 * g.common.transition_s,
                         walk_current_a=values["SIM_BATT_IDLE_A"], hover_current_a=values["SIM_BATT_HOVER_A"],
                         climb_m_s=values["WPNAV_SPEED_UP"] / 100.0, cruise_m_s=values["WPNAV_SPEED"] / 100.0,
                         descent_m_s=values["LAND_SPEED"] / 100.0)

    async def goto(self, north_m: float, east_m: float, up_m: float = 0.0, gait: str = "trot"):
        """Walk or hop-fly to (north, east) m local NED, ``up_m`` higher (the ``goto`` step):
        chooses by :func:`morphogear.client.choose_goto`, says which and why, runs it; returns
        the :class:`morphogear.client.GotoChoice`."""
        from morphogear.client import GotoCosts, choose_goto

        here = await self.ned()
        dn, de = north_m - here[0], east_m - here[1]
        choice = choose_goto(math.hypot(dn, de), up_m, await self.goto_costs(gait))
        self.log(f"        goto ({north_m:g}, {east_m:g}) m, {math.hypot(dn, de):.2f} m away, {up_m:+.2f} m: "
                 f"{choice.mode}, {choice.why}", flush=True)
        if choice.mode == "walk":
            await self.mg.walk_to(north_m, east_m, gait)
        else:
            hop = GotoCosts.__dataclass_fields__["hop_altitude_m"].default + max(up_m, 0.0)
            for step in (Step("arm"), Step("takeoff", {"altitude_m": hop}),
                         Step("fly", {"north_m": dn, "east_m": de}), Step("land")):
                await self.run_step(step)
        return choice

    async def run_step(self, step: Step) -> None:
        from mavsdk.asyncio.plugins.telemetry import FlightMode

        a, t = step.args, self.telemetry
        k = step.kind

        async def armed():
            return bool(await t.armed())

        async def disarmed():
            return not await t.armed()

        if k == "wait_healthy":
            if not await wait_for(lambda: vehicle_ready(t), a.get("timeout_s", 30.0)):
                raise MissionError(f"vehicle not healthy: {await t.health()} (flight mode "
                                   f"{FlightMode(await t.flight_mode()).name})")
        elif k == "arm":
            await self.until("arm", lambda: arm_from_ground(self.action, t), armed)
        elif k == "disarm":
            await self.until("disarm", self.action.disarm, disarmed)
        elif k == "takeoff":
            alt = a["altitude_m"]
            await self.action.set_takeoff_altitude(alt)        # kept by MAVSDK for ArduPilot: no message

            async def take_off():
                # ArduCopter disarms by itself DISARM_DELAY s after arming on the ground: takeoffs
                # lost on a lossy link can outlast it, so arm again first when that happened
                if not await t.armed():
                    self.log("        takeoff: the vehicle is disarmed; arming again", flush=True)
                    await self.until("arm", lambda: arm_from_ground(self.action, t), armed)
                await self.action.takeoff()
            await command_until("takeoff", take_off, lambda: left_ground(t), t, tries=TAKEOFF_TRIES, transient=disarmed,
                                log=self.log)

            async def at_alt():
                return abs((await t.position()).relative_altitude_m - alt) < 0.3
            if not await wait_for(at_alt, 30.0):
                raise MissionError(f"did not reach {alt} m; vehicle {await flight_state(t)}")
            await asyncio.sleep(1.0)
        elif k == "fly":
            await self.fly(a.get("north_m", 0.0), a.get("east_m", 0.0))
        elif k == "land":
            async def landing():
                return await t.flight_mode() == FlightMode.LAND or await self.landed_and_disarmed()
            await self.until("land", self.action.land, landing)
            if not await wait_for(self.landed_and_disarmed, 60.0):
                raise MissionError(f"not landed and disarmed 60 s after LAND; vehicle {await flight_state(t)}")
        elif k == "rtl":
            async def returning():
                return await t.flight_mode() == FlightMode.RETURN_TO_LAUNCH or await self.landed_and_disarmed()
            await self.until("rtl", self.action.return_to_launch, returning)
            if not await wait_for(self.landed_and_disarmed, 120.0):
                raise MissionError(f"not landed and disarmed 120 s after RTL; vehicle {await flight_state(t)}")
        elif k == "walk":
            # companion commands: the client resends a timed-out one itself, with its request id
            await self.mg.walk(a["distance_m"], a.get("direction_deg", 0.0), a.get("gait", "trot"),
                               a.get("speed_fraction", 1.0))
        elif k == "walk_path":
            def reached(i, ne):
                self.log(f"  waypoint {i + 1}/{len(a['waypoints'])} reached: ({ne[0]:.2f}, {ne[1]:.2f}) m NED")
            await self.mg.walk_path(a["waypoints"], a.get("gait", "trot"), a.get("speed_fraction", 1.0),
                                    a.get("accept_m", WALK_TO_ACCEPT_M), on_waypoint=reached)
        elif k == "turn":
            await self.mg.turn(a["yaw_deg"])
        elif k == "limb":
            await self.mg.limb_move(a["leg"], a["x_m"], a["y_m"], a["z_m"])
        elif k == "limb_return":
            await self.mg.limb_return(a["leg"])
        elif k == "grasp":
            from mavsdk.asyncio.plugins.gripper import GripperError

            # the companion acks the grab with what the servo shows: ACCEPTED holding, FAILED
            # closed on nothing (its STATUSTEXT says how far from closed the servo stopped)
            try:
                await self.gripper.grab(a["leg"])
                self.log(f"        gripper {a['leg']} holds", flush=True)
            except GripperError as exc:
                if a.get("must_hold", True):
                    raise MissionError(f"gripper {a['leg']} does not hold: {exc}") from None
                self.log(f"        gripper {a['leg']} closed, holding nothing ({exc}; must_hold = false)",
                         flush=True)
        elif k == "release":
            await self.gripper.release(a["leg"])
            await asyncio.sleep(1.0)
        elif k == "goto":
            await self.goto(a["north_m"], a["east_m"], a.get("up_m", 0.0), a.get("gait", "trot"))
        elif k == "pick":
            await self.pick(a["leg"], (a["north_m"], a["east_m"]), a["height_m"], a["kg"])
        elif k == "prepare_takeoff":
            await self.mg.prepare_takeoff()
        elif k == "sleep":
            await asyncio.sleep(a["seconds"])
        else:   # check_step keeps this unreachable
            raise MissionError(f"unknown step {k!r}")


def route_mavsdk_log(log=print) -> None:
    """Show MAVSDK's warnings and the vehicle's STATUSTEXTs (as ``> text``); drop its debug
    chatter. MAVSDK logs from its C++ core, so this goes through ``mavsdk.logging``."""
    from mavsdk.logging import LogLevel, log_subscribe

    def handler(level, message, file, line):
        if message.startswith("MAVLink: "):
            log(f"        > {message.removeprefix('MAVLink: ')}", flush=True)
        elif level >= LogLevel.WARN:
            log(f"        mavsdk {level.name.lower()}: {message}", flush=True)
        return True

    log_subscribe(handler)


async def run_mission(steps: list[Step], connection: str = "udpin://0.0.0.0:14540",
                      discover_timeout_s: float = 30.0, stop_on_failure: bool = True,
                      log=print) -> MissionReport:
    """Connect MAVSDK, run ``steps`` in order, return the report (never raises for a step)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    steps = [check_step(s) for s in steps]
    route_mavsdk_log(log)
    report = MissionReport()
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await m.add_any_connection(connection)
        system = await m.first_autopilot(timeout_s=discover_timeout_s)
        if system is None:
            raise MissionError(f"no autopilot on {connection} within {discover_timeout_s} s")
        ctx = MissionContext(system, log)
        t0 = time.monotonic()
        recording = True

        async def record():
            while recording:
                try:
                    n, e, d = await ctx.ned()
                    report.track_ned_m.append((time.monotonic() - t0, n, e, d))
                except Exception:  # telemetry not there yet
                    pass
                await asyncio.sleep(0.2)

        rec = asyncio.create_task(record())
        async with ctx.mg:
            for i, step in enumerate(steps, 1):
                log(f"[{i:2}/{len(steps)}] {step.describe()} ...", flush=True)
                s0 = time.monotonic()
                first = len(report.track_ned_m)
                try:
                    await ctx.run_step(step)
                    res = StepResult(step, True, time.monotonic() - s0)
                except Exception as exc:   # report every failure with its reason
                    res = StepResult(step, False, time.monotonic() - s0, f"{type(exc).__name__}: {exc}")
                report.results.append(res)
                if step.kind in ("walk", "walk_path"):
                    report.walk_segments.append((first, len(report.track_ned_m)))
                log(f"        {'ok' if res.ok else 'FAILED'} in {res.seconds:.1f} s"
                    + ("" if res.ok else f": {res.error}"), flush=True)
                if not res.ok and stop_on_failure:
                    break
            report.final_ned_m = await ctx.ned()
            report.final_armed = await ctx.telemetry.armed()
        recording = False
        await rec
    finally:
        m.destroy()
    return report
