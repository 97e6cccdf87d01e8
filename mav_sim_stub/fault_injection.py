"""Run-time fault injection on the simulated servo bus, driven by the FC stub's SIM_* params.

As in ArduPilot SITL, a test (or a ground station) injects a fault by setting a ``SIM_``
parameter with PARAM_SET; ``morphogear sim`` hands every change to a
:class:`ServoFaultInjector` (a :attr:`FlightController.param_hooks` entry), which applies it to
the Dynamixel emulator while the companion is driving it:

=================== ========================================================================
``SIM_SRV_FAIL_ID``  this servo stops answering (and acting), as if unplugged; 0 = none
``SIM_SRV_HWERR_ID`` this servo raises the hardware error bits of ``SIM_SRV_HWERR``; 0 = none
``SIM_SRV_HWERR``    bits (the Dynamixel Hardware Error Status positions): 1 input voltage,
                     4 overheating, 32 overload; the servo's shutdown mask then drops its torque
``SIM_SRV_NOISE``    probability that a byte on the bus is corrupted, both directions (seeded
                     from ``SIM_SEED``)
=================== ========================================================================

An id that is not on the bus is refused (:class:`ParamRejected`: the FC keeps the old value and
says why in a STATUSTEXT). Clearing a fault (id 0, bits 0) puts the servo's conditions back; a
P2 servo's latched hardware error stays until the servo is rebooted, as on the real bus.
Battery faults need no hook: ``SIM_BATT_VOLTAGE`` set at run time is applied by the FC itself.

Every change is printed (``fault injection: ...``), so the sim's log shows when it happened.
"""

from __future__ import annotations

from collections.abc import Callable

from mav_sim_stub.fc.params_store import ParamRejected

HWERR_INPUT_VOLTAGE, HWERR_OVERHEATING, HWERR_OVERLOAD = 1, 4, 32
LOW_INPUT_VOLTAGE_V = 8.0            # below every MX model's minimum voltage limit (9.5 V)
NOMINAL_INPUT_VOLTAGE_V = 12.0
PARAM_NAMES = ("SIM_SRV_FAIL_ID", "SIM_SRV_HWERR_ID", "SIM_SRV_HWERR", "SIM_SRV_NOISE")


def describe_bits(bits: int) -> str:
    names = [n for b, n in ((HWERR_INPUT_VOLTAGE, "input voltage"), (HWERR_OVERHEATING, "overheating"),
                            (HWERR_OVERLOAD, "overload")) if bits & b]
    return ", ".join(names) or "none"


class ServoFaultInjector:
    """Param hook ``(name, value) -> None`` that applies SIM_SRV_* to an emulator.

    Args:
        emulator: a :class:`mav_sim_stub.dynamixel.emulator.DynamixelBusEmulator`.
        seed: seed of the line-noise RNG (``SIM_SEED``).
        say: where the change notes go (default ``print`` with flush).
    """

    def __init__(self, emulator, seed: int = 0, say: Callable[[str], None] | None = None):
        self.emulator = emulator
        self.seed = seed
        self.ids = {s.dxl_id for s in emulator.servos}
        self.say = say or (lambda text: print(text, flush=True))
        self.fail_id = 0
        self.hwerr_id = 0
        self.hwerr_bits = 0
        self.noise = 0.0
        self.changes = 0

    @property
    def active(self) -> bool:
        return bool(self.fail_id or (self.hwerr_id and self.hwerr_bits) or self.noise > 0)

    def apply_all(self, params) -> None:
        """Apply the current values of every SIM_SRV_* parameter (at start: ``--param``)."""
        for name in PARAM_NAMES:
            self(name, params[name])

    def _check_id(self, name: str, value: float) -> int:
        sid = int(value)
        if sid and sid not in self.ids:
            raise ParamRejected(f"{name}: no servo {sid} on the bus (ids {min(self.ids)}..{max(self.ids)})")
        return sid

    def __call__(self, name: str, value: float) -> None:
        if name == "SIM_SRV_FAIL_ID":
            sid = self._check_id(name, value)
            if sid == self.fail_id:
                return
            if self.fail_id:
                self.emulator.silence(self.fail_id, False)
                self.say(f"fault injection: servo {self.fail_id} answers again")
            self.fail_id = sid
            if sid:
                self.emulator.silence(sid, True)
                self.say(f"fault injection: servo {sid} stops answering")
        elif name in ("SIM_SRV_HWERR_ID", "SIM_SRV_HWERR"):
            sid = self._check_id(name, value) if name == "SIM_SRV_HWERR_ID" else self.hwerr_id
            bits = int(value) if name == "SIM_SRV_HWERR" else self.hwerr_bits
            if (sid, bits) == (self.hwerr_id, self.hwerr_bits):
                return
            if self.hwerr_id:
                self._set_conditions(self.hwerr_id, 0)
            self.hwerr_id, self.hwerr_bits = sid, bits
            if sid:
                self._set_conditions(sid, bits)
            if sid and bits:
                self.say(f"fault injection: servo {sid} hardware error 0x{bits:02X} ({describe_bits(bits)})")
            else:
                self.say("fault injection: no servo hardware error")
        elif name == "SIM_SRV_NOISE":
            p = float(value)
            if p == self.noise:
                return
            self.noise = p
            self.emulator.set_byte_noise(p, seed=self.seed)
            self.say(f"fault injection: servo bus byte noise {p:g}")
        else:
            return
        self.changes += 1

    def _set_conditions(self, sid: int, bits: int) -> None:
        self.emulator.set_overheat(sid, bool(bits & HWERR_OVERHEATING))
        self.emulator.set_overload(sid, bool(bits & HWERR_OVERLOAD))
        self.emulator.set_voltage(sid, LOW_INPUT_VOLTAGE_V if bits & HWERR_INPUT_VOLTAGE
                                  else NOMINAL_INPUT_VOLTAGE_V)
