"""The companion in Foxglove: a live WebSocket view and MCAP recordings, with the Foxglove SDK.

Channels (topic: schema), the same live (:class:`FoxgloveView`), recorded (``--mcap``) and
exported from a session's logs (:func:`morphogear.commands.log_cmd`):

* ``/tf`` (``foxglove.FrameTransforms``): ``world`` -> ``ned`` (fixed: Foxglove's z-up world
  over MAVLink's local NED frame) and ``ned`` -> ``body`` (the body FRD frame where the flight
  controller's LOCAL_POSITION_NED and ATTITUDE put it).
* ``/morphogear/legs`` (``foxglove.SceneUpdate``, frame ``body``): the frame plate, each leg's links
  (hip, hip-pitch joint, knee, foot) from the measured joints (the gait engine's targets while no
  feedback is fresh), each foot a sphere: green when the gait plans it in stance, orange in
  swing, red outlined when its knee load says it carries weight.
* ``/morphogear/joints`` (``foxglove.JointStates``): the 12 measured joints and 4 grippers, rad;
  ``effort`` is the servo's load, a signed fraction of its maximum.
* ``/morphogear/joint_goals`` (``foxglove.JointStates``): the gait engine's 12 joint targets.
* ``/morphogear/status`` (JSON, schema ``morphogear.Status``): supervisor state, faults, the gait
  engine's motion, gait, phase and cycle, distance walked, the running command and its progress,
  feet in contact and loaded, grippers, the ground estimate, the battery (the FC's), the leg
  loop's deadline misses.
* ``/morphogear/log`` (``foxglove.Log``): every STATUSTEXT the companion sends (and the FC's),
  at its severity, and each fault as it is raised and cleared (ERROR, then INFO).

The live view runs on the supervisor side, on the router's thread at its own rate (20 Hz by
default), from what the component already holds (:meth:`companion.component.CompanionComponent.status`:
the leg loop's latest tick and feedback as the BodyProxy hands them over): the 200 Hz leg loop is
another process and does nothing for it. ``bench/foxglove_view.py`` prints what it costs.
``companion/foxglove_layout.json`` (:func:`layout`) opens these channels in Foxglove.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import foxglove
import numpy as np
from foxglove.channels import (
    FrameTransformsChannel,
    JointStatesChannel,
    LogChannel,
    SceneUpdateChannel,
)
from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    JointState,
    JointStates,
    LinePrimitive,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from foundation.errors import MorphoGearError
from foundation.params import LEG_JOINTS, RobotParams
from foundation.protocol import CompanionStatus, Faults
from foundation.quat import euler_to_quat
from modes.walk.kinematics import LegKinematics

log = logging.getLogger(__name__)

VIEW_RATE_HZ = 20.0
DEFAULT_PORT = 8765                      # Foxglove's own default for a WebSocket data source
LAYOUT_PATH = Path(__file__).with_name("foxglove_layout.json")
TOPIC_TF, TOPIC_LEGS, TOPIC_JOINTS, TOPIC_GOALS = "/tf", "/morphogear/legs", "/morphogear/joints", "/morphogear/joint_goals"
TOPIC_STATUS, TOPIC_LOG = "/morphogear/status", "/morphogear/log"
TOPICS = (TOPIC_TF, TOPIC_LEGS, TOPIC_JOINTS, TOPIC_GOALS, TOPIC_STATUS, TOPIC_LOG)
FRAME_WORLD, FRAME_NED, FRAME_BODY = "world", "ned", "body"
# the NED -> z-up world rotation (x east, y north, z up): 180 degrees about (1, 1, 0)/sqrt(2)
_NED_IN_WORLD = Quaternion(x=math.sqrt(0.5), y=math.sqrt(0.5), z=0.0, w=0.0)
_STANCE, _SWING = Color(r=0.2, g=0.75, b=0.3, a=1.0), Color(r=1.0, g=0.6, b=0.1, a=1.0)
_LOADED, _LINK = Color(r=0.9, g=0.1, b=0.1, a=1.0), Color(r=0.25, g=0.45, b=0.9, a=1.0)
_PLATE = Color(r=0.5, g=0.5, b=0.55, a=0.8)
FOOT_SIZE_M = 0.04

STATUS_SCHEMA = {
    "title": "morphogear.Status",
    "description": "The MorphoGear companion's state (MORPHOGEAR_STATUS, the FC's battery and the leg loop's counters)",
    "type": "object",
    "properties": {
        "state": {"type": "string", "description": "supervisor state"},
        "state_number": {"type": "integer"},
        "faults": {"type": "array", "items": {"type": "string"}},
        "motion": {"type": ["string", "null"], "description": "what the gait engine does"},
        "gait": {"type": ["string", "null"]},
        "phase": {"type": "number", "description": "gait phase, 0..1"},
        "cycle": {"type": "integer"}, "cycles_total": {"type": "integer"},
        "walked_m": {"type": "number"},
        "command": {"type": "integer", "description": "running long-running command id, 0: none"},
        "progress_pct": {"type": "integer"},
        "feet_in_contact": {"type": "array", "items": {"type": "boolean"}},
        "feet_loaded": {"type": "array", "items": {"type": "boolean"}},
        "grippers": {"type": "array", "items": {"type": "string"}},
        "ground": {"type": ["object", "null"], "properties": {
            "north_m": {"type": "number"}, "east_m": {"type": "number"}, "yaw_rad": {"type": "number"},
            "sigma_m": {"type": ["number", "null"]}}},
        "external_pose_fresh": {"type": "boolean"},
        "battery_pct": {"type": ["number", "null"], "description": "the FC's remaining battery"},
        "deadline_misses": {"type": ["integer", "null"], "description": "the 200 Hz leg loop's"},
    },
}

# MAV_SEVERITY -> the Log's level
_LEVELS = {0: LogLevel.Fatal, 1: LogLevel.Fatal, 2: LogLevel.Error, 3: LogLevel.Error, 4: LogLevel.Warning,
           5: LogLevel.Info, 6: LogLevel.Info, 7: LogLevel.Debug}


class ViewError(MorphoGearError):
    """The view cannot start: the port is taken, the recording's file exists or cannot be written."""


