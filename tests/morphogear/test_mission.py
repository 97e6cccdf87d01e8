"""Mission files: the example loads; bad files name the line, the step and the key."""

from pathlib import Path

import pytest

from morphogear.mission import MissionError, Step, check_step, load_mission

EXAMPLE = Path(__file__).resolve().parents[2] / "morphogear" / "examples" / "land_and_walk.toml"


def test_example_mission_loads():
    steps = load_mission(EXAMPLE)
    kinds = [s.kind for s in steps]
    assert kinds[:5] == ["wait_healthy", "arm", "takeoff", "fly", "land"]
    assert "walk" in kinds and "grasp" in kinds and kinds[-1] == "rtl"
    walk = steps[kinds.index("walk")]
    assert walk.args == {"distance_m": 1.0, "direction_deg": 0.0, "gait": "trot"}
    path = steps[kinds.index("walk_path")]
    assert path.args == {"waypoints": [(0.0, 0.21), (0.21, 0.21)], "gait": "trot"}


@pytest.mark.parametrize("body,words", [
    ('[[step]]\nkind = "moonwalk"\n', "unknown step kind 'moonwalk'"),
    ('[[step]]\nkind = "walk"\n', "walk: missing key 'distance_m'"),
    ('[[step]]\nkind = "walk"\ndistance_m = 1\nspeed = 2\n', "unknown key 'speed'"),
    ('[[step]]\nkind = "walk"\ndistance_m = "far"\n', "walk.distance_m: expected a number"),
    ('[[step]]\nkind = "walk"\ndistance_m = 1\ngait = "pace"\n', "'pace' is not one of trot"),
    ('[[step]]\nkind = "grasp"\nleg = 5\n', "grasp.leg: 5 is outside [1, 4]"),
    ('[[step]]\nkind = "grasp"\nleg = 1.5\n', "expected a whole number"),
    ('[[step]]\nkind = "grasp"\nleg = 1\nmust_hold = 1\n', "grasp.must_hold: expected true or false"),
    ('[[step\nkind = "arm"\n', "line 2"),
    ('[[step]]\nkind = "walk_path"\nwaypoints = []\n', "walk_path.waypoints: expected a list of 1..50"),
    ('[[step]]\nkind = "walk_path"\nwaypoints = [[1, 0], [2]]\n', "walk_path.waypoints[1]: expected [north_m, east_m]"),
    ('[[step]]\nkind = "walk_path"\nwaypoints = [[1, true]]\n', "waypoints[0]: expected [north_m, east_m]"),
    ('[[step]]\nkind = "walk_path"\nwaypoints = [[60, 0]]\n', "waypoints[0]: [60, 0] is outside [-50.0, 50.0]"),
    ('[[step]]\nkind = "walk_path"\nwaypoints = [[1, 0]]\naccept_m = 0\n', "walk_path.accept_m: 0 is outside"),
])
def test_bad_mission_file(tmp_path, body, words):
    p = tmp_path / "m.toml"
    p.write_text("version = 1\n" + body)
    with pytest.raises(MissionError) as info:
        load_mission(p)
    assert str(p) in str(info.value) and words in str(info.value)


