"""Speed and memory benchmarks of dadt_ros, run as modules: ``python -m benchmarks.<name>``.

The shared command line, timing, percentiles, CPU line and JSON are in :mod:`benchmarks.harness`.
"""