@dataclass(frozen=True)
class ViewFrame:
    """One moment of the view: what every channel but the log shows.

    ``goals_rad``: the gait engine's joint targets (4, 3) or None; ``body_ned_m`` and
    ``attitude_rad`` (roll, pitch, yaw): where the FC puts the body, None before it said.
    """

    time_ns: int
    status: CompanionStatus
    goals_rad: tuple | None = None
    body_ned_m: tuple[float, float, float] | None = None
    attitude_rad: tuple[float, float, float] | None = None
    battery_pct: float | None = None
    deadline_misses: int | None = None


def _ts(time_ns: int) -> Timestamp:
    return Timestamp(sec=time_ns // 1_000_000_000, nsec=time_ns % 1_000_000_000)


def _finite_rows(rows) -> bool:
    return rows is not None and all(math.isfinite(v) for row in rows for v in row)


class ViewChannels:
    """The view's channels on one Foxglove context, and the messages of a :class:`ViewFrame`.

    Args:
        context: the ``foxglove.Context`` its sinks (a server, an MCAP writer) belong to.
        robot: the params the legs are drawn from (geometry, leg names).
    """

    def __init__(self, context: foxglove.Context, robot: RobotParams):
        self.robot = robot
        self.kin = LegKinematics.from_params(robot)
        self.joint_names = [f"{leg}_{j}" for leg in robot.leg_names for j in LEG_JOINTS]
        self.gripper_names = [f"{leg}_gripper" for leg in robot.leg_names]
        self.tf = FrameTransformsChannel(TOPIC_TF, context=context)
        self.legs = SceneUpdateChannel(TOPIC_LEGS, context=context)
        self.joints = JointStatesChannel(TOPIC_JOINTS, context=context)
        self.goals = JointStatesChannel(TOPIC_GOALS, context=context)
        self.status = foxglove.Channel(TOPIC_STATUS, context=context, message_encoding="json",
                                       schema=foxglove.Schema(name="morphogear.Status", encoding="jsonschema",
                                                              data=json.dumps(STATUS_SCHEMA).encode()))
        self.log = LogChannel(TOPIC_LOG, context=context)
        self._plate = float(robot.body.frame_radius_m)
        self._faults = Faults.NONE
        self.frames = 0

    # ---- one moment -----------------------------------------------------------------------

    def publish(self, f: ViewFrame) -> None:
        """Log every channel of ``f`` at its time (and a Log line for each fault raised or cleared)."""
        t, st = f.time_ns, f.status
        stamp = _ts(t)
        transforms = [FrameTransform(timestamp=stamp, parent_frame_id=FRAME_WORLD, child_frame_id=FRAME_NED,
                                     translation=Vector3(x=0.0, y=0.0, z=0.0), rotation=_NED_IN_WORLD)]
        if f.body_ned_m is not None and f.attitude_rad is not None:
            w, x, y, z = euler_to_quat(*f.attitude_rad)
            n, e, d = f.body_ned_m
            transforms.append(FrameTransform(timestamp=stamp, parent_frame_id=FRAME_NED, child_frame_id=FRAME_BODY,
                                             translation=Vector3(x=n, y=e, z=d),
                                             rotation=Quaternion(x=x, y=y, z=z, w=w)))
        self.tf.log(FrameTransforms(transforms=transforms), log_time=t)
        joints = st.joints_rad if _finite_rows(st.joints_rad) else f.goals_rad
        if _finite_rows(joints):
            self.legs.log(self._scene(stamp, np.asarray(joints, dtype=float), st), log_time=t)
        loads = [v for row in st.joint_loads for v in row]
        self.joints.log(JointStates(timestamp=stamp, joints=[
            *(JointState(name=n, position=q, effort=None if math.isnan(load) else load)
              for n, q, load in zip(self.joint_names, (v for row in st.joints_rad for v in row), loads, strict=True)),
            *(JointState(name=n, position=q) for n, q in zip(self.gripper_names, st.grippers_rad, strict=True))]),
            log_time=t)
        if f.goals_rad is not None:
            self.goals.log(JointStates(timestamp=stamp, joints=[
                JointState(name=n, position=float(q))
                for n, q in zip(self.joint_names, (v for row in f.goals_rad for v in row), strict=True)]), log_time=t)
        self.status.log(status_json(f), log_time=t)
        self._fault_lines(t, st.faults)
        self.frames += 1

    def text(self, time_ns: int, text: str, severity: int, name: str = "companion") -> None:
        """One STATUSTEXT as a Log line (``name``: who said it)."""
        self.log.log(Log(timestamp=_ts(time_ns), level=_LEVELS.get(int(severity), LogLevel.Unknown),
                         message=text, name=name), log_time=time_ns)

    def _fault_lines(self, t: int, faults: Faults) -> None:
        raised, cleared = faults & ~self._faults, self._faults & ~faults
        for flag in Faults:
            if flag and flag & raised:
                self.text(t, f"fault {flag.name}", 3, "faults")
            elif flag and flag & cleared:
                self.text(t, f"fault {flag.name} cleared", 6, "faults")
        self._faults = faults

    def _scene(self, stamp: Timestamp, q: np.ndarray, st: CompanionStatus) -> SceneUpdate:
        kin = self.kin
        offset = np.stack([kin.hip_offset_m * np.cos(q[:, 0]), kin.hip_offset_m * np.sin(q[:, 0]),
                           np.zeros(4)], axis=-1)
        chain = np.stack([np.broadcast_to(kin.hip_body_m, (4, 3)), kin.leg_to_body(offset),
                          kin.leg_to_body(kin.knee_leg_frame(q)), kin.fk(q)], axis=1)      # (4 legs, 4 points, 3)
        ident = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        lines = [LinePrimitive(thickness=0.02, points=[Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in leg],
                               color=_LINK) for leg in chain]
        feet = [SpherePrimitive(pose=Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=ident),
                                size=Vector3(x=FOOT_SIZE_M, y=FOOT_SIZE_M, z=FOOT_SIZE_M),
                                color=_LOADED if loaded else (_STANCE if contact else _SWING))
                for p, contact, loaded in zip(chain[:, 3], st.feet_in_contact, st.feet_loaded, strict=True)]
        d = 2 * self._plate
        plate = CubePrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=ident),
                              size=Vector3(x=d, y=d, z=float(self.robot.body.frame_thickness_m)), color=_PLATE)
        return SceneUpdate(entities=[SceneEntity(timestamp=stamp, frame_id=FRAME_BODY, id="robot",
                                                 frame_locked=True, lines=lines, spheres=feet, cubes=[plate])])

    def close(self) -> None:
        for ch in (self.tf, self.legs, self.joints, self.goals, self.status, self.log):
            ch.close()