def test_step_errors_name_the_line(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('version = 1\n\n[[step]]\nkind = "arm"\n\n[[step]]\nkind = "takeoff"\naltitude_m = 0\n')
    with pytest.raises(MissionError, match=r"m.toml:6 \(step 2\): takeoff.altitude_m: 0 is outside"):
        load_mission(p)


def test_version_and_unknown_top_level(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('version = 2\n[[step]]\nkind = "arm"\n')
    with pytest.raises(MissionError, match="version must be 1"):
        load_mission(p)
    p.write_text('version = 1\nspeed = 3\n[[step]]\nkind = "arm"\n')
    with pytest.raises(MissionError, match="unknown key 'speed'"):
        load_mission(p)


def test_check_step_converts_types():
    assert check_step(Step("takeoff", {"altitude_m": 3})).args == {"altitude_m": 3.0}


def test_checked_steps_check_again_unchanged():
    """run_mission checks the steps load_mission already checked: the result must pass again."""
    for step in load_mission(EXAMPLE):
        assert check_step(step) == step


def test_arm_waits_for_the_mode_to_be_known_before_the_rtl_fallback():
    """Regression (soak, issue 9): a mission started right after another one, which ended in
    RTL, had its arm refused ('Mode not armable') while MAVSDK still reported the mode
    UNKNOWN, and the step gave up instead of switching to hold and arming again."""
    import asyncio

    from mavsdk.asyncio.plugins.action import ActionError
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    from morphogear.mission import arm_from_ground

    class Action:
        def __init__(self):
            self.calls = []

        async def arm(self):
            self.calls.append("arm")
            if "hold" not in self.calls:
                raise ActionError("COMMAND_DENIED", "arm()")

        async def hold(self):
            self.calls.append("hold")

    class Telemetry:
        def __init__(self):
            self.modes = [FlightMode.UNKNOWN, FlightMode.UNKNOWN, FlightMode.RETURN_TO_LAUNCH]

        async def flight_mode(self):
            return self.modes.pop(0) if len(self.modes) > 1 else self.modes[0]

    action = Action()
    asyncio.run(arm_from_ground(action, Telemetry()))
    assert action.calls == ["arm", "hold", "arm"]


@pytest.mark.parametrize("healthy,mode,ready", [(True, "UNKNOWN", False), (True, "STABILIZED", True),
                                                 (False, "STABILIZED", False)])
def test_a_vehicle_is_ready_once_healthy_and_its_autopilots_heartbeat_was_read(healthy, mode, ready):
    """Regression (CI): MAVSDK found the autopilot from its telemetry and took the vehicle for
    healthy before the FC's first heartbeat (one a second) had told it the autopilot was
    ArduPilot, and its takeoff then went PX4's way, without the switch to GUIDED: refused."""
    import asyncio

    from mavsdk.asyncio.plugins.telemetry import FlightMode

    from morphogear.mission import vehicle_ready

    class Telemetry:
        async def health_all_ok(self):
            return healthy

        async def flight_mode(self):
            return FlightMode[mode]

    assert asyncio.run(vehicle_ready(Telemetry())) is ready


# ---------------------------------------------------------------------------------------------
# Flight commands judged by the vehicle's state (a lossy link loses acks as often as commands)


class _Vehicle:
    """The telemetry a step reads, and a command whose effect shows after ``effect_after``
    sends (0: the first send works) and whose acks are lost for the first ``acks_lost`` sends."""

    def __init__(self, effect_after=0, acks_lost=0, refuse=None):
        self.is_armed = False
        self.sends = 0
        self.effect_after, self.acks_lost, self.refuse = effect_after, acks_lost, refuse

    async def arm(self):
        from mavsdk.asyncio.plugins.action import ActionError, ActionResult

        self.sends += 1
        if self.refuse is not None and not self.is_armed:
            raise ActionError(self.refuse, "arm()")
        if self.sends > self.effect_after:
            self.is_armed = True
        if self.sends <= self.acks_lost:
            raise ActionError(ActionResult.TIMEOUT, "arm()")

    # telemetry
    async def armed(self):
        return self.is_armed

    async def flight_mode(self):
        from mavsdk.asyncio.plugins.telemetry import FlightMode
        return FlightMode.STABILIZED

    async def landed_state(self):
        from mavsdk.asyncio.plugins.telemetry import LandedState
        return LandedState.ON_GROUND

    async def position(self):
        class P:
            relative_altitude_m = 0.0
        return P()


def _until(vehicle, **kw):
    import asyncio

    from morphogear.mission import command_until

    lines = []
    asyncio.run(command_until("arm", vehicle.arm, vehicle.armed, vehicle, confirm_s=0.3,
                              log=lambda *a, **k: lines.append(" ".join(map(str, a))), **kw))
    return lines


def test_a_command_whose_ack_is_lost_is_judged_by_the_state_and_not_sent_again():
    v = _Vehicle(acks_lost=4)          # it armed at once; MAVSDK never saw an ack
    lines = _until(v)
    assert v.is_armed and v.sends == 1
    assert any("no ack" in line for line in lines)


def test_a_command_lost_on_the_way_is_sent_again_until_the_state_shows_it():
    v = _Vehicle(effect_after=2, acks_lost=2)     # the first two sends never arrived
    _until(v)
    assert v.is_armed and v.sends == 3


def test_a_command_never_in_effect_fails_naming_the_tries_and_the_state():
    from morphogear.mission import MissionError

    v = _Vehicle(effect_after=99, acks_lost=99)
    with pytest.raises(MissionError, match=r"arm: not in effect after 3 tries \(no ack.*vehicle disarmed, mode STABILIZED"):
        _until(v, tries=3)
    assert v.sends == 3


def test_a_refusal_fails_at_once_with_mavsdks_result_and_the_state():
    from mavsdk.asyncio.plugins.action import ActionResult

    from morphogear.mission import MissionError

    v = _Vehicle(refuse=ActionResult.COMMAND_DENIED)
    with pytest.raises(MissionError, match=r"arm refused \(COMMAND_DENIED.*vehicle disarmed, mode STABILIZED, landed state ON_GROUND"):
        _until(v)
    assert v.sends == 1


def test_a_resend_refused_after_the_first_copy_worked_is_believed_by_the_state():
    """E.g. a takeoff whose ack was lost and whose effect the telemetry shows late: the resend
    is refused ("already flying"), and the state, once it arrives, says the step is done."""
    import asyncio

    from mavsdk.asyncio.plugins.action import ActionError, ActionResult

    from morphogear.mission import command_until

    sends = []

    async def takeoff():
        sends.append(1)
        raise ActionError(ActionResult.TIMEOUT if len(sends) == 1 else ActionResult.COMMAND_DENIED, "takeoff()")

    async def in_air():                 # the telemetry shows the climb only after the resend
        return len(sends) >= 2

    asyncio.run(command_until("takeoff", takeoff, in_air, _Vehicle(), confirm_s=0.3, log=lambda *a, **k: None))
    assert len(sends) == 2


def test_arm_from_ground_leaves_a_timeout_to_the_state_judge():
    import asyncio

    from mavsdk.asyncio.plugins.action import ActionError, ActionResult

    from morphogear.mission import arm_from_ground

    v = _Vehicle(acks_lost=1)
    with pytest.raises(ActionError) as info:
        asyncio.run(arm_from_ground(v, v))
    assert info.value.result == ActionResult.TIMEOUT and v.is_armed


def test_a_refusal_with_a_passing_cause_is_tried_again_and_one_without_is_not():
    """A takeoff refused because the FC disarmed itself (DISARM_DELAY ran out while the first
    takeoffs were lost) is tried again once the cause is dealt with; without a transient cause
    the same refusal ends the step."""
    import asyncio

    from mavsdk.asyncio.plugins.action import ActionError, ActionResult

    from morphogear.mission import MissionError, command_until

    state = {"armed": False, "flying": False, "sends": 0}

    async def take_off():
        state["sends"] += 1
        if not state["armed"]:
            state["armed"] = True           # the step's re-arm, then the FC refuses this copy
            raise ActionError(ActionResult.FAILED, "takeoff()")
        state["flying"] = True

    async def flying():
        return state["flying"]

    async def disarmed():
        return True if state["sends"] == 1 else not state["armed"]

    asyncio.run(command_until("takeoff", take_off, flying, _Vehicle(), confirm_s=0.2, transient=disarmed,
                              log=lambda *a, **k: None))
    assert state == {"armed": True, "flying": True, "sends": 2}

    state.update(armed=False, flying=False, sends=0)
    with pytest.raises(MissionError, match=r"takeoff refused \(FAILED"):
        asyncio.run(command_until("takeoff", take_off, flying, _Vehicle(), confirm_s=0.2, log=lambda *a, **k: None))
    assert state["sends"] == 1


# ---- the pick step's geometry (pure) ----------------------------------------------------------

def test_the_pick_and_place_mission_loads_and_its_pick_step_is_checked(tmp_path):
    from morphogear.examples import example_path

    steps = load_mission(example_path("pick_and_place.toml"))
    pick = next(s for s in steps if s.kind == "pick")
    assert pick.args == {"leg": 1, "north_m": 3.3, "east_m": 0.4, "height_m": 0.05, "kg": 0.3}
    bad = tmp_path / "bad.toml"
    bad.write_text('version = 1\n[[step]]\nkind = "pick"\nleg = 1\nnorth_m = 1\neast_m = 0\nheight_m = 0.05\n')
    with pytest.raises(MissionError, match="pick: missing key 'kg'"):
        load_mission(bad)


def test_a_legs_grasp_point_lies_on_its_mount_line_and_stand_at_puts_the_object_there():
    import math

    from morphogear.mission import grasp_point_body, in_body, stand_at

    assert grasp_point_body(1) == pytest.approx((0.36, 0.36), abs=1e-3)      # right front
    assert grasp_point_body(3) == pytest.approx((-0.36, -0.36), abs=1e-3)    # left hind
    obj = (3.3, 0.4)
    for yaw in (0.0, math.radians(30.0), math.radians(-100.0)):
        body = stand_at(obj, yaw, grasp_point_body(1))
        assert in_body(obj, body, yaw) == pytest.approx(grasp_point_body(1), abs=1e-9)
    # facing east, a point 1 m north of the body is 1 m to its left
    assert in_body((1.0, 0.0), (0.0, 0.0), math.radians(90.0)) == pytest.approx((0.0, -1.0), abs=1e-9)


# ---- goto: walk or fly (pure) -------------------------------------------------------------------

def _costs(**over):
    from morphogear.client import GotoCosts

    # the FC stub's battery model and speeds (fc_defaults.parm), the trot (gait.toml)
    base = dict(walk_speed_m_s=0.21 / 2.4, walk_extra_s=2.0, walk_current_a=1.0, hover_current_a=34.0,
                climb_m_s=2.5, cruise_m_s=5.0, descent_m_s=0.5)
    return GotoCosts(**(base | over))


def test_goto_flies_to_a_point_more_than_0_4_m_higher_whatever_the_cost():
    from morphogear.client import choose_goto

    c = choose_goto(1.0, 0.5, _costs())
    assert c.mode == "fly" and "0.50 m higher, over the 0.4 m" in c.why and c.walk_mah < c.fly_mah
    assert choose_goto(1.0, 0.4, _costs()).mode == "walk"


def test_goto_walks_or_flies_by_the_battery_models_charge():
    from morphogear.client import choose_goto

    near = choose_goto(5.0, 0.0, _costs())
    assert near.mode == "walk" and "walking costs less" in near.why
    assert near.walk_s == pytest.approx(5.0 / (0.21 / 2.4) + 2.0)
    assert near.walk_mah == pytest.approx(1.0 * near.walk_s / 3.6)
    # a hop: 2 m up at 2.5 m/s, the distance at 5 m/s, 2 m down at 0.5 m/s, 6 s more
    assert near.fly_s == pytest.approx(2 / 2.5 + 5 / 5.0 + 2 / 0.5 + 6.0)
    far = choose_goto(100.0, 0.0, _costs())
    assert far.mode == "fly" and "flying costs less" in far.why and far.fly_mah < far.walk_mah
    with pytest.raises(ValueError, match="distance"):
        choose_goto(-1.0, 0.0, _costs())
    with pytest.raises(ValueError, match="walk_speed_m_s"):
        choose_goto(1.0, 0.0, _costs(walk_speed_m_s=0.0))


def test_a_goto_step_is_checked():
    step = check_step(Step("goto", {"north_m": 3.0, "east_m": 1, "up_m": 0.2}))
    assert step.args == {"north_m": 3.0, "east_m": 1.0, "up_m": 0.2}
    with pytest.raises(MissionError, match="goto: missing key 'east_m'"):
        check_step(Step("goto", {"north_m": 3.0}))


def test_a_takeoff_is_under_way_by_the_landed_state_or_by_the_height_when_that_state_is_late():
    import asyncio

    from mavsdk.asyncio.plugins.telemetry import LandedState

    from morphogear.mission import LEFT_GROUND_M, left_ground

    class At(_Vehicle):
        def __init__(self, landed, alt):
            super().__init__()
            self.landed, self.alt = landed, alt

        async def landed_state(self):
            return self.landed

        async def position(self):
            alt = self.alt

            class P:
                relative_altitude_m = alt
            return P()

    assert asyncio.run(left_ground(At(LandedState.TAKING_OFF, 0.0)))
    assert asyncio.run(left_ground(At(LandedState.IN_AIR, 0.0)))
    assert not asyncio.run(left_ground(At(LandedState.ON_GROUND, 0.1)))
    # the landed state held back on a lossy link while the vehicle is 1.5 m up (a CI run's failure)
    assert asyncio.run(left_ground(At(LandedState.ON_GROUND, 1.5)))
    assert not asyncio.run(left_ground(At(LandedState.ON_GROUND, LEFT_GROUND_M - 0.01)))
