"""Run a built-in case through the CLI on however many ranks mpiexec gave.

usage: run_case.py OUTDIR CASE [--set key=value ...]
"""
import sys

from parsph.cli import main

sys.exit(main(["run", sys.argv[2], "--out", sys.argv[1], "--quiet", *sys.argv[3:]]))
