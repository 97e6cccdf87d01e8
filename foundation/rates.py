"""Every loop rate of the simulated vehicle, declared once and checked to divide.

The lockstep runner and the real-time runner both advance the world in whole physics steps, so
each slower loop must run every N-th physics step with N a whole number; the FC loop's telemetry
streams likewise run every N-th FC loop. :func:`check_rates` enforces this and raises
:class:`ValueError` naming the pair that does not divide.

Why 1200 Hz physics: the stiffest parts of the model are the servo position loops (about
170 N m/rad on the hip-pitch MX-106 against ~0.05 kg m^2 of reflected rotor inertia, so
~60 rad/s) and the foot contacts of a 10.4 kg body; both are comfortably resolved at
0.83 ms with MuJoCo's implicitfast integrator, and 1200 Hz is the lowest rate that 400 Hz
(FC), 200 Hz (control, the paper's 5 ms) and 100 Hz (mocap) all divide. ``bench/sim_rtf.py``
measures what it costs.
"""

from __future__ import annotations

from dataclasses import dataclass

PHYSICS_HZ = 1200.0          # MuJoCo timestep 1/1200 s
FC_LOOP_HZ = 400.0           # ArduCopter main loop
CONTROL_HZ = 200.0           # gait engine tick / servo goal writes (paper: every 5 ms)
MOCAP_HZ = 100.0             # Vicon pose stream (paper's mocap)
TELEMETRY_HZ = {             # FC telemetry streams (each must divide FC_LOOP_HZ)
    "ATTITUDE": 50.0,
    "LOCAL_POSITION_NED": 50.0,
    "GLOBAL_POSITION_INT": 10.0,
    "VFR_HUD": 10.0,
    "SYS_STATUS": 2.0,
    "EXTENDED_SYS_STATE": 2.0,
    "BATTERY_STATUS": 2.0,
    "HEARTBEAT": 1.0,
}


@dataclass(frozen=True)
class Rates:
    """A consistent set of loop rates (Hz). Build with :meth:`checked`."""

    physics_hz: float = PHYSICS_HZ
    fc_loop_hz: float = FC_LOOP_HZ
    control_hz: float = CONTROL_HZ
    mocap_hz: float = MOCAP_HZ

    @classmethod
    def checked(cls, **kw: float) -> Rates:
        """Rates with the given overrides, validated by :func:`check_rates`.

        Raises:
            ValueError: a rate is not positive and finite, or does not divide the one it must.
        """
        r = cls(**kw)
        check_rates(r)
        return r

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def control_dt_s(self) -> float:
        return 1.0 / self.control_hz

    def steps_per(self, slower_hz: float) -> int:
        """Physics steps per period of a slower loop. Raises ValueError if it does not divide."""
        return ratio(self.physics_hz, slower_hz, "physics", f"{slower_hz:g} Hz loop")


def ratio(fast_hz: float, slow_hz: float, fast_name: str = "fast", slow_name: str = "slow") -> int:
    """How many ``fast`` periods fit in one ``slow`` period, exactly.

    Raises:
        ValueError: either rate is not positive/finite, slow > fast, or the ratio is not whole.
    """
    for name, hz in ((fast_name, fast_hz), (slow_name, slow_hz)):
        if not (isinstance(hz, (int, float)) and hz > 0 and hz != float("inf") and hz == hz):
            raise ValueError(f"{name} rate must be a positive finite number of Hz, got {hz!r}")
    n = fast_hz / slow_hz
    k = round(n)
    if k < 1 or abs(n - k) > 1e-9 * max(1.0, n):
        raise ValueError(f"{slow_name} rate {slow_hz:g} Hz does not divide {fast_name} rate "
                         f"{fast_hz:g} Hz (ratio {n:.6g} is not a whole number)")
    return k


def check_rates(r: Rates | None = None, telemetry_hz: dict[str, float] | None = None) -> None:
    """Check that FC, control and mocap divide physics, and telemetry divides the FC loop.

    Raises:
        ValueError: naming the first pair that does not divide.
    """
    r = r or Rates()
    ratio(r.physics_hz, r.fc_loop_hz, "physics", "FC loop")
    ratio(r.physics_hz, r.control_hz, "physics", "control")
    ratio(r.physics_hz, r.mocap_hz, "physics", "mocap")
    for name, hz in (TELEMETRY_HZ if telemetry_hz is None else telemetry_hz).items():
        ratio(r.fc_loop_hz, hz, "FC loop", f"telemetry {name}")


check_rates()
