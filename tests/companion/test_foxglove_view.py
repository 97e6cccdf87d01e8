"""The Foxglove view: what it records into an MCAP file (read back with the mcap reader and its
protobuf decoder), what its live WebSocket server sends a subscriber, and the layout file."""

from __future__ import annotations

import asyncio
import json
import math
import re

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="the Foxglove view needs the [foxglove] extra: pip install 'morphogear[foxglove]'")
pytest.importorskip("mcap_protobuf", reason="reading MCAP back needs mcap-protobuf-support (the [test] extra)")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion import foxglove_view as fv  # noqa: E402
from companion.component import CompanionComponent  # noqa: E402
from companion.router import Router  # noqa: E402
from companion.supervisor import Supervisor  # noqa: E402
from modes.walk.kinematics import LegKinematics  # noqa: E402
from tests.companion.test_component_dialect import FakeBody  # noqa: E402
from tests.mcap_reading import read_mcap  # noqa: E402

pytestmark = pytest.mark.timeout(60)


def _component():
    body = FakeBody()
    comp = CompanionComponent(Supervisor(), body)
    body.engine.status.joints_rad = np.full((4, 3), 0.05)
    return comp, body


def _fc(comp, mtype, **fields):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = getattr(mav, f"{mtype.lower()}_encode")(**fields)
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=1, srcComponent=1)
    for listener in comp.fc_listeners:
        listener(msg)


def test_a_recording_holds_every_channel_and_decodes(tmp_path):
    comp, body = _component()
    router = Router()                     # not started: the test ticks the view itself
    path = tmp_path / "view.mcap"
    clock = iter(range(1_000_000_000, 10**12, 50_000_000))
    view = fv.FoxgloveView(comp, router, body.robot, mcap_path=path, loop_stats=lambda: 3,
                           clock_ns=lambda: next(clock))
    _fc(comp, "ATTITUDE", time_boot_ms=0, roll=0.0, pitch=0.0, yaw=math.pi / 2, rollspeed=0, pitchspeed=0, yawspeed=0)
    _fc(comp, "LOCAL_POSITION_NED", time_boot_ms=0, x=1.0, y=2.0, z=-0.4, vx=0, vy=0, vz=0)
    _fc(comp, "STATUSTEXT", severity=4, text=b"PreArm: gyros not healthy", id=0, chunk_seq=0)
    view.tick()
    comp.servo_fault("servo 3 not answering")          # the supervisor raises SERVO_FAULT
    view.tick()
    view.close()
    view.tick()                                         # after close: nothing, no error
    channels, msgs = read_mcap(path)
    assert channels == {fv.TOPIC_TF: "foxglove.FrameTransforms", fv.TOPIC_LEGS: "foxglove.SceneUpdate",
                        fv.TOPIC_JOINTS: "foxglove.JointStates", fv.TOPIC_GOALS: "foxglove.JointStates",
                        fv.TOPIC_STATUS: "morphogear.Status", fv.TOPIC_LOG: "foxglove.Log"}
    assert len(msgs[fv.TOPIC_LEGS]) == 2 and view.tick_errors == 0
    # the body where the FC put it, under the fixed NED frame
    (_, tf) = msgs[fv.TOPIC_TF][0]
    body_tf = next(t for t in tf.transforms if t.child_frame_id == "body")
    assert (body_tf.parent_frame_id, body_tf.translation.x, body_tf.translation.y) == ("ned", 1.0, 2.0)
    assert body_tf.rotation.z == pytest.approx(math.sqrt(0.5)) and body_tf.rotation.w == pytest.approx(math.sqrt(0.5))
    # each leg's links end at the foot the kinematics put there for the measured joints
    (_, scene) = msgs[fv.TOPIC_LEGS][0]
    (entity,) = scene.entities
    feet = LegKinematics.from_params(body.robot).fk(body.feedback.legs_rad)
    assert len(entity.lines) == 4 and all(len(line.points) == 4 for line in entity.lines)
    for leg, line in enumerate(entity.lines):
        end = line.points[-1]
        assert (end.x, end.y, end.z) == pytest.approx(tuple(feet[leg]), abs=1e-5)
    colors = [(s.color.r, s.color.g) for s in entity.spheres]
    assert colors[0] == pytest.approx((0.9, 0.1)) and colors[1] == pytest.approx((1.0, 0.6))   # loaded, swing
    (_, joints) = msgs[fv.TOPIC_JOINTS][0]
    names = [j.name for j in joints.joints]
    assert names[:3] == ["right_front_hip_yaw", "right_front_hip_pitch", "right_front_knee"] and len(names) == 16
    assert joints.joints[2].effort == pytest.approx(-0.3) and joints.joints[5].position == pytest.approx(0.5)
    (_, goals) = msgs[fv.TOPIC_GOALS][0]
    assert [j.position for j in goals.joints] == pytest.approx([0.05] * 12)
    (_, status), (_, status2) = msgs[fv.TOPIC_STATUS]
    assert status["state"] == "ON_GROUND" and status["motion"] == "walking" and status["gait"] == "canter"
    assert status["deadline_misses"] == 3 and status["faults"] == [] and status2["faults"] == ["SERVO_FAULT"]
    texts = [(m.name, m.level, m.message) for _, m in msgs[fv.TOPIC_LOG]]
    assert ("fc", 3, "PreArm: gyros not healthy") in texts                       # WARNING
    assert ("faults", 4, "fault SERVO_FAULT") in texts                           # ERROR
    assert any(n == "companion" and "servo 3 not answering" in t for n, _, t in texts)


