"""Behaviours the supervisor switches between: pure controllers (state and command in, setpoints out)."""
