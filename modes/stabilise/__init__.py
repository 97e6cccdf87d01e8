"""Stabilise: rotor assist while walking (the rotors carry part of the weight, the FC keeps the
body level)."""
