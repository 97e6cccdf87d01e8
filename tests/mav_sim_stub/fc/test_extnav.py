"""The FC stub's ExternalNav source (EK3_SRC1_POSXY 6, VISO_TYPE != 0), as ArduPilot is set up
for non-GPS navigation: its horizontal position is what VISION_POSITION_ESTIMATE / ODOMETRY
say, dead-reckoned between them; GPS_RAW_INT still reports the GPS sensor."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

ENC = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)


def _vpe(n, e, reset=0):
    return ENC.vision_position_estimate_encode(0, n, e, 0.0, 0.0, 0.0, 0.0, [0.0] * 21, reset)


def _run(fc, loop, seconds):
    for _ in range(int(seconds * loop.fc_hz)):
        loop.tick()


def _local(fc):
    m = fc.telemetry.build("LOCAL_POSITION_NED")
    return np.array([m.x, m.y])


def test_extnav_position_is_what_the_companion_sends_and_gps_stays_the_sensor(make_fc):
    fc, veh, loop = make_fc(EK3_SRC1_POSXY=6, VISO_TYPE=1)
    _run(fc, loop, 0.2)
    assert "PreArm: ExtNav position not received" in fc.prearm_failures()
    fc.handle(_vpe(0.40, -0.25, reset=1))
    _run(fc, loop, 0.05)
    assert np.allclose(_local(fc), [0.40, -0.25], atol=0.01)
    assert not any("ExtNav" in f for f in fc.prearm_failures())
    gps = fc.telemetry.build("GPS_RAW_INT")
    lat, lon, _ = fc.origin.to_global(*fc.gps_ned)
    assert abs(gps.lat - round(lat * 1e7)) <= 1          # the sensor, not the ExtNav position
    assert np.linalg.norm(fc.gps_ned[:2]) < 0.1
    # ODOMETRY in LOCAL_FRD is taken too; a reset counter change is counted
    fc.handle(ENC.odometry_encode(0, 20, 12, 0.1, 0.2, 0.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                  [0.0] * 21, [0.0] * 21, 2, 3, 0))
    _run(fc, loop, 0.05)
    assert np.allclose(_local(fc), [0.1, 0.2], atol=0.01)
    assert fc.extnav_received == 2 and fc.extnav_resets == 1
    # stale after EXTNAV_TIMEOUT_S: position modes refused
    _run(fc, loop, 0.6)
    assert not fc.position_ok()
    assert "PreArm: ExtNav position not received" in fc.prearm_failures()


def test_extnav_ignored_with_viso_type_0_and_with_gps_source(make_fc):
    fc, veh, loop = make_fc(EK3_SRC1_POSXY=6, VISO_TYPE=0)
    fc.handle(_vpe(1.0, 1.0))
    _run(fc, loop, 0.05)
    assert np.linalg.norm(_local(fc)) < 0.1
    assert fc.extnav_ignored == 1 and not fc.dropped          # not an error: SYS_STATUS stays clean
    fc2, _, loop2 = make_fc(VISO_TYPE=1)            # EK3_SRC1_POSXY 3 (GPS), the default
    fc2.handle(_vpe(1.0, 1.0))
    _run(fc2, loop2, 0.05)
    assert np.linalg.norm(_local(fc2)) < 0.1
    assert fc2.position_ok()
    # a wrong ODOMETRY frame is refused, not taken
    fc3, _, loop3 = make_fc(EK3_SRC1_POSXY=6, VISO_TYPE=1)
    fc3.handle(ENC.odometry_encode(0, 8, 12, 2.0, 2.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                   [0.0] * 21, [0.0] * 21, 0, 3, 0))
    _run(fc3, loop3, 0.05)
    assert np.linalg.norm(_local(fc3)) < 0.1 and fc3.dropped.get("extnav_frame:8") == 1
