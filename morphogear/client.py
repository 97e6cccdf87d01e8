"""Client helper for MAVSDK mission scripts: the companion's commands as awaitable calls.

Built on MAVSDK 4.x's own ``mavlink_direct`` plugin (``send_command`` retries, waits through
``IN_PROGRESS`` acks for the final one; ``subscribe_message`` streams the companion's STATUSTEXT
and its MORPHOGEAR_STATUS, which MAVSDK decodes once the client has loaded the project's
dialect, ``foundation/dialect/morphogear.xml``, with ``load_custom_xml``)::

    from mavsdk.asyncio import Mavsdk, Configuration, ComponentType
    from morphogear.client import MorphoGearClient

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
        await m.add_any_connection("udpin://0.0.0.0:14540")
        system = await m.first_autopilot(10.0)
        async with MorphoGearClient(system) as mg:
            await mg.walk(1.0, direction_deg=0, gait="trot")     # returns when the walk is done
            await mg.prepare_takeoff()

Every call sends one command to the companion (1/191) and returns when its final ack came
back ACCEPTED. Otherwise it raises :class:`CommandDenied` (refused: a guard or bad
parameters), :class:`CommandFailed` (started but aborted), :class:`CommandCancelled`
(superseded or stopped) or :class:`CommandUnsupported`, each carrying the companion's
STATUSTEXT reason, or :class:`CompanionTimeout` when no final ack arrived.

The commands go out under the dialect's ids (``MAV_CMD_MORPHOGEAR_*``, 61000-61007). The
companion's state is read from MORPHOGEAR_STATUS only (:attr:`MorphoGearClient.status`): it sends
one at 5 Hz whatever else it publishes, so the NAMED_VALUE_FLOATs (kept for ground stations
without the dialect, at 1 Hz) are not read.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import random
from dataclasses import dataclass

from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkDirectResult, MavlinkMessage

from foundation import dialect
from foundation import protocol as P
from foundation.errors import MorphoGearError
from foundation.protocol import CompanionStatus, Faults, MavResult, SupervisorState

REASON_WAIT_S = 0.5      # how long to wait for the STATUSTEXT reason after a refusal


class CompanionCommandError(MorphoGearError):
    """A companion command did not end ACCEPTED. ``result`` (MavResult), ``reason`` (text)."""

    def __init__(self, command: int, result: MavResult | None, reason: str):
        self.command = command
        self.result = result
        self.reason = reason
        name = P.COMMAND_NAMES.get(command, str(command))
        what = result.name if result is not None else "no final ack"
        super().__init__(f"{name} {what}: {reason}" if reason else f"{name} {what}")


class CommandDenied(CompanionCommandError):
    """Refused before anything moved (a guard, or bad parameters)."""


class CommandFailed(CompanionCommandError):
    """Started but aborted (a fault, a lost link, an unreachable target)."""


class CommandCancelled(CompanionCommandError):
    """Superseded by a newer command or stopped by STOP_AND_STAND."""


class CommandUnsupported(CompanionCommandError):
    """The companion does not know the command."""


class CompanionTimeout(CompanionCommandError):
    """No final ack arrived (the companion is not there, or stopped answering)."""


def dialect_messages_xml() -> str:
    """The dialect's own definitions (enums and MORPHOGEAR_STATUS) without its ``<include>``:
    MAVSDK already knows the standard messages, and ``load_custom_xml`` takes the text, not a
    folder where the included files could be found."""
    text = dialect.xml_text()
    tag = f"<include>{dialect.INCLUDE}</include>"
    if tag not in text:
        raise MorphoGearError(f"{dialect.XML_PATH}: expected {tag}")
    return text.replace(tag, "")


GROUND_MOTIONS = (P.WalkRequest, P.WalkToRequest, P.TurnRequest, P.LimbMoveRequest)

_ERRORS = {MavResult.DENIED: CommandDenied, MavResult.TEMPORARILY_REJECTED: CommandDenied,
           MavResult.FAILED: CommandFailed, MavResult.CANCELLED: CommandCancelled,
           MavResult.UNSUPPORTED: CommandUnsupported}


# ---- walk or fly to a ground point (the mission step goto) ------------------------------------

FLY_IF_HIGHER_M = 0.4       # the paper's authors' fly-or-walk node: a target this much higher is flown to


@dataclass(frozen=True)
class GotoCosts:
    """What a walk and a hop flight cost, from the FC's battery model and speeds.

    walk_speed_m_s: the gait's speed (step length / cycle); walk_extra_s: its start and stop
    transitions; walk_current_a: the current drawn while walking (the battery model's
    SIM_BATT_IDLE_A: avionics and servos); hover_current_a: at hover (SIM_BATT_HOVER_A);
    climb_m_s, cruise_m_s, descent_m_s: WPNAV_SPEED_UP, WPNAV_SPEED, LAND_SPEED (m/s);
    hop_altitude_m: the hop's height above the start; flight_extra_s: arming, spooling and
    settling before and after.
    """

    walk_speed_m_s: float
    walk_extra_s: float
    walk_current_a: float
    hover_current_a: float
    climb_m_s: float
    cruise_m_s: float
    descent_m_s: float
    hop_altitude_m: float = 2.0
    flight_extra_s: float = 6.0


@dataclass(frozen=True)
class GotoChoice:
    """Walk or fly, why, and the times (s) and charges (mAh) of both."""

    mode: str                   # "walk" | "fly"
    why: str
    walk_s: float
    fly_s: float
    walk_mah: float
    fly_mah: float


def choose_goto(distance_m: float, up_m: float, costs: GotoCosts) -> GotoChoice:
    """Walk or hop-fly to a ground point ``distance_m`` away and ``up_m`` higher (m): fly when
    the target is more than FLY_IF_HIGHER_M higher (the legs do not climb it), else whichever
    the battery model says costs less charge.

    Raises:
        ValueError: a negative or non-finite distance, a non-finite height, a cost that is not
            positive (a speed) or negative (a current).
    """
    if not (math.isfinite(distance_m) and distance_m >= 0):
        raise ValueError(f"distance must be a number of m >= 0, got {distance_m!r}")
    if not math.isfinite(up_m):
        raise ValueError(f"height difference must be a number of m, got {up_m!r}")
    c = costs
    for name in ("walk_speed_m_s", "climb_m_s", "cruise_m_s", "descent_m_s"):
        if not getattr(c, name) > 0:
            raise ValueError(f"{name} must be > 0, got {getattr(c, name)!r}")
    for name in ("walk_current_a", "hover_current_a", "walk_extra_s", "flight_extra_s", "hop_altitude_m"):
        if not getattr(c, name) >= 0:
            raise ValueError(f"{name} must be >= 0, got {getattr(c, name)!r}")
    walk_s = distance_m / c.walk_speed_m_s + c.walk_extra_s
    climb = c.hop_altitude_m + max(up_m, 0.0)
    fly_s = climb / c.climb_m_s + distance_m / c.cruise_m_s + (climb - up_m) / c.descent_m_s + c.flight_extra_s
    walk_mah = c.walk_current_a * walk_s / 3.6
    fly_mah = c.hover_current_a * fly_s / 3.6
    costs_text = (f"walking {walk_s:.0f} s, {walk_mah:.0f} mAh; flying {fly_s:.0f} s, {fly_mah:.0f} mAh "
                  "(the battery model)")
    if up_m > FLY_IF_HIGHER_M:
        return GotoChoice("fly", f"the target is {up_m:.2f} m higher, over the {FLY_IF_HIGHER_M} m the legs "
                                 f"step up; {costs_text}", walk_s, fly_s, walk_mah, fly_mah)
    if fly_mah < walk_mah:
        return GotoChoice("fly", f"flying costs less: {costs_text}", walk_s, fly_s, walk_mah, fly_mah)
    return GotoChoice("walk", f"walking costs less: {costs_text}", walk_s, fly_s, walk_mah, fly_mah)


class MorphoGearClient:
    """Async client of the companion component, for one MAVSDK ``System``.

    Args:
        system: a ``mavsdk.asyncio`` System (e.g. from ``first_autopilot``).
        sysid, compid: the companion's MAVLink id (1/191).
        timeout_retries: how often a command whose final ack never came (MAVSDK TIMEOUT) is
            sent again, with the same request id (param7), before CompanionTimeout.
        ready_wait_s: how long a ground motion waits for the companion to be ready, and is
            asked again after a refusal that passes by itself (see :meth:`send`); 0: sent once.
        log: ``log(text, flush=True)`` for those new tries (default: silent).
    """

    def __init__(self, system, sysid: int = P.COMPANION_SYSID, compid: int = P.COMPANION_COMPID,
                 timeout_retries: int = 2, ready_wait_s: float = 0.0, log=None):
        self._system = system
        self.sysid = sysid
        self.compid = compid
        self._direct: MavlinkDirectAsync | None = None
        self._tasks: list[asyncio.Task] = []
        self.status: CompanionStatus | None = None   # the companion's latest MORPHOGEAR_STATUS
        self.statuses_received = 0
        self.last_fault_status = 0                # the index of the latest status showing a servo fault
        self.texts: list[str] = []                # STATUSTEXTs of the companion, reassembled
        self._texts = P.StatusTextAssembler()
        self._changed: asyncio.Condition | None = None
        self._request_id = random.randrange(P.MAX_REQUEST_ID - 1)   # last request id used
        self.timeout_retries = timeout_retries
        self.ready_wait_s = ready_wait_s
        self.log = log if log is not None else (lambda *a, **k: None)

    async def __aenter__(self) -> MorphoGearClient:
        self._direct = MavlinkDirectAsync(self._system)
        self._changed = asyncio.Condition()
        try:
            await self._direct.load_custom_xml(dialect_messages_xml())
        except MavlinkDirectError as exc:
            raise MorphoGearError(f"MAVSDK did not take the morphogear dialect: {exc}") from exc
        for name in ("STATUSTEXT", "MORPHOGEAR_STATUS"):
            self._tasks.append(asyncio.create_task(self._listen(name)))
        await asyncio.sleep(0)
        return self

    async def __aexit__(self, *exc) -> None:
        for task in self._tasks:
            task.cancel()
        # a listener that ended with an error (e.g. the system went away) must not mask the
        # exception leaving the ``async with`` block
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()

    # -----------------------------------------------------------------------------------------
    # Telemetry

    async def _listen(self, name: str) -> None:
        async for msg in self._direct.subscribe_message(name):
            if msg.system_id != self.sysid or msg.component_id != self.compid:
                continue
            fields = json.loads(msg.fields_json)
            if name == "STATUSTEXT":
                text = self._assemble(fields)
                if text is None:
                    continue
                self.texts.append(text)
                del self.texts[:-200]
                async with self._changed:
                    self._changed.notify_all()
            else:
                await self._take_status(CompanionStatus.from_fields(fields))

    async def _take_status(self, status: CompanionStatus) -> None:
        self.status = status
        self.statuses_received += 1
        if status.faults & Faults.SERVO_FAULT:
            self.last_fault_status = self.statuses_received
        async with self._changed:
            self._changed.notify_all()

    def _assemble(self, fields: dict) -> str | None:
        return self._texts.add(fields.get("text", ""), int(fields.get("id", 0)))

    @property
    def state(self) -> SupervisorState | None:
        """The companion's supervisor state from its latest MORPHOGEAR_STATUS (None before one)."""
        return self.status.state if self.status is not None else None

    async def wait_for_state(self, state: SupervisorState, timeout_s: float = 10.0) -> None:
        """Wait until the companion reports ``state``. Raises TimeoutError."""
        async def reached():
            async with self._changed:
                await self._changed.wait_for(lambda: self.state == state)
        await asyncio.wait_for(reached(), timeout_s)

    async def wait_ground_ready(self, timeout_s: float, after: int = 0) -> CompanionStatus:
        """Wait for a MORPHOGEAR_STATUS, the ``after``-th received or a later one, that shows
        neither a servo fault nor a lost FC link (the faults a ground motion is refused for);
        return it. ``after=0`` takes the latest already there. Raises TimeoutError naming the
        faults the last status showed."""
        bad = Faults.SERVO_FAULT | Faults.FC_LINK_LOST

        def ready() -> bool:
            return (self.status is not None and self.statuses_received >= after
                    and not self.status.faults & bad)

        try:
            async with self._changed:
                await asyncio.wait_for(self._changed.wait_for(ready), timeout_s)
        except TimeoutError:
            seen = ("no MORPHOGEAR_STATUS" if self.status is None
                    else f"faults {self.status.faults!r}" if self.status.faults & bad
                    else f"no new MORPHOGEAR_STATUS after the {after}th")
            raise TimeoutError(f"companion not ready for a ground motion within {timeout_s:g} s: {seen}") from None
        return self.status

    # -----------------------------------------------------------------------------------------
    # Commands

    async def walk(self, distance_m: float, direction_deg: float = 0.0, gait: str = "trot",
                   speed_fraction: float = 1.0, frame: str = "body", as_asked: bool = False) -> None:
        """Walk ``distance_m`` along ``direction_deg`` (body: 0 forward, 90 right; or a NED
        bearing with ``frame="local"``) with ``gait`` (trot, canter, gallop, canter_assisted).
        With rotor assist on, a canter walks the straight-body plan (canter_assisted) unless
        ``as_asked``. Returns when the walk is done. Raises ValueError for a gait or frame
        name, a CompanionCommandError."""
        if gait not in P.GAITS:
            raise ValueError(f"gait must be one of {P.GAITS}, got {gait!r}")
        if frame not in ("body", "local"):
            raise ValueError(f"frame must be 'body' or 'local', got {frame!r}")
        req = P.WalkRequest(distance_m, math.radians(direction_deg), gait, speed_fraction,
                            P.FRAME_BODY if frame == "body" else P.FRAME_LOCAL_NED,
                            P.PLAN_AS_ASKED if as_asked else P.PLAN_AUTO)
        await self.send(req)

    async def ground_pose(self, timeout_s: float = 5.0) -> tuple[float, float, float]:
        """(north m, east m, yaw rad), local NED, from the companion's ground estimate (its
        MORPHOGEAR_STATUS). Raises TimeoutError while no status carries one."""
        async def known():
            async with self._changed:
                await self._changed.wait_for(lambda: self.status is not None and self.status.ground is not None)
        await asyncio.wait_for(known(), timeout_s)
        g = self.status.ground
        return g.north_m, g.east_m, g.yaw_rad

    async def walk_to(self, north_m: float, east_m: float, gait: str = "trot", speed_fraction: float = 1.0,
                      accept_m: float = P.WALK_TO_ACCEPT_M, as_asked: bool = False) -> None:
        """Walk to the point (``north_m``, ``east_m``), local NED (the FC's local frame, which
        the companion's ground estimate shares), with ``gait``: the companion keeps the line on
        its estimate and walks on until within ``accept_m`` (WALK_TO). Consecutive calls walk
        a path: each line starts at the last target. Returns when there; raises a
        CompanionCommandError with the reason (refused, or the distance left)."""
        if gait not in P.GAITS:
            raise ValueError(f"gait must be one of {P.GAITS}, got {gait!r}")
        await self.send(P.WalkToRequest(north_m, east_m, gait, speed_fraction, accept_m,
                                        P.PLAN_AS_ASKED if as_asked else P.PLAN_AUTO))

    async def walk_path(self, waypoints_ne_m, gait: str = "trot", speed_fraction: float = 1.0,
                        accept_m: float = P.WALK_TO_ACCEPT_M, relative: bool = True,
                        on_waypoint=None) -> tuple[float, float]:
        """Walk the polyline ``waypoints_ne_m`` ((north, east) m pairs; with ``relative``,
        from where the robot stands now by the ground estimate, else local NED), one WALK_TO
        per waypoint: the corners stay on the path. ``on_waypoint(i, (n, e))`` is called as
        each is reached. Returns the local NED origin the path was taken from."""
        pts = [(float(n), float(e)) for n, e in waypoints_ne_m]
        if not pts:
            raise ValueError("a path needs at least one waypoint")
        n0, e0 = (await self.ground_pose())[:2] if relative else (0.0, 0.0)
        for i, (n, e) in enumerate(pts):
            await self.walk_to(n0 + n, e0 + e, gait, speed_fraction, accept_m)
            if on_waypoint is not None:
                on_waypoint(i, (n0 + n, e0 + e))
        return n0, e0

    async def stop_and_stand(self) -> None:
        """Stop any gait or limb motion at the next safe point and stand."""
        await self.send(P.StopAndStandRequest(takeoff_pose=False))

    async def prepare_takeoff(self) -> None:
        """Stop, return the legs to the stance (landing-gear) pose and open every gripper."""
        await self.send(P.StopAndStandRequest(takeoff_pose=True))

    async def turn(self, yaw_deg: float, speed_fraction: float = 1.0) -> None:
        """Turn in place by ``yaw_deg`` (positive clockwise from above)."""
        await self.send(P.TurnRequest(math.radians(yaw_deg), speed_fraction))

    async def rotor_assist(self, weight_fraction: float | None, enabled: bool = True) -> None:
        """Let the rotors carry ``weight_fraction`` of the weight while walking (None: the
        companion's default), from the next walk on; ``enabled=False`` switches it off. The
        companion spins the rotors up before that walk's gait and down after it."""
        await self.send(P.RotorAssistRequest(weight_fraction, enabled))

    async def limb_move(self, leg: int, x_m: float, y_m: float, z_m: float) -> None:
        """Hand leg 1..4 to manipulation and move its foot to (x, y, z) m, body frame FRD."""
        await self.send(P.LimbMoveRequest(self._leg(leg), (x_m, y_m, z_m)))

    async def grasp_object(self, leg: int, x_m: float, y_m: float, z_m: float, mass_kg: float) -> None:
        """Grasp with leg 1..4 the object whose top face is centred at (x, y, z) m, body frame
        FRD as the robot stands now, declared ``mass_kg`` heavy (LIMB_MOVE param6): the leg comes
        down on it from above and closes. Returns once the gripper's servo shows it holds (the
        robot may then take off with it, within the companion's payload limits).

        Raises:
            ValueError: a mass that is not a positive number.
            CommandFailed: the gripper closed on nothing (the leg stays at the target, the
                gripper open again), or the target is out of reach; CommandDenied: refused
                (too heavy, another leg in manipulation, armed ...), with the companion's reason.
        """
        if not (isinstance(mass_kg, (int, float)) and math.isfinite(mass_kg) and mass_kg > 0):
            raise ValueError(f"the object's mass must be a positive number of kg, got {mass_kg!r}")
        await self.send(P.LimbMoveRequest(self._leg(leg), (x_m, y_m, z_m), payload_kg=float(mass_kg)))

    async def limb_return(self, leg: int) -> None:
        """Bring leg 1..4 back from manipulation to the stance."""
        await self.send(P.LimbMoveRequest(self._leg(leg), None))

    async def gripper(self, leg: int, grab: bool) -> None:
        """Close (``grab=True``) or open the gripper of leg 1..4 (MAV_CMD_DO_GRIPPER)."""
        await self.send(P.GripperRequest(self._leg(leg), grab))

    async def calibrate(self, save: bool = False, hold_s: float = 0.8, move_s: float = 1.2,
                        max_sigma_deg: float = 0.5, text_wait_s: float = 2.0) -> list[str]:
        """Run the hip-yaw calibration in the companion (CALIBRATE): the body-shift routine on
        four feet (about 40 s with the defaults), the fit, and with ``save`` the companion's
        calibration.toml (applied at its next start). Returns the companion's result lines
        (its STATUSTEXTs starting ``calibration:``, without the prefix). Raises a
        CompanionCommandError with the reason when refused, aborted or the fit is untrusted."""
        seen = len(self.texts)
        await self.send(P.CalibrateRequest(save, hold_s, move_s, max_sigma_deg))
        loop = asyncio.get_running_loop()
        deadline = loop.time() + text_wait_s

        def lines():
            return [t.removeprefix(P.CALIBRATION_TEXT) for t in self.texts[seen:]
                    if t.startswith(P.CALIBRATION_TEXT)]

        # the result lines go out before the final ack, but MAVSDK may hand them over after it
        while not any(x.startswith(("saved", "dry run")) for x in lines()) and loop.time() < deadline:
            with contextlib.suppress(TimeoutError):
                async with self._changed:
                    await asyncio.wait_for(self._changed.wait(), max(0.01, deadline - loop.time()))
        return lines()

    @staticmethod
    def _leg(leg: int) -> int:
        if leg not in (1, 2, 3, 4):
            raise ValueError(f"leg must be 1..4, got {leg!r}")
        return leg - 1

    async def send(self, request: P.Request) -> None:
        """Send any companion request and wait for its final ack (see the module docstring).

        With ``ready_wait_s`` > 0, a ground motion (walk, walk to, turn, limb move, prepare
        takeoff; not a plain stop, which a servo fault has already done) first waits
        up to that long for the companion's status to show it free of the faults such a motion
        is refused for (then goes out whatever the status shows, so a refusal names its
        reason), and one refused for a reason that passes by itself (``P.PASSING_REFUSALS``: a
        servo fault the leg loop clears once feedback is back, the legs still returning to
        stance after start-up; or a refusal whose reason text was lost while the status showed
        a servo fault) is sent again, as a new request, once a later status shows the fault
        gone, until that bound. Each new try is logged."""
        command, params = P.encode_request(request)
        moves = isinstance(request, GROUND_MOTIONS) or (isinstance(request, P.StopAndStandRequest)
                                                        and request.takeoff_pose)
        if self.ready_wait_s <= 0 or not moves:
            await self.command(command, params)
            return
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.ready_wait_s
        with contextlib.suppress(TimeoutError):
            await self.wait_ground_ready(self.ready_wait_s)
        while True:
            before = self.statuses_received
            try:
                await self.command(command, params)
                return
            except CommandDenied as exc:
                passing = (exc.reason.endswith(P.PASSING_REFUSALS)
                           or (not exc.reason and self.last_fault_status > before))
                left = deadline - loop.time()
                if not passing or left <= 0:
                    if passing and not exc.reason:        # its STATUSTEXT lost: say what the status showed
                        raise CommandDenied(command, exc.result, "reason lost; the companion's status showed a "
                                            f"servo fault for {self.ready_wait_s:g} s") from exc
                    raise
                self.log(f"        {P.COMMAND_NAMES.get(command, command)} refused for now "
                         f"({exc.reason or 'reason lost; the status showed a servo fault'}): asking again once "
                         f"the status shows it clear (within {left:.1f} s)", flush=True)
                with contextlib.suppress(TimeoutError):
                    await self.wait_ground_ready(left, after=self.statuses_received + 1)

    async def command(self, command: int, params: tuple[float, ...]) -> int:
        """Send COMMAND_LONG ``command`` to the companion; return the final ack's progress.

        Raises:
            CompanionCommandError subclasses, with the companion's STATUSTEXT reason.
        """
        if self._direct is None:
            raise RuntimeError("use 'async with MorphoGearClient(system) as mg:'")
        params = tuple(float(p) for p in params)
        if command in P.COMPANION_COMMANDS and command != P.CMD_DO_GRIPPER and params[6] == 0.0:
            # a request id (param7) of this command: kept by its retries, so the companion can
            # tell "the same command again, its final ack was lost" from "a new command"
            self._request_id = self._request_id % (P.MAX_REQUEST_ID - 1) + 1
            params = (*params[:6], float(self._request_id))
        fields = {"target_system": self.sysid, "target_component": self.compid, "command": command,
                  "confirmation": 0}
        fields.update({f"param{i + 1}": p for i, p in enumerate(params)})
        msg = MavlinkMessage("COMMAND_LONG", 0, 0, self.sysid, self.compid, json.dumps(fields))
        seen_texts = len(self.texts)
        for attempt in range(1 + self.timeout_retries):
            try:
                ack = await self._direct.send_command(msg)
                break
            except MavlinkDirectError as exc:
                if exc.result != MavlinkDirectResult.TIMEOUT:
                    raise CompanionTimeout(command, None, f"MAVSDK: {exc.result.name}") from exc
                if attempt == self.timeout_retries:
                    raise CompanionTimeout(command, None,
                                           "no final COMMAND_ACK (companion not answering?)") from exc
                # the final ack may be what was lost: the same request again is answered with
                # the result the companion has, never run twice
        data = json.loads(ack.fields_json)
        result = MavResult(int(data["result"]))
        if result == MavResult.ACCEPTED:
            return int(data.get("progress", 0))
        reason = await self._reason(command, result, params, seen_texts)
        raise _ERRORS.get(result, CommandFailed)(command, result, reason)

    async def _reason(self, command: int, result: MavResult, params, seen: int) -> str:
        """The STATUSTEXT the companion sent with a refusal (it may trail the ack a little)."""
        prefix = f"{P.COMMAND_NAMES.get(command, str(command))} {result.name}: "
        loop = asyncio.get_running_loop()
        deadline = loop.time() + REASON_WAIT_S
        while True:
            for text in reversed(self.texts[seen:]):
                if text.startswith(prefix):
                    return text[len(prefix):]
            left = deadline - loop.time()
            if left <= 0:
                return ""
            with contextlib.suppress(TimeoutError):
                async with self._changed:
                    await asyncio.wait_for(self._changed.wait(), left)


def mavsdk_connection(text: str) -> str:
    """An argparse ``type``: a link address in either form (``udpin:H:P`` or ``udpin://H:P``,
    ``tcp:H:P`` or ``tcpout://H:P``, ``serial:DEV:BAUD``) as MAVSDK's URL
    (:func:`foundation.addresses.mavsdk_url`); a bad one is a usage error saying what to type."""
    import argparse

    from foundation.addresses import LinkError, mavsdk_url

    try:
        return mavsdk_url(text)
    except LinkError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
