"""End to end with MAVSDK's own Python library (mavsdk 4.x, asyncio API) against the served stub.

Real time, real TCP: MAVSDK connects out to the stub's tcp server (``tcpout://``), discovers it,
checks health and flies it. Where the vehicle went is read from MAVSDK's telemetry and from the
physics truth.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from morphogear.mission import vehicle_ready

pytestmark = pytest.mark.timeout(150)

STUB_SPEED = 2.5     # the stub fixture's clock runs this much faster than the wall: the flights are
                     # about the vehicle's time (_sim_sleep); MAVSDK's own timeouts are wall-clock

M_PER_DEG_LAT = math.radians(1.0) * 6_378_137.0   # the stub's spherical Earth


async def _connect(port: int):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(f"tcpout://127.0.0.1:{port}")
    system = await m.first_autopilot(timeout_s=10.0)
    assert system is not None, "MAVSDK did not discover the stub"
    return m, system


async def _wait(pred, timeout_s: float, period_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await pred():
            return True
        await asyncio.sleep(period_s)
    return False


async def _sim_sleep(fc, seconds: float) -> None:
    """Wait for this much *simulated* time (the real-time loop may lag the wall clock on a busy
    machine; flight figures are about the vehicle's time)."""
    end = fc.time_s + seconds
    deadline = time.monotonic() + 4.0 * seconds + 5.0
    while fc.time_s < end:
        assert time.monotonic() < deadline, "the stub's loop is not advancing"
        await asyncio.sleep(0.05)


def _run(coro):
    return asyncio.run(asyncio.wait_for(coro, 140.0))


def test_discover_arm_takeoff_goto_land_autodisarm(stub):
    fc = stub.fc
    veh = stub.server.loop.vehicle

    async def main():
        m, system = await _connect(stub.port)
        try:
            tel, act = TelemetryAsync(system), ActionAsync(system)
            assert await _wait(lambda: vehicle_ready(tel), 10.0), await tel.health()
            home = await tel.home()
            await act.arm()
            assert await _wait(tel.armed, 3.0)
            await act.set_takeoff_altitude(3.0)
            await act.takeoff()
            await _sim_sleep(fc, 7.0)
            alts = []
            for _ in range(10):                          # 1 s of samples after settling
                alts.append((await tel.position()).relative_altitude_m)
                await _sim_sleep(fc, 0.1)
            assert max(abs(a - 3.0) for a in alts) < 0.3, alts
            assert await tel.in_air()
            pos = await tel.position()
            target_lat = pos.latitude_deg + 10.0 / M_PER_DEG_LAT
            await act.goto_location(target_lat, pos.longitude_deg, pos.absolute_altitude_m, 0.0)
            await _sim_sleep(fc, 9.0)
            p2 = await tel.position()
            north_err = (p2.latitude_deg - target_lat) * M_PER_DEG_LAT
            east_err = (p2.longitude_deg - pos.longitude_deg) * M_PER_DEG_LAT * math.cos(math.radians(pos.latitude_deg))
            assert math.hypot(north_err, east_err) < 0.5, (north_err, east_err)
            assert abs(p2.relative_altitude_m - 3.0) < 0.3
            await act.land()
            assert await _wait(lambda: _not(tel.armed), 25.0), "no auto-disarm after landing"
            # the landed state travels in EXTENDED_SYS_STATE at its stream rate, the disarm in the
            # next HEARTBEAT: MAVSDK may hear one before the other
            assert await _wait(lambda: _not(tel.in_air), 3.0), "still in the air after the disarm"
            return home
        finally:
            m.destroy()

    home = _run(main())
    assert abs(home.relative_altitude_m) < 0.1
    # truth: it moved 10 m north and touched down gently on its feet
    assert abs(veh.state().position_ned_m[0] - 10.0) < 0.5
    assert fc.touchdown_speed_m_s is not None and 0.0 < fc.touchdown_speed_m_s < 0.5
    assert all(veh.state().feet_in_contact)


async def _not(coro_fn):
    return not await coro_fn()


def test_goto_5_m_at_3_m_arrives_without_overshoot(stub):
    """ArduCopter's position controller arrives without passing the target (jerk-limited
    square-root shaping, acceleration feed-forward): a 5 m MAVSDK goto at 3 m overshoots by
    less than 0.1 m, in MAVSDK's telemetry and in the physics truth."""
    fc = stub.fc
    veh = stub.server.loop.vehicle
    truth: list[float] = []
    stub.server.loop.add_hook(lambda t, dt: truth.append(float(veh.state().position_ned_m[0])))

    async def main():
        m, system = await _connect(stub.port)
        try:
            tel, act = TelemetryAsync(system), ActionAsync(system)
            assert await _wait(lambda: vehicle_ready(tel), 10.0), await tel.health()
            await act.arm()
            await act.set_takeoff_altitude(3.0)
            await act.takeoff()
            await _sim_sleep(fc, 8.0)
            pos = await tel.position()
            start = (await tel.position_velocity_ned()).position
            first = len(truth)
            await act.goto_location(pos.latitude_deg + 5.0 / M_PER_DEG_LAT, pos.longitude_deg,
                                    pos.absolute_altitude_m, 0.0)
            seen = []
            end = fc.time_s + 10.0
            while fc.time_s < end:
                seen.append((await tel.position_velocity_ned()).position.north_m - start.north_m)
                await asyncio.sleep(0.02)
            return first, float(start.north_m), np.array(seen)
        finally:
            m.destroy()

    first, start_north, seen = _run(main())
    moved = np.array(truth[first:]) - truth[first]
    overshoot_truth = float(moved.max() - 5.0)
    overshoot_mavsdk = float(seen.max() - 5.0)
    print(f"goto 5 m: overshoot {overshoot_truth:.3f} m (truth), {overshoot_mavsdk:.3f} m (MAVSDK)")
    assert abs(moved[-1] - 5.0) < 0.1 and abs(seen[-1] - 5.0) < 0.1        # it got there
    assert overshoot_truth < 0.1 and overshoot_mavsdk < 0.1


def test_mission_raw_upload_download_and_fly(stub):
    fc = stub.fc
    veh = stub.server.loop.vehicle
    lat0, lon0 = fc.origin.lat_deg, fc.origin.lon_deg
    lat_wp = lat0 + 8.0 / M_PER_DEG_LAT

    def item(seq, command, x=0, y=0, z=0.0, frame=6):
        return MissionItem(seq, frame, command, int(seq == 0), 1, 0.0, 0.0, 0.0, float("nan"), x, y, z, 0)

    items = [item(0, 16, int(lat0 * 1e7), int(lon0 * 1e7), 0.0, frame=0),   # home (ArduPilot seq 0)
             item(1, 22, z=3.0),                                             # TAKEOFF 3 m
             item(2, 16, int(lat_wp * 1e7), int(lon0 * 1e7), 3.0),           # WAYPOINT 8 m north
             item(3, 21)]                                                    # LAND

    async def main():
        m, system = await _connect(stub.port)
        try:
            tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)
            assert await _wait(lambda: vehicle_ready(tel), 10.0)
            await mis.upload_mission(items)
            down = await mis.download_mission()
            assert [(i.seq, i.command, i.x, i.y) for i in down] == [(i.seq, i.command, i.x, i.y) for i in items]
            await act.arm()
            assert await _wait(tel.armed, 3.0)
            await mis.start_mission()
            max_north = 0.0
            t0 = time.monotonic()
            while time.monotonic() - t0 < 45.0:
                max_north = max(max_north, float(veh.state().position_ned_m[0]))
                if not await tel.armed():
                    break
                await asyncio.sleep(0.2)
            return max_north, await tel.armed()
        finally:
            m.destroy()

    max_north, armed = _run(main())
    assert [it.command for it in fc.mission.items] == [16, 22, 16, 21]
    assert max_north > 7.5
    assert not armed and fc.land_complete
    assert abs(veh.state().position_ned_m[0] - 8.0) < 0.6