def status_json(f: ViewFrame) -> dict:
    """The ``/morphogear/status`` message of a frame (JSON: NaN becomes null)."""
    st = f.status

    def num(v):
        return None if v is None or not math.isfinite(v) else float(v)

    g = st.ground
    return {"state": st.state.name, "state_number": int(st.state),
            "faults": [flag.name for flag in Faults if flag and flag & st.faults],
            "motion": st.motion, "gait": st.gait, "phase": num(st.phase) or 0.0, "cycle": st.cycle,
            "cycles_total": st.cycles_total, "walked_m": num(st.walked_m) or 0.0, "command": st.command,
            "progress_pct": st.progress_pct, "feet_in_contact": list(st.feet_in_contact),
            "feet_loaded": list(st.feet_loaded), "grippers": [s.name for s in st.grippers],
            "ground": None if g is None else {"north_m": num(g.north_m), "east_m": num(g.east_m),
                                              "yaw_rad": num(g.yaw_rad), "sigma_m": num(g.sigma_m)},
            "external_pose_fresh": st.external_pose_fresh, "battery_pct": num(f.battery_pct),
            "deadline_misses": f.deadline_misses}


def open_sinks(context: foxglove.Context, *, port: int | None = None, host: str = "127.0.0.1",
               mcap_path: Path | None = None, name: str = "MorphoGear companion"):
    """Start the WebSocket server (``port``; 0: a free one) and/or the MCAP writer on ``context``.
    Returns (server or None, writer or None).

    Raises:
        ViewError: the file exists (nothing is overwritten) or cannot be created; the port is taken.
    """
    writer = server = None
    if mcap_path is not None:
        path = Path(mcap_path)
        if path.exists():
            raise ViewError(f"{path}: exists (an MCAP recording is never overwritten)")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            writer = foxglove.open_mcap(path, context=context)
        except Exception as exc:        # noqa: BLE001 - the SDK raises its own error types
            raise ViewError(f"{path}: cannot write the MCAP recording: {exc}") from exc
    if port is not None:
        try:
            server = foxglove.start_server(name=name, host=host, port=port, context=context)
        except Exception as exc:        # noqa: BLE001
            if writer is not None:
                writer.close()
            raise ViewError(f"Foxglove server on {host}:{port}: {exc}") from exc
    return server, writer