def test_the_live_server_sends_a_subscriber_the_status_and_the_scene(tmp_path):
    websockets = pytest.importorskip("websockets", reason="the live test subscribes with the websockets package")
    comp, body = _component()
    router = Router()
    comp.attach(router)
    router.start()
    view = fv.FoxgloveView(comp, router, body.robot, port=0, rate_hz=20.0)
    try:
        async def subscribe():
            async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
                channels, got = {}, {}
                while len(got) < 2:
                    m = await asyncio.wait_for(ws.recv(), 10.0)
                    if isinstance(m, str):
                        op = json.loads(m)
                        if op["op"] == "advertise":
                            channels.update({c["id"]: c for c in op["channels"]})
                            wanted = [cid for cid, c in channels.items() if c["topic"] in (fv.TOPIC_STATUS, fv.TOPIC_LEGS)]
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": cid, "channelId": cid} for cid in wanted]}))
                        continue
                    assert m[0] == 0x01                        # MessageData: subscription, log time, payload
                    sub = int.from_bytes(m[1:5], "little")
                    got[channels[sub]["topic"]] = m[13:]
                return channels, got
        channels, got = asyncio.run(subscribe())
    finally:
        view.close()
        router.stop()
    assert {c["topic"] for c in channels.values()} == set(fv.TOPICS)
    status = json.loads(got[fv.TOPIC_STATUS])
    assert status["state"] == "ON_GROUND" and status["feet_in_contact"] == [True, False, False, True]
    from foxglove.messages import SceneUpdate  # noqa: F401  (the schema the payload is)
    legs = next(c for c in channels.values() if c["topic"] == fv.TOPIC_LEGS)
    assert (legs["schemaName"], legs["encoding"]) == ("foxglove.SceneUpdate", "protobuf") and len(got[fv.TOPIC_LEGS]) > 100
    assert view.ticks > 0 and view.tick_errors == 0


def test_the_layout_file_is_the_generated_layout_and_opens_the_views_topics():
    assert fv.LAYOUT_PATH.read_text() == fv.layout_json(), "python -m companion.foxglove_view rewrites it"
    used = set(re.findall(r'"(/[a-z_/]+)', fv.LAYOUT_PATH.read_text()))
    topics = {u.split(".")[0] for u in used}
    assert topics <= set(fv.TOPICS) and {fv.TOPIC_LEGS, fv.TOPIC_STATUS, fv.TOPIC_LOG, fv.TOPIC_JOINTS} <= topics


def test_a_recording_never_overwrites_and_a_view_needs_a_sink(tmp_path):
    comp, body = _component()
    path = tmp_path / "old.mcap"
    path.write_bytes(b"keep me")
    with pytest.raises(fv.ViewError, match="exists"):
        fv.FoxgloveView(comp, Router(), body.robot, mcap_path=path)
    assert path.read_bytes() == b"keep me"
    with pytest.raises(ValueError, match="port or an MCAP"):
        fv.FoxgloveView(comp, Router(), body.robot)
    with pytest.raises(ValueError, match="rate"):
        fv.FoxgloveView(comp, Router(), body.robot, mcap_path=tmp_path / "x.mcap", rate_hz=0)
