"""The ``gavision`` command line.  Subcommands: ``bench`` (run the benchmarks).

``gavision bench`` needs the ``benchmarks`` package that ships next to gavision in this
repository (installed with it by ``pip install -e .``) and the bench extras for the peers;
it is imported only when the subcommand runs, so ``gavision`` itself stays light.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from ._version import __version__

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gavision", description="gavision command line")
    p.add_argument("--version", action="version", version=f"gavision {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    b = sub.add_parser("bench", help="run the benchmarks against scipy, OpenCV, pycolmap, "
                       "PoseLib, roma and kornia",
                       description="Benchmark gavision against its peers; writes "
                       "results.json, report.md and PNG plots to --out.")
    try:
        from benchmarks.runner import add_arguments
    except ImportError:
        b.set_defaults(_missing=True)
    else:
        add_arguments(b)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gavision`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if args.command == "bench":
        if getattr(args, "_missing", False):
            print("gavision bench: the 'benchmarks' package is not importable; run it from a "
                  "checkout of the repository (pip install -e '.[bench]').", file=sys.stderr)
            return 2
        from benchmarks.runner import run

        run(args)
        return 0
    parser.error(f"unknown command {args.command!r}")  # pragma: no cover
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
