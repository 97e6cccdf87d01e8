"""Scenes: the TOML files and options, objects and blocks in the MuJoCo world, the world's truth,
and the snapshot."""

from __future__ import annotations

import ctypes.util
import json
import math
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from foundation.params import load_gait, load_robot
from mav_sim_stub.physics import MujocoVehicle, StartPose
from mav_sim_stub.physics.scene import (
    Scene,
    SceneError,
    SceneObject,
    load_scene,
    parse_object_option,
    scene_from_data,
    shipped_scenes,
)
from mav_sim_stub.physics.terrain import Block, Terrain
from mav_sim_stub.physics.truth import TruthStream

ROBOT = load_robot()
GAIT = load_gait()


def _standing(scene=None, **kw):
    q = StartPose.standing(ROBOT, GAIT.common.theta1_init_rad)
    start = StartPose(legs_rad=q.legs_rad, grippers_rad=np.full(4, ROBOT.gripper.open_rad), **kw)
    return MujocoVehicle(ROBOT, start, scene=scene)


def _hold_pose(v: MujocoVehicle, seconds: float) -> None:
    legs = StartPose.standing(ROBOT, GAIT.common.theta1_init_rad).legs_rad
    grips = np.full(4, ROBOT.gripper.open_rad)
    for _ in range(int(round(seconds / 0.005))):
        v.set_joint_targets(legs, grips)
        v.step(0.005)


# ---- files and options ----------------------------------------------------------------------

def test_every_shipped_scene_loads_builds_and_rests(tmp_path):
    names = shipped_scenes()
    assert {"pick_and_place", "step", "slope", "objects"} <= set(names)
    for name in names:
        scene = load_scene(name)
        v = _standing(scene)
        start = {k: p.copy() for k, (p, _) in v.object_poses_ned().items()}
        _hold_pose(v, 0.5)
        for o in scene.objects:
            p, _ = v.object_poses_ned()[o.name]
            # resting on the flat ground under its centre (NED: down is -height)
            assert p[2] == pytest.approx(-o.size_m[2] / 2, abs=2e-3), (name, o.name, p)
            assert np.linalg.norm(p - start[o.name]) < 2e-3, (name, o.name)
        assert v.tilt_rad() < math.radians(1.0)


def _write(tmp_path, text: str):
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("body, key, words", [
    ('version = 2', "version", "must be 1"),
    ('version = 1\ncolour = "red"', "colour", "unknown key"),
    ('version = 1\n[[object]]\nname = "a"\nkind = "sphere"', "object[0].kind", "not one of"),
    ('version = 1\n[[object]]\nname = "a"\nkind = "box"\nsize_m = [0.05, 0.05, 0.05]\nmass_kg = 0.3\n'
     'friction = 0.8\nnorth_m = 1', "object[0].east_m", "missing key"),
    ('version = 1\n[[object]]\nname = "a"\nkind = "box"\nsize_m = [0.05, 0.05]\nmass_kg = 0.3\n'
     'friction = 0.8\nnorth_m = 1\neast_m = 0', "object[0].size_m", "expected [x, y, z]"),
    ('version = 1\n[[object]]\nname = "a"\nkind = "cylinder"\ndiameter_m = 0.05\nheight_m = 0.1\n'
     'mass_kg = 50\nfriction = 0.8\nnorth_m = 1\neast_m = 0', "object[0].mass_kg", "outside"),
    ('version = 1\n[[object]]\nname = "a"\nkind = "bar"\nlength_m = 0.3\nwidth_m = 0.03\nmass_kg = 0.2\n'
     'friction = 0.8\nnorth_m = 1\neast_m = 0\nheight_m = 0.1', "object[0].height_m", "unknown key"),
    ('version = 1\n[[block]]\nname = "s"\nnorth_m = 1\neast_m = 0\nlength_m = 1\nwidth_m = 1\n'
     'height_m = 0.1\nslope_deg = 60', "block[0].slope_deg", "outside"),
    ('version = 1\n[terrain]\nkind = "lava"', "terrain", "kind"),
    ('version = 1\nnot toml at all', None, "not valid TOML"),
])
def test_a_bad_scene_file_is_refused_naming_the_file_and_the_key(tmp_path, body, key, words):
    path = _write(tmp_path, body)
    with pytest.raises(SceneError) as exc:
        load_scene(path)
    assert exc.value.where == str(path)
    assert exc.value.key == key
    assert words in str(exc.value)


