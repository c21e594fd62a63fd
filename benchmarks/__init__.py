"""Benchmarks: `python -m benchmarks.sweep` (the simulator against scipy and a numba loop)."""
