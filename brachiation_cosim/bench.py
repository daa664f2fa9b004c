"""``brachiation-cosim bench``: run the repository's benchmark scripts.

The benchmarks live in ``benchmarks/`` (each a script with ``main(argv) -> int``) so that they
can also be run directly; this command finds them beside the package (an editable install or
a source checkout) and reports medians over repeated runs.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from . import progress
from .errors import ConfigError

BENCHMARKS_DIR = Path(__file__).resolve().parent.parent / "benchmarks"

#: name -> (script, what it measures)
BENCHMARKS: dict[str, tuple[str, str]] = {
    "fmu": ("bench_fmu.py", "CS steps/s through fmpy at h = 10 ms, and one doStep in C"),
    "paper": ("bench_paper.py", "paper LMPC: controller time per sample, whole-run wall time"),
    "tuned": ("bench_tuned.py", "tuned LMPC: time per sample, real-time factor of 5 cycles"),
    "grasp_window": (
        "bench_grasp_window.py", "grasp-window LMPC: time per sample, real-time factor"
    ),
    "native": ("bench_native.py", "C kernels of the controller and planner against numpy"),
    "campaign": ("bench_campaign.py", "campaign runs/min with 1 and 2 Dask workers, task overhead"),
}


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "name",
        nargs="?",
        default="all",
        choices=[*BENCHMARKS, "all"],
        help="which benchmark to run (default: all)",
    )
    parser.add_argument(
        "--repeats", type=int, default=None, help="repetitions (default: each script's own)"
    )


def _load(script: str):
    path = BENCHMARKS_DIR / script
    if not path.exists():
        raise ConfigError(f"benchmark script {path} not found (benchmarks need a source checkout)")
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def command(args: argparse.Namespace) -> int:
    if args.repeats is not None and args.repeats < 1:
        raise ConfigError(f"--repeats must be at least 1, got {args.repeats}")
    names = list(BENCHMARKS) if args.name == "all" else [args.name]
    status = 0
    for name in names:
        script, what = BENCHMARKS[name]
        print(f"== {name}: {what}")
        argv = [] if args.repeats is None else ["--repeats", str(args.repeats)]
        with progress.stage(f"benchmark {name}"):
            status = max(status, int(_load(script).main(argv) or 0))
    return status
