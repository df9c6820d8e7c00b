"""`python -m benchmarks` (make bench): see run.py."""

from .run import main_keeping_figures

main_keeping_figures()
