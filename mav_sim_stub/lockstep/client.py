"""The experiment's client: a mission script on the simulated clock, over MAVLink.

:class:`LockstepClient` is what a MAVSDK script is to the running companion, in one thread on
the lockstep clock: it sends a ground station's HEARTBEAT every second, sends the companion's
commands (``foundation.protocol`` requests, encoded once for every sender by
:func:`foundation.protocol.encode_request`) as COMMAND_LONG to 1/191, and waits -- by running
the simulation, :meth:`mav_sim_stub.lockstep.runtime.LockstepSim.run_until` -- for the final
COMMAND_ACK, reading the STATUSTEXT reason of a refusal as the MAVSDK client helpers do. It
keeps the companion's STATUSTEXTs and NAMED_VALUE_FLOATs and the FC's messages it hears.
"""

from __future__ import annotations

from dataclasses import dataclass

from foundation import protocol as P
from foundation.errors import MorphoGearError
from foundation.protocol import MavResult

CLIENT_SYSID = 245           # MAVSDK's default for a script
CLIENT_COMPID = 190
HEARTBEAT_PERIOD_S = 1.0
REASON_WAIT_S = 0.2          # simulated time to wait for a refusal's STATUSTEXT after its ack


class LockstepCommandError(MorphoGearError):
    """A companion command did not end ACCEPTED: ``result`` (MavResult or None: no final ack
    within the time given) and the companion's ``reason``."""

    def __init__(self, command: int, result: MavResult | None, reason: str):
        self.command, self.result, self.reason = command, result, reason
        name = P.COMMAND_NAMES.get(command, str(command))
        super().__init__(f"{name} {result.name if result is not None else 'no final ack'}: {reason}")


@dataclass(frozen=True)
class Ack:
    result: MavResult
    progress: int
    time_s: float


class LockstepClient:
    """See the module doc. ``peer`` is a :class:`mav_sim_stub.lockstep.pipes.MavPeer` on the
    companion's scripts endpoint; ``sim`` runs the world (``time_s``, ``run_until``)."""

    def __init__(self, peer, sim):
        self.peer, self.sim = peer, sim
        self.texts: list[tuple[float, str]] = []     # (time, text) of the companion's STATUSTEXTs
        self.fc_texts: list[tuple[float, str]] = []
        self.values: dict[str, float] = {}
        self.fc_heard: set[str] = set()              # FC message types heard
        self._assembler = P.StatusTextAssembler()
        self._acks: dict[int, list[Ack]] = {}
        self._next_heartbeat_s = 0.0
        self._request_id = 0

    # ---- every control period (the runtime calls it) -------------------------------------------

    def tick(self, now_s: float) -> None:
        if now_s + 1e-9 >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + HEARTBEAT_PERIOD_S
            self.peer.send(self.peer.mav.heartbeat_encode(6, 8, 0, 0, 4))   # GCS, INVALID autopilot, ACTIVE
        for msg in self.peer.receive():
            self._take(msg, now_s)

    def _take(self, msg, now_s: float) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        t = msg.get_type()
        if src == (P.COMPANION_SYSID, P.COMPANION_COMPID):
            if t == "COMMAND_ACK":
                self._acks.setdefault(int(msg.command), []).append(
                    Ack(MavResult(int(msg.result)), int(msg.progress), now_s))
            elif t == "STATUSTEXT":
                text = self._assembler.add(msg.text, int(getattr(msg, "id", 0)))
                if text is not None:
                    self.texts.append((now_s, text))
            elif t == "NAMED_VALUE_FLOAT":
                name = msg.name if isinstance(msg.name, str) else msg.name.decode()
                self.values[name.rstrip("\0")] = float(msg.value)
        elif src == (1, 1):
            self.fc_heard.add(t)
            if t == "COMMAND_ACK":
                self._acks.setdefault(int(msg.command), []).append(
                    Ack(MavResult(int(msg.result)), int(msg.progress), now_s))
            elif t == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
                self.fc_texts.append((now_s, text.rstrip("\0")))

    # ---- commands ----------------------------------------------------------------------------

    def wait_for_fc(self, timeout_s: float = 5.0) -> None:
        """Run until the FC's heartbeat and landed state have come through the companion.

        Raises:
            LockstepCommandError: not within ``timeout_s`` of simulated time.
        """
        if not self.sim.run_until(lambda: {"HEARTBEAT", "EXTENDED_SYS_STATE"} <= self.fc_heard, timeout_s):
            raise LockstepCommandError(0, None, f"no FC heartbeat through the companion in {timeout_s:g} s")

    def send(self, request: P.Request, timeout_s: float = 60.0) -> Ack:
        """Send a companion request and run until its final ack. Returns the ACCEPTED ack.

        Raises:
            LockstepCommandError: DENIED, FAILED, CANCELLED, UNSUPPORTED (with the reason), or
                no final ack within ``timeout_s`` of simulated time.
        """
        command, params = P.encode_request(request)
        return self.command(command, params, timeout_s)

    def command(self, command: int, params: tuple[float, ...], timeout_s: float = 60.0,
                target: tuple[int, int] = (P.COMPANION_SYSID, P.COMPANION_COMPID)) -> Ack:
        params = tuple(float(p) for p in params)
        if command in P.COMPANION_COMMANDS and command != P.CMD_DO_GRIPPER and params[6] == 0.0:
            self._request_id = self._request_id % (P.MAX_REQUEST_ID - 1) + 1
            params = (*params[:6], float(self._request_id))
        self._acks[command] = []
        seen = len(self.texts)
        self.peer.send(self.peer.mav.command_long_encode(target[0], target[1], command, 0, *params))
        final: list[Ack] = []

        def done() -> bool:
            final[:] = [a for a in self._acks.get(command, []) if a.result != MavResult.IN_PROGRESS]
            return bool(final)

        if not self.sim.run_until(done, timeout_s):
            raise LockstepCommandError(command, None, f"no final COMMAND_ACK within {timeout_s:g} s simulated")
        ack = final[0]
        if ack.result == MavResult.ACCEPTED:
            return ack
        prefix = f"{P.COMMAND_NAMES.get(command, str(command))} {ack.result.name}: "

        def reason() -> str | None:
            for _, text in reversed(self.texts[seen:]):
                if text.startswith(prefix):
                    return text[len(prefix):]
            return None

        self.sim.run_until(lambda: reason() is not None, REASON_WAIT_S)
        raise LockstepCommandError(command, ack.result, reason() or "")

    def texts_since(self, t_s: float, prefix: str = "") -> list[str]:
        """The companion's STATUSTEXTs from ``t_s`` on that start with ``prefix`` (without it)."""
        return [x[len(prefix):] for t, x in self.texts if t >= t_s and x.startswith(prefix)]