def test_two_objects_of_one_name_are_refused(tmp_path):
    one = ('[[object]]\nname = "a"\nkind = "box"\nsize_m = [0.05, 0.05, 0.05]\nmass_kg = 0.3\n'
           'friction = 0.8\nnorth_m = 1\neast_m = 0\n')
    with pytest.raises(SceneError, match="distinct"):
        load_scene(_write(tmp_path, "version = 1\n" + one + one))


def test_an_unknown_scene_name_lists_the_shipped_ones():
    with pytest.raises(SceneError, match="pick_and_place"):
        load_scene("no_such_scene")


def test_object_options_take_the_table_keys_and_say_which_is_wrong():
    o = parse_object_option("kind=box,size_m=0.04x0.05x0.06,mass_kg=0.2,friction=0.7,north_m=0.4,east_m=-0.1,"
                            "yaw_deg=30", 3)
    assert o.name == "object3" and o.size_m == (0.04, 0.05, 0.06) and o.yaw_rad == pytest.approx(math.radians(30))
    c = parse_object_option("name=can,kind=cylinder,diameter_m=0.06,height_m=0.1,mass_kg=0.3,friction=0.5,"
                            "north_m=0,east_m=0.5", 1)
    assert c.name == "can" and c.size_m == (0.06, 0.06, 0.1)
    with pytest.raises(SceneError, match="size_m"):
        parse_object_option("kind=box,size_m=0.04x?x0.06,mass_kg=0.2,friction=0.7,north_m=0,east_m=0", 1)
    with pytest.raises(SceneError, match="friction"):
        parse_object_option("kind=box,size_m=0.04x0.05x0.06,mass_kg=0.2,north_m=0,east_m=0", 1)
    with pytest.raises(SceneError, match="KEY=VALUE"):
        parse_object_option("kind=box,oops", 1)


def test_values_out_of_range_are_refused_not_clipped():
    with pytest.raises(ValueError, match="friction"):
        SceneObject("a", "box", (0.05, 0.05, 0.05), 0.3, 5.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="slope"):
        Block("b", 0, 0, 1, 1, 0.1, math.radians(50))
    with pytest.raises(ValueError, match="height"):
        Block("b", 0, 0, 1, 1, 0.0)


# ---- blocks ---------------------------------------------------------------------------------

def test_a_ramps_top_face_rises_as_its_slope_says():
    b = Block("ramp", 5.0, 0.0, 4.0, 3.0, 0.2, math.radians(10))
    t = Terrain(blocks=(b,))
    # MuJoCo frame: x north, y west; the face rises to the east
    assert t.height_at_m(5.0, 0.0) == pytest.approx(0.2)
    assert t.height_at_m(5.0, -1.0) - t.height_at_m(5.0, 1.0) == pytest.approx(2 * math.tan(math.radians(10)), rel=1e-6)
    assert t.height_at_m(9.0, 0.0) == 0.0               # off the ramp: the ground plane
    step = Terrain(blocks=(Block("step", 5.0, 0.6, 4.0, 1.2, 0.1),))
    assert step.height_at_m(5.0, -0.3) == pytest.approx(0.1) and step.height_at_m(5.0, 0.3) == 0.0


