"""Benchmarks: `python -m uavjax.bench.NAME`. Each measures ours and a reference in the
same run and ends with one line of key=value pairs headed by `ratio=` (> 1: ours wins)."""
