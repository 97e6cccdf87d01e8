"""The leg loop's bus reads: which read each tick takes, and what the reads say about the servos.

The 200 Hz loop does one bus read per tick (a tick must fit in its 5 ms). :class:`ServoWatch`
owns that schedule and the bookkeeping of its results, on the control thread:

- **the schedule**: positions every ``feedback_every`` ticks; every ``health_every`` ticks one
  servo's voltage, temperature, load and error bits instead (a whole-bus health read takes
  5.4 ms at 1 Mbps, more than a tick), round-robin over the 16 servos, every other one a closing
  or holding gripper's while one is (its judge needs its load); the grippers' positions with
  every ``gripper_feedback_every``-th position read, or every one while a gripper is active;
- **faults**: one lost reply (already retried by the driver) is bus life; ``fault_after_ticks``
  failed reads in a row are a fault, reported once; after that the positions are probed only
  every ``fault_probe_every`` ticks (each failed read waits out the driver's timeouts), and the
  fault clears after ``clear_after_reads`` good reads in a row (a bad but not dead bus would
  otherwise flap). A read whose replies were late (:class:`ServoReplyLate`: the bus's I/O
  thread still waited for them when the tick looked) is stale feedback, not a sign the servos
  are gone: it counts in ``servo_errors`` and in its own run, and only
  ``LATE_FAULT_FACTOR * fault_after_ticks`` of them in a row are a fault (an I/O thread that
  never gets its replies in); a read that then fails on the line comes back as that failure.
  A servo's hardware error bits are a fault that only a reboot clears;
- **loads**: the latest health reading of every servo (:attr:`latest`); which feet carry weight
  (a knee servo's load above ``load_threshold``), reported when the count changes;
- **reboots** (``RebootServo``): refused at once for no such servo or a reboot under way, and
  from a fresh read of its knee for a leg that carries weight; then torque back on after the
  boot time.

What it finds goes to the component's callbacks (``servo_fault``, ``servo_fault_cleared``,
``feet_loaded``) through ``component()``, which may return None (a body not yet attached).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from companion.leg_loop.errors import BodyError
from companion.leg_loop.rate_loop import LoopStats
from companion.servo.faults import ServoReplyLate
from foundation.errors import MorphoGearError
from foundation.params import RobotParams

log = logging.getLogger(__name__)

# a rebooted servo answers again, with its RAM at the defaults, within this (an MX boots in tens
# of ms); its torque is switched back on after it
REBOOT_BOOT_S = 0.5
LATE_FAULT_FACTOR = 4       # late reads in a row that are a fault, in units of fault_after_ticks

HW_ERROR_NAMES = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock",
                  5: "overload"}


class ServoWatch:
    """The read schedule and the servo health of one body (see the module doc).

    Args:
        robot: validated params (the servos, which are knees and grippers).
        stats: the loop's counts; every failed read adds to ``servo_errors``.
        health_every: ticks between health reads of one servo (>= 2: a health tick takes the
            place of a position read).
        feedback_every, gripper_feedback_every: ticks between position reads, and position
            reads between the grippers' (>= 1).
        load_threshold: |load| fraction of a knee servo above which its foot counts as loaded.
        fault_after_ticks, fault_probe_every, clear_after_reads: the fault rules (>= 1).
        clock: monotonic seconds.
        component: returns the component to report to, or None.
    """

    def __init__(self, robot: RobotParams, stats: LoopStats, *, health_every: int = 8, feedback_every: int = 1,
                 gripper_feedback_every: int = 8, load_threshold: float = 0.08,
                 fault_after_ticks: int = 3, fault_probe_every: int = 20, clear_after_reads: int = 40,
                 clock: Callable[[], float], component: Callable[[], object | None] = lambda: None):
        if health_every < 2 or gripper_feedback_every < 1 or feedback_every < 1:
            raise ValueError("health_every must be >= 2 (a health tick skips the position read), "
                             "gripper_feedback_every and feedback_every >= 1")
        for name, v in (("fault_after_ticks", fault_after_ticks), ("fault_probe_every", fault_probe_every),
                        ("clear_after_reads", clear_after_reads)):
            if v < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")
        self.health_every, self.feedback_every = health_every, feedback_every
        self.gripper_feedback_every = gripper_feedback_every
        self.load_threshold = load_threshold
        self.fault_after_ticks, self.fault_probe_every = fault_after_ticks, fault_probe_every
        self.clear_after_reads = clear_after_reads
        self.stats, self.clock, self.component = stats, clock, component
        self._ids = [s.id for s in robot.servos]
        self._next = 0
        self.latest: dict = {}                  # servo id -> its latest ServoHealth
        self.knee_ids = [robot.servo(leg, "knee").id for leg in robot.leg_names]
        # servo id -> (leg name, joint, that leg's knee id)
        self._servo_of = {s.id: (s.leg, s.joint, robot.servo(s.leg, "knee").id) for s in robot.servos}
        self.rebooting: tuple[int, int, float] | None = None   # (token, servo id, boot done at)
        self.fault: str | None = None
        self.good_reads = 0
        self.read_failures = 0
        self.health_failures = 0
        self.late_reads = 0                    # reads in a row whose replies were late (ServoReplyLate)
        self.feedback_tick = 0                 # tick of the last good position read
        self._loaded = -1
        self._grip_turn = False                # health reads alternate with an active gripper's
        self._grip_next = 0

    # ---- the schedule ----------------------------------------------------------------------

    def health_tick(self, n: int) -> bool:
        """Tick ``n`` reads one servo's health. With positions every tick a health tick takes
        the position read's place; with positions every N > 1 ticks it falls between them
        (offset 1), so the legs keep their full feedback rate."""
        return n % self.health_every == (1 if self.feedback_every > 1 else 0)

    def reads_on(self, n: int) -> bool:
        """Tick ``n`` reads the positions (one bus read per tick: a health tick has its own)."""
        if n % self.feedback_every or self.health_tick(n):
            return False
        # a servo fault reported already: probe now and then, keep the rate
        return not (self.read_failures >= self.fault_after_ticks and n % self.fault_probe_every)

    def grips_on(self, n: int, grippers_active: bool) -> bool:
        """The grippers ride along half a health period away from the health reads; with every
        position read while one is closing or holding."""
        g = self.gripper_feedback_every
        return n % g == (self.health_every // 2) % g or grippers_active

    def next_health_id(self, active_grippers: list[int]) -> int:
        """The servo whose health the next health read takes: every other one an active
        gripper's (``active_grippers``: their servo ids, each in turn), else the round-robin."""
        if active_grippers:
            self._grip_turn = not self._grip_turn
            if self._grip_turn:
                self._grip_next = (self._grip_next + 1) % len(active_grippers)
                return active_grippers[self._grip_next]
        sid = self._ids[self._next]
        self._next = (self._next + 1) % len(self._ids)
        return sid

    # ---- results ---------------------------------------------------------------------------

    def took_positions(self, tick: int) -> None:
        """A good position read at ``tick``; a reported fault clears after enough of them."""
        self.feedback_tick = tick
        self.read_failures = 0
        self.late_reads = 0
        self.good_reads += 1
        if self.fault is not None and not self.fault.startswith("hardware") \
                and self.good_reads >= self.clear_after_reads:
            self.fault = None
            c = self.component()
            if c is not None:
                c.servo_fault_cleared()

    def _late(self, exc: ServoReplyLate) -> None:
        self.late_reads += 1
        if self.late_reads >= LATE_FAULT_FACTOR * self.fault_after_ticks:
            self.report_fault(f"{exc} ({self.late_reads} reads in a row)")

    def read_failed(self, exc: MorphoGearError) -> None:
        """A position read failed (the driver has retried already), or came late."""
        self.stats.servo_errors += 1
        if self.rebooting is not None:
            self.good_reads = 0
            return          # a booting servo does not answer: not a fault while it boots
        if isinstance(exc, ServoReplyLate):
            # stale feedback, not news of the servos: the good reads in a row that clear a
            # fault go on counting (a late read that then fails on the line comes back as
            # that failure, which does reset them)
            self._late(exc)
            return
        self.good_reads = 0
        self.read_failures += 1
        if self.read_failures >= self.fault_after_ticks:
            self.report_fault(str(exc))

    def health_failed(self, exc: MorphoGearError) -> None:
        self.stats.servo_errors += 1
        if self.rebooting is not None:
            return
        if isinstance(exc, ServoReplyLate):
            self._late(exc)
            return
        self.health_failures += 1
        if self.health_failures >= self.fault_after_ticks:
            self.report_fault(str(exc))

    def took_health(self, health: list) -> bool:
        """Health readings in; False (and a fault) when one shows hardware error bits."""
        self.health_failures = 0
        self.late_reads = 0
        for h in health:
            if h.hardware_error:
                bits = [name for b, name in HW_ERROR_NAMES.items() if h.hardware_error >> b & 1]
                self.report_fault(f"hardware error on servo {h.servo_id}: {', '.join(bits) or h.hardware_error}")
                return False
        for h in health:
            self.latest[h.servo_id] = h
        if self._next == 0:                 # a whole round of the bus: how many feet carry weight
            loaded = sum(1 for i in self.knee_ids
                         if i in self.latest and abs(self.latest[i].load_fraction) > self.load_threshold)
            if loaded != self._loaded:
                self._loaded = loaded
                c = self.component()
                if c is not None:
                    c.feet_loaded(loaded)
        return True

    def knees_loaded(self) -> tuple[list[bool], bool]:
        """Each leg's foot loaded by its knee's latest reading, and whether every knee has one."""
        hs = [self.latest.get(k) for k in self.knee_ids]
        return ([h is not None and abs(h.load_fraction) > self.load_threshold for h in hs],
                all(h is not None for h in hs))

    def report_fault(self, reason: str) -> None:
        """Report a servo fault once (the same reason again says nothing)."""
        if reason == self.fault:
            return
        self.fault = reason
        log.warning("servo fault: %s", reason)
        c = self.component()
        if c is not None:
            c.servo_fault(reason)

    # ---- reboots ---------------------------------------------------------------------------

    def check_reboot(self, servo_id: int) -> None:
        """Refuse at once what no reading can change.

        Raises:
            BodyError: no such servo, or a reboot under way.
        """
        if servo_id not in self._servo_of:
            raise BodyError(f"no servo {servo_id} on this robot")
        if self.rebooting is not None:
            raise BodyError(f"servo {self.rebooting[1]} is rebooting")

    def refuse_loaded_leg(self, servo_id: int, bus, lifted_leg: str | None = None) -> None:
        """A reboot turns the servo's torque off while it boots: refuse it for a servo whose
        leg bears the body. Every knee's load is read now (one blocking health read), not taken
        from the round-robin's last readings, which may date from before the legs stood.

        A leg bears the body when its knee is loaded, or when the body rests on the other legs
        (any of their knees loaded) and this leg is not the one lifted for manipulation
        (``lifted_leg``): four feet on the ground share the weight unevenly, and one of them
        can carry almost none of it at a given moment (its knee reads little) and all of it
        once a neighbour's torque goes. In the air no knee is loaded.

        Raises:
            BodyError: the leg bears the body (the reason gives the loads), or the read failed.
        """
        leg, joint, knee = self._servo_of[servo_id]
        if joint == "gripper":
            return
        try:
            healths = bus.read_health(list(self.knee_ids))
        except MorphoGearError as exc:
            raise BodyError(f"servo {servo_id} ({leg}.{joint}): its leg's load could not be read: {exc}") from exc
        loads = {}
        for h in healths:
            self.latest[h.servo_id] = h
            loads[h.servo_id] = abs(h.load_fraction)
        if set(loads) != set(self.knee_ids):
            raise BodyError(f"servo {servo_id} ({leg}.{joint}): the knees' loads could not all be read "
                            f"(read {sorted(loads)} of {sorted(self.knee_ids)})")
        if loads[knee] > self.load_threshold:
            raise BodyError(f"servo {servo_id} ({leg}.{joint}): its leg carries weight (knee load "
                            f"{loads[knee]:.2f} > {self.load_threshold:g}); lift it first "
                            "(in the air, or the leg handed to manipulation)")
        others = {k: v for k, v in loads.items() if k != knee and v > self.load_threshold}
        if others and leg != lifted_leg:
            said = ", ".join(f"servo {k} {v:.2f}" for k, v in others.items())
            raise BodyError(f"servo {servo_id} ({leg}.{joint}): its leg carries weight: it stands under the body "
                            f"with the others (knee load {loads[knee]:.2f}; loaded knees {said} > "
                            f"{self.load_threshold:g}); lift it first (in the air, or the leg handed to "
                            "manipulation)")

    def reboot(self, token: int, servo_id: int, bus, lifted_leg: str | None = None) -> None:
        """Check, then reboot ``servo_id``; :meth:`reboot_tick` finishes it. ``lifted_leg``:
        the leg handed to manipulation, if any (see :meth:`refuse_loaded_leg`).

        Raises:
            BodyError: see :meth:`check_reboot` and :meth:`refuse_loaded_leg`.
        """
        self.check_reboot(servo_id)
        self.refuse_loaded_leg(servo_id, bus, lifted_leg)
        bus.reboot(servo_id)
        self.rebooting = (token, servo_id, self.clock() + REBOOT_BOOT_S)

    def reboot_tick(self, bus) -> tuple[int, bool, str] | None:
        """Once the rebooted servo has had its boot time: its torque on again, its hardware
        error (if that was the fault) cleared; returns (token, ok, reason), else None."""
        token, sid, done_at = self.rebooting
        if self.clock() < done_at:
            return None
        self.rebooting = None
        try:
            bus.torque_on(sid)
        except MorphoGearError as exc:
            return token, False, f"servo {sid} did not come back after its reboot: {exc}"
        leg, joint, _ = self._servo_of[sid]
        if self.fault is not None and self.fault.startswith(f"hardware error on servo {sid}:"):
            self.fault = None
            self.read_failures = self.health_failures = 0
            c = self.component()
            if c is not None:
                c.servo_fault_cleared()
        return token, True, f"servo {sid} ({leg}.{joint}) rebooted, torque on"
