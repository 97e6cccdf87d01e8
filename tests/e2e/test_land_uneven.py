"""End to end, real processes, real time: land on uneven ground and walk off (issue 18, "landing
on uneven ground").

``morphogear sim --scene step|slope --truth ...`` (the physics' world truth to this test),
``morphogear companion``, and a MAVSDK mission through the companion's scripts endpoint
(:func:`morphogear.mission.run_mission`, as ``morphogear mission`` runs it): take off to 2 m,
fly 5 m north, land (the scene's uneven ground is there), walk 0.3 m. The walk is sent as soon
as the FC has disarmed; the companion carries it out once the landing gear has levelled the
body and balanced its feet's loads, so it also shows that a walk works from the levelled pose.

Asserted from the sim's truth, over the 0.4 s before the landing gear said how it landed (its
``landed: ...`` STATUSTEXT), not from any process's verdict:

* the body's tilt stayed under MAX_TILT_DEG;
* every foot carried at least MIN_FOOT_SHARE of a quarter of the weight (a body resting on a
  diagonal pair, the other two feet carrying 5 N or less, fails it);
* the walk step completed (WALK's final ack ACCEPTED).

One landing per scene; each takes about 50 s of wall time.
"""

from __future__ import annotations

import math
import re

import pytest

from foundation.params import load_gait, load_robot
from mav_sim_stub.physics.scene import load_scene
from modes.walk.engine import GaitEngine
from morphogear.mission import Step
from tests.e2e.vehicle_harness import WorldTruth, fly_scene_mission

pytestmark = pytest.mark.timeout(240)

MAX_TILT_DEG = 3.0
MIN_FOOT_SHARE = 0.4            # of weight / 4 (10.4 kg: 25.5 N a foot, so at least 10.2 N)
WINDOW_S = 0.4


def _feet_east(body) -> list[float]:
    """Where (m east) the stance feet are under a body at ``body`` (truth: n, e, d, quaternion)."""
    kin = GaitEngine(load_robot(), load_gait()).kin
    feet = kin.fk(GaitEngine(load_robot(), load_gait()).standing_joints())
    qw, qx, qy, qz = body[3:7]
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return [body[1] + math.sin(yaw) * f[0] + math.cos(yaw) * f[1] for f in feet]


def _land_and_walk(scene: str, out) -> tuple[object, list[tuple[float, str]], WorldTruth]:
    steps = [Step("wait_healthy", {"timeout_s": 60.0}), Step("arm"), Step("takeoff", {"altitude_m": 2.0}),
             Step("fly", {"north_m": 5.0, "east_m": 0.0}), Step("land"),
             Step("walk", {"distance_m": 0.3, "direction_deg": 0.0, "gait": "trot"})]
    return fly_scene_mission(scene, steps, out, 180.0)


@pytest.mark.parametrize("scene", ["step", "slope"])
def test_land_on_uneven_ground_level_on_four_loaded_feet_then_walk(scene, tmp_path, record_property):
    report, stamped, truth = _land_and_walk(scene, tmp_path)
    print("\n".join(text for _, text in stamped))
    said = [(t, text) for t, text in stamped if re.search(r"> \w+: landed", text)]
    assert said, "the landing gear never said how it landed"
    t_said, text = said[0]
    window = [d for t, d in list(truth.samples) if t_said - WINDOW_S <= t <= t_said]
    assert len(window) >= 5, f"only {len(window)} truth samples before the gear's verdict"
    tilt = max(d["tilt_deg"] for d in window)
    feet = [min(d["feet_n"][i] for d in window) for i in range(4)]
    quarter = load_robot().body.mass_kg * 9.81 / 4
    body = window[-1]["body"]
    print(f"[land uneven] {scene}: tilt {tilt:.2f} deg, feet {', '.join(f'{f:.1f}' for f in feet)} N "
          f"(at least {MIN_FOOT_SHARE * quarter:.1f} N asked), body at ({body[0]:.2f}, {body[1]:.2f}) m NE; "
          f"gear: {text.strip()}")
    if scene == "step":
        # the step (load_scene("step")) under the right pair of feet only, else this landed flat
        block = load_scene("step").terrain.blocks[0]
        edge = block.east_m - block.width_m / 2
        feet_east = _feet_east(body)
        assert all(feet_east[i] > edge for i in (0, 1)) and all(feet_east[i] < edge for i in (2, 3)), \
            f"the step (edge {edge:.2f} m east) is not under the right pair of feet only: feet at " \
            f"{', '.join(f'{x:.2f}' for x in feet_east)} m east"
    record_property("tilt_deg", round(float(tilt), 3))
    record_property("feet_n", [round(float(f), 1) for f in feet])
    assert tilt < MAX_TILT_DEG, f"the body ended {tilt:.1f} deg from level ({text.strip()})"
    assert min(feet) > MIN_FOOT_SHARE * quarter, \
        f"feet carry {', '.join(f'{f:.1f}' for f in feet)} N: not all four carry weight ({text.strip()})"
    walk = next(r for r in report.results if r.step.kind == "walk")
    assert walk.ok, f"the walk after the landing failed: {walk.error}"
    assert report.ok, [(r.step.kind, r.error) for r in report.results if not r.ok]
