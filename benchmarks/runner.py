"""Run the selected suites and write JSON, Markdown, PNG plots; print tables.

Used by ``gavision bench`` (gavision/cli.py) and ``python -m benchmarks``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from . import harness, report
from .suites import DEFAULT_SUITES, SUITES

__all__ = ["add_arguments", "run", "main"]


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--full", action="store_true",
                   help="full sizes and repeats (default: a quick run, a few minutes)")
    p.add_argument("--only", default=",".join(DEFAULT_SUITES), metavar="LIST",
                   help=f"comma-separated suites from {','.join(SUITES)} "
                   f"(default: {','.join(DEFAULT_SUITES)})")
    p.add_argument("--out", default="bench-out", metavar="DIR",
                   help="output folder for results.json, report.md and plots "
                   "(default: ./bench-out)")
    p.add_argument("--compare", metavar="FILE", default=None,
                   help="a previous results.json: print the change against it")
    p.add_argument("--seed", type=int, default=harness.Config.seed,
                   help="seed of every generated problem set")
    p.add_argument("--threads", type=int, default=1,
                   help="threads per library (BLAS, torch, OpenCV); default 1")
    p.add_argument("--alloc", choices=harness.MALLOC_POLICIES, default="warm",
                   help="output pages of every library (harness.set_malloc_policy): warm (freed "
                   "outputs' pages serve the next call; default) or fresh (each a new mapping)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--quiet", action="store_true", help="do not print the tables")
    # hidden: tiny sizes for the test-suite
    p.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)
    return p


def _suites(only: str) -> list[str]:
    names = [s.strip() for s in only.split(",") if s.strip()]
    bad = [s for s in names if s not in SUITES]
    if bad or not names:
        raise SystemExit(f"--only: unknown suite(s) {bad or only!r}; "
                         f"choose from {', '.join(SUITES)}")
    return names


def _command_line() -> str:
    """How this run was started, as a user would type it."""
    prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python"
    if prog == "__main__.py":
        prog = "python -m benchmarks"
    elif prog == "gavision":
        prog = "gavision"
    return " ".join([prog, *sys.argv[1:]])


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the suites named by ``args`` and write the outputs; returns the result dict."""
    names = _suites(args.only)
    mode = "tiny" if args.tiny else ("full" if args.full else "quick")
    threads = harness.set_threads(args.threads)
    malloc = harness.set_malloc_policy(getattr(args, "alloc", "warm"))  # before large outputs
    cfg = harness.Config.for_mode(mode, seed=args.seed, threads=args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # redraws (\r) only on a terminal: a redirected log gets the skip lines, not the bar
    progress = harness.Progress(len(names), enabled=not args.no_progress and sys.stderr.isatty())
    ctx = harness.Context(cfg, progress=progress)
    t0 = time.perf_counter()
    try:
        for name in names:
            progress.label(name)
            try:
                mod = importlib.import_module(f"{__package__}.suites.{name}")
                mod.run(ctx)
            except ImportError as exc:
                ctx.skip(f"suite {name}", f"a module it needs is missing ({exc})")
            progress.update(name)
    finally:
        progress.close()
    result: dict[str, Any] = {
        "schema": 1,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": _command_line(),
        "config": {"mode": mode, "seed": cfg.seed, "budget_s": cfg.budget_s,
                   "min_repeats": cfg.min_repeats, "max_repeats": cfg.max_repeats,
                   "suites": names},
        "threads": threads,
        "malloc": malloc,
        "machine": harness.machine_info(),
        "versions": harness.library_versions(),
        "elapsed_s": time.perf_counter() - t0,
        "skipped": ctx.skipped,
        "records": report.with_speedups(ctx.records),
    }
    result["plots"] = [] if args.no_plots else report.plots(result["records"], out)
    (out / "results.json").write_text(harness.dumps(result))
    (out / "report.md").write_text(report.markdown(result))
    if not args.quiet:
        print(report.tables(result["records"]))
        print(report.matrix_text(result["records"]))
    if args.compare:
        print(report.compare(report.load(args.compare), result))
    print(f"wrote {out / 'results.json'}, {out / 'report.md'}"
          + (f" and {len(result['plots'])} plots" if result["plots"] else "")
          + f" ({result['elapsed_s']:.0f} s)")
    return result


def main(argv: Sequence[str] | None = None) -> int:
    p = add_arguments(argparse.ArgumentParser(prog="python -m benchmarks",
                                              description="gavision benchmarks"))
    run(p.parse_args(argv))
    return 0