class FoxgloveView:
    """The live view of a running companion (see the module doc).

    Args:
        component: the companion's :class:`companion.component.CompanionComponent` (its status,
            its STATUSTEXTs, the FC messages it hears).
        router: the router whose thread runs the view (``call_every``).
        robot: the params the legs are drawn from.
        port: serve the WebSocket view on this port (0: a free one; None: no server).
        host: the address the server binds (loopback by default: the view is for this machine,
            or a tunnel; ``0.0.0.0`` serves the network).
        mcap_path: record the same channels into this new file (None: no recording).
        rate_hz: frames per second.
        loop_stats: () -> the leg loop's deadline misses (None: not shown).
        clock_ns: wall-clock nanoseconds (the messages' log time).

    Raises:
        ValueError: a rate out of range. ViewError: see :func:`open_sinks`.
    """

    def __init__(self, component, router, robot: RobotParams, *, port: int | None = None, host: str = "127.0.0.1",
                 mcap_path: Path | None = None, rate_hz: float = VIEW_RATE_HZ,
                 loop_stats: Callable[[], int | None] | None = None, clock_ns: Callable[[], int] = time.time_ns):
        if not (isinstance(rate_hz, (int, float)) and 0 < rate_hz <= 200 and math.isfinite(rate_hz)):
            raise ValueError(f"view rate {rate_hz!r} Hz must be in (0, 200]")
        if port is None and mcap_path is None:
            raise ValueError("a view needs a server port or an MCAP file (or both)")
        self.component, self.router, self.rate_hz = component, router, float(rate_hz)
        self.clock_ns = clock_ns
        self.loop_stats = loop_stats
        self.context = foxglove.Context()
        self.channels = ViewChannels(self.context, robot)
        self.server, self.writer = open_sinks(self.context, port=port, host=host, mcap_path=mcap_path)
        self.mcap_path = Path(mcap_path) if mcap_path is not None else None
        self._lock = threading.Lock()
        self._closed = False
        self._attitude: tuple[float, float, float] | None = None
        self._ned: tuple[float, float, float] | None = None
        self.ticks = 0
        self.tick_errors = 0
        fc = component.fc
        self._fc_id = (fc.fc_sysid, fc.fc_compid)
        from pymavlink.dialects.v20 import ardupilotmega as mavlink
        component.wanted_ids = component.wanted_ids | {mavlink.MAVLINK_MSG_ID_STATUSTEXT}   # the FC's texts
        component.fc_listeners.append(self.on_fc_message)
        component.text_listeners.append(self.on_text)
        router.call_every(1.0 / self.rate_hz, self.tick)

    @property
    def port(self) -> int | None:
        """The server's port (the one chosen for port 0), None without a server."""
        return self.server.port if self.server is not None else None

    def on_fc_message(self, msg) -> None:
        """FC messages (router thread): where it puts the body, and its STATUSTEXTs."""
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self._fc_id:
            return
        t = msg.get_type()
        if t == "ATTITUDE":
            self._attitude = (float(msg.roll), float(msg.pitch), float(msg.yaw))
        elif t == "LOCAL_POSITION_NED":
            self._ned = (float(msg.x), float(msg.y), float(msg.z))
        elif t == "STATUSTEXT" and not self._closed:
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            self.channels.text(self.clock_ns(), text.rstrip("\0"), int(msg.severity), "fc")

    def on_text(self, text: str, severity: int) -> None:
        with self._lock:
            if not self._closed:
                self.channels.text(self.clock_ns(), text, severity)

    def frame(self) -> ViewFrame:
        """The view of now (router thread)."""
        comp = self.component
        engine = getattr(getattr(comp.executor, "engine", None), "status", None)
        goals = getattr(engine, "joints_rad", None)
        tel = comp.fc.telemetry
        return ViewFrame(time_ns=self.clock_ns(), status=comp.status(),
                         goals_rad=None if goals is None else tuple(tuple(float(v) for v in row) for row in goals),
                         body_ned_m=self._ned, attitude_rad=self._attitude,
                         battery_pct=tel.battery_remaining_pct if tel is not None else None,
                         deadline_misses=self.loop_stats() if self.loop_stats is not None else None)

    def tick(self) -> None:
        """One frame on every channel (router timer); an error is logged and counted, never raised
        into the router."""
        with self._lock:
            if self._closed:
                return
            try:
                self.channels.publish(self.frame())
                self.ticks += 1
            except Exception:           # noqa: BLE001 - the view must never stop the router
                self.tick_errors += 1
                if self.tick_errors <= 3:
                    log.exception("Foxglove view frame failed")

    def close(self) -> None:
        """Stop publishing, finish the MCAP file and stop the server (the router may still run)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self.writer is not None:
                self.writer.close()
            if self.server is not None:
                self.server.stop()


def layout():
    """The Foxglove layout that opens the view's channels: the 3D scene (legs, feet, frames) beside
    the state and gait plots, the joints, the log and the latest status."""
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(title="MorphoGear", config=fl.ThreeDeeConfig(
        follow_tf=FRAME_BODY, follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(distance=2.5, phi=60.0, theta_offset=45.0, perspective=True),
        topics={TOPIC_LEGS: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        transforms={f"frame:{FRAME_BODY}": fl.BaseRendererLayerSettingsTransform(visible=True)}))
    states = fl.StateTransitionsPanel(title="state and gait", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value=f"{TOPIC_STATUS}.state", label="state"),
        fl.StateTransitionsSeries(value=f"{TOPIC_STATUS}.motion", label="gait engine"),
        fl.StateTransitionsSeries(value=f"{TOPIC_STATUS}.gait", label="gait")]))
    phase = fl.PlotPanel(title="gait phase and distance", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{TOPIC_STATUS}.phase", label="phase"),
        fl.PlotSeries(value=f"{TOPIC_STATUS}.walked_m", label="walked, m"),
        fl.PlotSeries(value=f"{TOPIC_STATUS}.battery_pct", label="battery, %", use_right_y_axis=True)]))
    joints = fl.PlotPanel(title="right front leg: measured and goal, rad", config=fl.PlotConfig(paths=[
        *(fl.PlotSeries(value=f"{TOPIC_JOINTS}.joints[{i}].position", label=f"measured {j}")
          for i, j in enumerate(LEG_JOINTS)),
        *(fl.PlotSeries(value=f"{TOPIC_GOALS}.joints[{i}].position", label=f"goal {j}", line_style="dashed")
          for i, j in enumerate(LEG_JOINTS))]))
    logs = fl.LogPanel(title="companion and FC log", config=fl.LogConfig(topic_to_render=TOPIC_LOG))
    raw = fl.RawMessagesPanel(title="status", config=fl.RawMessagesConfig(topic_path=TOPIC_STATUS))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=states), fl.SplitItem(content=phase), fl.SplitItem(content=joints)])
    bottom = fl.SplitContainer(direction="row", items=[fl.SplitItem(proportion=2, content=logs),
                                                       fl.SplitItem(content=raw)])
    top = fl.SplitContainer(direction="row", items=[fl.SplitItem(proportion=3, content=three_d),
                                                    fl.SplitItem(proportion=2, content=right)])
    return fl.Layout(content=fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=top), fl.SplitItem(proportion=1, content=bottom)]))


def layout_json() -> str:
    """:func:`layout` as the text of ``companion/foxglove_layout.json`` (``python -m
    companion.foxglove_view`` writes it; a test keeps the file equal to it)."""
    return json.dumps(json.loads(layout().to_json()), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":
    LAYOUT_PATH.write_text(layout_json())
    print(f"wrote {LAYOUT_PATH}")
