"""`python -m wsvdcurate.cli`."""

from . import main

main()
