"""Physical constants the project shares (SI units, as everywhere inside)."""

GRAVITY_M_S2 = 9.80665        # standard gravity (ISO 80000-3), the one ArduPilot uses (GRAVITY_MSS)