def test_a_robot_standing_on_a_block_has_its_feet_on_the_ground():
    scene = Scene(terrain=Terrain(blocks=(Block("pad", 0.0, 0.0, 1.5, 1.5, 0.12),)))
    v = _standing(scene)
    _hold_pose(v, 0.5)
    feet, other = v.contacts()
    assert feet.all() and not other
    assert v.pose_ned()[0][2] == pytest.approx(-0.12 - 0.368, abs=0.01)
    assert v.foot_forces_n().sum() == pytest.approx(ROBOT.body.mass_kg * 9.81, rel=0.05)


# ---- the gripper on objects -------------------------------------------------------------------

def _reach_and_close(v, leg: int, top_body_m, grip_to_rad: float):
    """Leg ``leg`` puts its grasp centre 2 cm below ``top_body_m`` (from above), then closes."""
    from modes.grasp.reach import foot_for_grasp, limb_shift_m
    from modes.walk.engine import GaitEngine, LimbCommand

    eng = GaitEngine(ROBOT, GAIT)
    p = np.asarray(top_body_m, dtype=float).copy()
    p[2] += 0.02
    p[:2] += limb_shift_m(float(eng.kin.mount_rad[leg]), 0.05)
    foot = np.array(foot_for_grasp(eng.kin, leg, p, 0.04, eng.standing_joints()))
    grips = np.full(4, ROBOT.gripper.open_rad)

    def run(n):
        for _ in range(n):
            v.set_joint_targets(eng.tick().joints_rad, grips)
            v.step(0.005)

    for target in (foot - [0, 0, 0.06], foot):
        eng.limb(LimbCommand(leg, tuple(target)))
        while eng.state != "limb":
            run(1)
        run(40)
    step = ROBOT.servo_models["MX-28"].max_speed_rad_s * 0.8 * 0.005
    while grips[leg] < grip_to_rad:
        grips[leg] = min(grip_to_rad, grips[leg] + step)
        run(1)
    run(60)
    return eng, grips, foot, run


def test_the_fingers_close_on_an_object_and_lift_it():
    scene = load_scene("objects")
    v = _standing(scene)
    _hold_pose(v, 0.3)
    box = scene.object("box")
    top = np.array([box.north_m, box.east_m, 0.0]) - v.pose_ned()[0]
    top[2] -= box.size_m[2]
    eng, grips, foot, run = _reach_and_close(v, 0, top, ROBOT.gripper.closed_rad)
    pos, load = v.joint_positions()[1][0], v.joint_loads()[1][0]
    short = math.degrees(ROBOT.gripper.closed_rad - pos)
    assert 8.0 < short < 16.0, short          # stopped on the box, well short of closed
    assert 0.8 < load <= 1.0 + 1e-9, load     # pushing at (not beyond) the MX-28's stall torque
    assert v.gripper_contacts()[0] == {"box"}
    from modes.walk.engine import LimbCommand

    eng.limb(LimbCommand(0, tuple(foot - [0, 0, 0.08])))
    while eng.state != "limb":
        run(1)
    run(60)
    assert v.object_poses_ned()["box"][0][2] < -box.size_m[2] / 2 - 0.06     # lifted 6 cm and more
    assert v.gripper_contacts()[0] == {"box"}


def test_the_squeeze_is_the_stall_torque_through_the_linkage():
    from mav_sim_stub.physics.servo import finger_gains

    scene = load_scene("objects")
    v = _standing(scene)
    box = scene.object("box")
    top = np.array([box.north_m, box.east_m, -box.size_m[2]]) - v.pose_ned()[0]
    _reach_and_close(v, 0, top, ROBOT.gripper.closed_rad)
    fg = finger_gains(v.gains, ROBOT.gripper.finger_ratio)
    forces = v.data.actuator_force[v._ix.finger_act[0]]
    stall = ROBOT.servo_models["MX-28"].stall_torque_nm
    assert fg.stall_nm[0] == pytest.approx(stall / (2 * ROBOT.gripper.finger_ratio))
    assert np.all(np.abs(forces) <= fg.stall_nm[0] + 1e-9)
    assert np.abs(forces).min() > 0.9 * fg.stall_nm[0]        # both fingers press, saturated


