"""Benchmarks of the rig. `python -m benchmarks [NAME ...] [--quick]` runs them and writes
benchmarks/REPORT.md. Each module `bench_NAME.py` has `run(quick: bool = False) -> str` that
measures and returns a Markdown section (medians, p99 and ratios measured in the same run)."""