def test_params_get_set_and_refused_arm_surfaces_as_command_denied(stub):
    fc = stub.fc

    async def main():
        m, system = await _connect(stub.port)
        try:
            par, act, tel = ParamAsync(system), ActionAsync(system), TelemetryAsync(system)
            capacity = await par.get_param_int("BATT_CAPACITY")
            land_speed = await par.get_param_float("LAND_SPEED")
            await par.set_param_float("LAND_SPEED", 30.0)
            after = await par.get_param_float("LAND_SPEED")
            # make the prearm battery check fail: the pack is ~25 V, ask for 40 V
            await par.set_param_float("BATT_ARM_VOLT", 40.0)
            texts = []

            async def collect():
                async for st in tel.subscribe_status_text():
                    texts.append(st.text)

            task = asyncio.ensure_future(collect())
            await asyncio.sleep(0.3)
            with pytest.raises(ActionError) as err:
                await act.arm()
            await asyncio.sleep(0.5)
            task.cancel()
            return capacity, land_speed, after, err.value.result, texts, await tel.armed()
        finally:
            m.destroy()

    capacity, land_speed, after, result, texts, armed = _run(main())
    assert capacity == 8000
    assert land_speed == pytest.approx(35.0)
    assert after == pytest.approx(30.0) and fc.params["LAND_SPEED"] == 30.0
    assert fc.params["BATT_ARM_VOLT"] == 40.0
    assert result == ActionResult.COMMAND_DENIED
    assert not armed and not fc.armed
    assert any(t.startswith("PreArm: Battery 1 below minimum arming voltage") for t in texts), texts
    np.testing.assert_array_equal(stub.server.loop.vehicle.rotor_thrust_n(), 0.0)


def test_offboard_velocity_then_stop_brakes(stub):
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw

    fc = stub.fc
    veh = stub.server.loop.vehicle

    async def main():
        m, system = await _connect(stub.port)
        try:
            act, off, tel = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
            assert await _wait(lambda: vehicle_ready(tel), 10.0)
            await act.arm()
            await act.set_takeoff_altitude(3.0)
            await act.takeoff()
            await _sim_sleep(fc, 6.0)
            await off.set_velocity_ned(VelocityNedYaw(0.0, 1.5, 0.0, 90.0))   # east at 1.5 m/s
            await off.start()
            await _sim_sleep(fc, 3.0)
            moving = veh.state().velocity_ned_m_s.copy()
            mode_offboard = fc.mode
            await off.stop()
            await _sim_sleep(fc, 3.0)
            return moving, mode_offboard, veh.state().velocity_ned_m_s.copy()
        finally:
            m.destroy()

    moving, mode_offboard, after = _run(main())
    assert mode_offboard == 4                              # MAVSDK's Offboard is ArduPilot GUIDED
    assert abs(moving[1] - 1.5) < 0.2 and abs(moving[0]) < 0.2
    assert np.linalg.norm(after) < 0.15 and fc.armed     # stopped and holding in the air
    assert abs(fc.yaw_rad - math.pi / 2) < 0.15