def test_closed_on_nothing_the_servo_reaches_closed_without_load():
    v = _standing()
    _hold_pose(v, 0.3)
    top = np.array([0.36, 0.36, 0.0]) - v.pose_ned()[0]
    top[2] -= 0.05
    _reach_and_close(v, 0, top, ROBOT.gripper.closed_rad)
    pos, load = v.joint_positions()[1][0], v.joint_loads()[1][0]
    assert abs(math.degrees(ROBOT.gripper.closed_rad - pos)) < 1.0
    assert abs(load) < 0.2
    assert v.gripper_contacts()[0] == set()


def test_an_object_too_heavy_for_the_grip_slips_out_and_stays_on_the_ground():
    heavy = SceneObject("brick", "box", (0.05, 0.05, 0.05), 4.0, 0.3, 0.36, 0.36, math.radians(45))
    v = _standing(Scene(objects=(heavy,)))
    _hold_pose(v, 0.3)
    top = np.array([0.36, 0.36, -0.05]) - v.pose_ned()[0]
    eng, grips, foot, run = _reach_and_close(v, 0, top, ROBOT.gripper.closed_rad)
    from modes.walk.engine import LimbCommand

    eng.limb(LimbCommand(0, tuple(foot - [0, 0, 0.08])))
    while eng.state != "limb":
        run(1)
    run(60)
    assert v.object_poses_ned()["brick"][0][2] == pytest.approx(-0.025, abs=0.01)    # still on the ground
    assert v.gripper_contacts()[0] == set()           # the fingers came away without it


# ---- truth and pictures ----------------------------------------------------------------------

def test_the_truth_stream_sends_the_world_as_json():
    v = _standing(load_scene("objects"))
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    try:
        t = TruthStream(v, f"udpout:127.0.0.1:{rx.getsockname()[1]}", rate_hz=50)
        _hold_pose(v, 0.1)
        t(v.time_s, 0.005)
        msg = json.loads(rx.recv(65536))
        t.close()
    finally:
        rx.close()
    assert set(msg) == {"t", "body", "tilt_deg", "feet_n", "objects", "held"}
    assert set(msg["objects"]) == {"box", "cylinder", "bar"} and len(msg["body"]) == 7
    assert sum(msg["feet_n"]) == pytest.approx(ROBOT.body.mass_kg * 9.81, rel=0.1)
    with pytest.raises(ValueError, match="udpout"):
        TruthStream(v, "tcp:127.0.0.1:5760")


def test_the_top_down_drawing_needs_no_gl(tmp_path):
    from mav_sim_stub.physics.snapshot import draw_top_down

    path = tmp_path / "top.png"
    draw_top_down(_standing(load_scene("objects")), path)
    assert path.stat().st_size > 10_000


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is None,
                    reason="OSMesa is not installed (Debian: apt-get install -y libosmesa6): no offscreen render")
def test_the_snapshot_renders_the_scene_offscreen(tmp_path):
    from PIL import Image

    path = tmp_path / "scene.png"
    env = dict(os.environ, MUJOCO_GL="osmesa", PYOPENGL_PLATFORM="osmesa")
    out = subprocess.run([sys.executable, "-m", "morphogear.cli", "sim", "--scene", "objects", "--snapshot", str(path)],
                         capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "(rendered)" in out.stdout, out.stdout
    img = np.asarray(Image.open(path).convert("RGB"), dtype=float)
    assert img.shape[0] >= 480 and img.std() > 10.0     # a picture, not a blank frame


def test_a_scene_from_data_has_the_file_name_when_it_has_no_name():
    s = scene_from_data({"version": 1}, "/some/where/flat.toml")
    assert s.name == "flat" and s.objects == () and s.terrain.blocks == ()
