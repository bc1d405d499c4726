"""``python -m graycal.cli``."""

from graycal.cli import main

main()
