"""The parsph command line."""
from __future__ import annotations

import argparse
import sys

from . import __version__


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="parsph",
        description="Parallel 3D incompressible SPH for self-compacting concrete with steel fibres.",
    )
    p.add_argument("--version", action="version", version=f"parsph {__version__}")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    parser.parse_args(argv)
    parser.print_help()
    print("\nNo subcommands yet: the solver and its cases are still being built.", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
