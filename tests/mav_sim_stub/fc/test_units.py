"""Pieces of the FC stub on their own: params table, geodesy, battery, mixer, rigid body."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foundation.params import ParamsError
from mav_sim_stub.fc.battery import BatteryModel
from mav_sim_stub.fc.control import GRAVITY_M_S2, Airframe, Mixer
from mav_sim_stub.fc.geo import GeoOrigin
from mav_sim_stub.fc.params_store import SPECS, FcParams, ParamRejected
from mav_sim_stub.rigid_body import RigidBodyVehicle


def test_defaults_parm_loads_every_spec_and_nothing_else():
    p = FcParams.load()
    assert p.names() == list(SPECS)
    assert p["SIM_OPOS_LAT"] == pytest.approx(55.6981) and p.int("SCHED_LOOP_RATE") == 400


@pytest.mark.parametrize("text, match", [
    ("NOT_A_PARAM 1\n", "unknown FC parameter"),
    ("SYSID_THISMAV 999\n", "outside"),
    ("DISARM_DELAY 2.5\n", "integer"),
])
def test_bad_parm_files_name_the_parameter(tmp_path, text, match):
    good = (FcParams.load.__globals__["default_params_dir"]() / "fc_defaults.parm").read_text()
    lines = [ln for ln in good.splitlines() if not ln.startswith(text.split()[0] + " ")]
    f = tmp_path / "x.parm"
    f.write_text("\n".join(lines) + "\n" + text)
    with pytest.raises(ParamsError, match=match):
        FcParams.load(f)


def test_missing_parameter_is_an_error(tmp_path):
    good = (FcParams.load.__globals__["default_params_dir"]() / "fc_defaults.parm").read_text()
    f = tmp_path / "x.parm"
    f.write_text("\n".join(ln for ln in good.splitlines() if not ln.startswith("GUID_TIMEOUT")))
    with pytest.raises(ParamsError, match="GUID_TIMEOUT"):
        FcParams.load(f)


def test_param_set_refuses_without_changing():
    p = FcParams.load()
    with pytest.raises(ParamRejected):
        p.set("FS_GCS_TIMEOUT", float("nan"))
    with pytest.raises(ParamRejected):
        p.set("NO_SUCH", 1.0)
    assert p["FS_GCS_TIMEOUT"] == 5.0
    assert p.set("FS_GCS_TIMEOUT", 7) == 7.0


def test_geo_round_trip_and_scale():
    o = GeoOrigin(55.6981, 37.3593, 190.0)
    lat, lon, alt = o.to_global(100.0, -50.0, -3.0)
    assert alt == pytest.approx(193.0)
    assert (lat - 55.6981) * 111_320 == pytest.approx(100.0, rel=2e-3)
    n, e, d = o.to_ned(lat, lon, alt)
    assert (n, e, d) == pytest.approx((100.0, -50.0, -3.0), abs=1e-6)
    with pytest.raises(ValueError):
        o.to_ned(95.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        GeoOrigin(91.0, 0.0, 0.0)


def test_battery_current_follows_thrust_to_the_1_5_power_and_drains():
    b = BatteryModel(8.0, 25.2, 6, 100.0, 0.015, 34.0, 1.0, hover_thrust_n=17.0, rotor_count=6)
    assert b.current_for(np.full(6, 17.0)) == pytest.approx(34.0)
    assert b.current_for(np.full(6, 0.0)) == pytest.approx(1.0)
    ratio = (b.current_for(np.full(6, 34.0)) - 1.0) / 33.0
    assert ratio == pytest.approx(2 ** 1.5)
    v_full = b.reading().voltage_v
    for _ in range(600):                      # 10 min of hover in 1 s steps
        b.step(1.0, np.full(6, 17.0))
    r = b.reading()
    assert r.consumed_mah == pytest.approx(34.0 * 600 / 3.6, rel=1e-6)
    assert r.voltage_v < v_full - 2.0 and 20.0 < r.remaining_pct < 35.0
    with pytest.raises(ValueError):
        BatteryModel(0.0, 25.2, 6, 100, 0.0, 1, 1, 1, 6)


def test_mixer_signs_and_priority(robot):
    af = Airframe.from_robot(robot)
    mx = Mixer(af)
    pos = np.array(af.rotor_positions_m)
    hover = af.mass_kg * GRAVITY_M_S2
    t, sat = mx.mix(hover, np.array([2.0, 0.0, 0.0]), 0.0)      # positive roll: right side down
    assert not sat and t.sum() == pytest.approx(hover)
    assert t[pos[:, 1] < 0].sum() > t[pos[:, 1] > 0].sum()         # left rotors push harder
    tau = mx.allocation @ t
    assert tau[1:] == pytest.approx([2.0, 0.0, 0.0], abs=1e-9)
    # a yaw demand too big to fit gives way before roll/pitch do
    t, sat = mx.mix(hover, np.array([5.0, 0.0, 50.0]), 0.1 * af.max_thrust_n)
    assert sat and (mx.allocation @ t)[1] == pytest.approx(5.0, rel=1e-6)
    assert t.min() >= 0.1 * af.max_thrust_n - 1e-9 and t.max() <= af.max_thrust_n + 1e-9
    assert af.hover_throttle == pytest.approx(10.4 * 9.80665 / (6 * 42.0))


def test_rigid_body_hovers_at_hover_throttle_and_rejects_bad_throttle(robot):
    v = RigidBodyVehicle(robot)
    z0 = v.state().position_ned_m[2]
    with pytest.raises(ValueError):
        v.set_motor_throttle(np.full(6, 1.2))
    with pytest.raises(ValueError):
        v.set_motor_throttle(np.full(5, 0.4))
    v.set_motor_throttle(np.full(6, 0.7))
    for _ in range(1200):
        v.step(1 / 1200)
    assert v.state().position_ned_m[2] < z0 - 0.5          # climbed
    assert not any(v.state().feet_in_contact)
    v.set_motor_throttle(np.full(6, Airframe.from_robot(robot).hover_throttle))
    for _ in range(1200):                                  # motor lag settles, then hover
        v.step(1 / 1200)
    vz = v.state().velocity_ned_m_s[2]
    for _ in range(1200):
        v.step(1 / 1200)
    # thrust cancels gravity: what is left of the vertical acceleration is the linear drag
    drag_dv = -v._drag * vz / v.mass_kg * 1.0
    assert abs((v.state().velocity_ned_m_s[2] - vz) - drag_dv) < 0.05
    q = v.state().quaternion_wxyz
    assert abs(q[0]) == pytest.approx(1.0, abs=1e-9)       # symmetric thrust: no rotation
    assert math.isclose(float(np.sum(v.rotor_thrust_n())), 10.4 * 9.80665, rel_tol=1e-3)


def test_simloop_runs_hooks_every_physics_step_and_fc_every_third(make_fc):
    fc, veh, loop = make_fc()
    seen = []
    loop.add_hook(lambda t, dt: seen.append((t, dt, fc.ticks)))
    for _ in range(4):
        loop.tick()
    assert len(seen) == 12 and loop.substeps == 3
    assert [s[2] for s in seen] == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]   # FC steps after its 3 physics steps
    assert seen[-1][0] == pytest.approx(4 * 3 / 1200.0) and seen[0][1] == pytest.approx(1 / 1200.0)
    assert fc.time_s == pytest.approx(loop.time_s)
