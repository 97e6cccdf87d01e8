"""Mission store and the MAVLink mission protocol (vehicle side), ArduPilot flavour.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1) -> MISSION_ITEM_INT each -> one MISSION_ACK
after the last item. A duplicated item (the client's retry) re-triggers the request for the next
one; an out-of-order item is answered by re-requesting the one expected; silence for
``ITEM_TIMEOUT_S`` re-requests, and after ``MAX_RETRIES`` the upload fails with a MISSION_ACK
error (the old mission stays). Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then
MISSION_REQUEST_INT / MISSION_REQUEST(seq) -> MISSION_ITEM_INT. Seq 0 is home, as on ArduPilot:
it is stored but not flown. Only the mission type 0 (MISSION) is supported; fence and rally
requests get MAV_MISSION_UNSUPPORTED.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

ITEM_TIMEOUT_S = 1.0
MAX_RETRIES = 5

# commands AUTO can fly
FLYABLE = {mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LAND,
           mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_DO_CHANGE_SPEED}
FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
          mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_MISSION}


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it (x, y: degE7; z: metres)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_msg(cls, m) -> MissionItem:
        if m.get_type() == "MISSION_ITEM":   # float lat/lon form
            x, y = int(round(m.x * 1e7)), int(round(m.y * 1e7))
        else:
            x, y = int(m.x), int(m.y)
        return cls(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                   m.param3, m.param4, x, y, float(m.z))

    def to_msg(self, target_system: int, target_component: int):
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y,
            self.z, mavlink.MAV_MISSION_TYPE_MISSION)

    def to_float_msg(self, target_system: int, target_component: int):
        """The legacy MISSION_ITEM form (lat/lon in float degrees)."""
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x / 1e7,
            self.y / 1e7, self.z, mavlink.MAV_MISSION_TYPE_MISSION)


def check_item(item: MissionItem) -> str | None:
    """Why AUTO could not fly this item, or None. Seq 0 (home) is not checked."""
    if item.seq == 0:
        return None
    if item.command not in FLYABLE:
        return f"unsupported command {item.command}"
    if item.command in (mavlink.MAV_CMD_NAV_WAYPOINT,) and item.frame not in FRAMES:
        return f"unsupported frame {item.frame}"
    if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.x == 0 and item.y == 0:
        return "waypoint at 0,0"
    return None


class MissionProtocol:
    """Mission storage plus the upload/download state machines. Call :meth:`step` regularly."""

    def __init__(self):
        self.items: list[MissionItem] = []
        self.current_seq = 0
        self.changed = 0                     # bumps on every accepted upload or clear
        self._up: dict | None = None         # upload in progress
        self.last_error: str | None = None   # why the last upload was refused (for STATUSTEXT)

    # ---- helpers
    @staticmethod
    def _ack(src, result: int, mission_type: int = 0):
        return mavlink.MAVLink_mission_ack_message(src[0], src[1], result, mission_type)

    def _request(self, src, seq: int):
        return mavlink.MAVLink_mission_request_int_message(src[0], src[1], seq, mavlink.MAV_MISSION_TYPE_MISSION)

    @property
    def uploading(self) -> bool:
        return self._up is not None

    # ---- messages
    def handle(self, msg, now_s: float, flying_auto: bool = False) -> list:
        """Replies to one mission-protocol message (empty list if it is not one of ours)."""
        t = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", 0)
        if t in ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL") and mtype != 0:
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        if t == "MISSION_COUNT":
            if msg.count == 0:
                self.items = []
                self.current_seq = 0
                self.changed += 1
                self._up = None
                return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]
            if msg.count > 700:
                return [self._ack(src, mavlink.MAV_MISSION_NO_SPACE)]
            self._up = {"src": src, "count": msg.count, "items": [], "next": 0, "t": now_s, "tries": 0}
            return [self._request(src, 0)]
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self._up
            if mtype != 0:
                return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
            if up is None or src != up["src"]:
                return [self._ack(src, mavlink.MAV_MISSION_DENIED)]
            if msg.seq < up["next"]:          # a retry of one we already have
                return [self._request(src, up["next"])]
            if msg.seq > up["next"]:
                return [self._request(src, up["next"])]
            item = MissionItem.from_msg(msg)
            why = check_item(item)
            if why is not None:
                self._up = None
                self.last_error = f"Mission: item {item.seq}: {why}"
                return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED if "command" in why
                                  else mavlink.MAV_MISSION_UNSUPPORTED_FRAME if "frame" in why
                                  else mavlink.MAV_MISSION_INVALID)]
            up["items"].append(item)
            up["next"] += 1
            up["t"] = now_s
            up["tries"] = 0
            if up["next"] == up["count"]:
                self.items = [replace(it, current=0) for it in up["items"]]
                self.current_seq = 1 if len(self.items) > 1 else 0
                self.changed += 1
                self._up = None
                return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]
            return [self._request(src, up["next"])]
        if t == "MISSION_REQUEST_LIST":
            return [mavlink.MAVLink_mission_count_message(src[0], src[1], len(self.items), 0)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if mtype != 0:
                return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
            if not 0 <= msg.seq < len(self.items):
                return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)]
            item = replace(self.items[msg.seq], current=int(msg.seq == self.current_seq))
            if t == "MISSION_REQUEST":        # the legacy float form gets the float item back
                return [item.to_float_msg(src[0], src[1])]
            return [item.to_msg(src[0], src[1])]
        if t == "MISSION_CLEAR_ALL":
            self.items = []
            self.current_seq = 0
            self.changed += 1
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]
        if t == "MISSION_ACK":
            return []                         # end of a download: nothing to do
        return []

    def set_current(self, seq: int) -> bool:
        """Make seq the next item flown; False if there is no such item."""
        if not 0 <= seq < len(self.items):
            return False
        self.current_seq = max(seq, 1) if len(self.items) > 1 else seq
        return True

    def step(self, now_s: float) -> list:
        """Re-request a stalled upload item; give up after MAX_RETRIES (MISSION_ACK error)."""
        up = self._up
        if up is None or now_s - up["t"] < ITEM_TIMEOUT_S:
            return []
        up["tries"] += 1
        up["t"] = now_s
        if up["tries"] > MAX_RETRIES:
            self._up = None
            return [self._ack(up["src"], mavlink.MAV_MISSION_OPERATION_CANCELLED)]
        return [self._request(up["src"], up["next"])]
