"""`make bench`: throughput, memory, scaling and accuracy of wsvdcurate, one module per section.

Not part of the installed package: run it from a checkout (`python -m benchmarks`; `run.py` holds
the command line). What it prints is read in docs/performance.md.
"""
