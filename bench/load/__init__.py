"""Helpers of bench/bench_load.py: the load scene, a replaying CSI source and the counting router process."""
