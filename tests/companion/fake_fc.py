"""A fake flight controller for the companion's tests: a TCP server speaking MAVLink as 1/1."""

from __future__ import annotations

import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink


def parse_all(parser, data):
    return [m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


class FakeFc:
    """TCP server as SITL; streams 1/1 heartbeats (armed flag, mode), EXTENDED_SYS_STATE and
    BATTERY_STATUS at 10 Hz from a thread and keeps what it receives. With ``ack_commands`` it
    acknowledges (ACCEPTED) every COMMAND_LONG that reaches the FC, as an FC would."""

    def __init__(self, ack_commands: bool = False):
        self.server = socket.socket()
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.port = self.server.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.armed = False
        self.landed_state = 1
        self.custom_mode = 0
        self.battery_pct = 80
        self.beating = True
        self.received: list = []
        self.ack_commands = ack_commands
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.conn = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self):
        self._thread.start()

    def _run(self):
        self.server.settimeout(5)
        self.conn, _ = self.server.accept()
        self.conn.settimeout(0.05)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        next_beat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.beating and now >= next_beat:
                next_beat = now + 0.1
                base = 1 | (128 if self.armed else 0)
                out = self.mav.heartbeat_encode(13, 3, base, self.custom_mode, 4).pack(self.mav)
                out += self.mav.extended_sys_state_encode(0, self.landed_state).pack(self.mav)
                out += self.mav.battery_status_encode(0, 0, 0, 2500, [65535] * 10, -1, -1, -1,
                                                      self.battery_pct).pack(self.mav)
                try:
                    self.conn.sendall(out)
                except OSError:
                    return
            try:
                data = self.conn.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            msgs = parse_all(parser, data)
            with self._lock:
                self.received += msgs
            for m in msgs:
                if self.ack_commands and m.get_type() == "COMMAND_LONG" and m.target_component in (0, 1):
                    ack = self.mav.command_ack_encode(m.command, 0, 0, 0, m.get_srcSystem(), m.get_srcComponent())
                    try:
                        self.conn.sendall(ack.pack(self.mav))
                    except OSError:
                        return

    def commands(self):
        with self._lock:
            return [m for m in self.received if m.get_type() == "COMMAND_LONG"]

    def close(self):
        self._stop.set()
        self._thread.join(3)
        if self.conn:
            self.conn.close()
        self.server.close()
