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
