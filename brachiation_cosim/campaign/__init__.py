"""``brachiation-cosim campaign``: Monte Carlo and grid sweeps of closed-loop runs on Dask.

Usage::

    brachiation-cosim campaign SPEC.toml [--out DIR] [--workers N | --scheduler ADDRESS]
                                         [--resume] [--report-only] [--dry-run]

The spec (:mod:`.spec`) gives a base run document and what varies (grids, random draws with a
seed); every case is resolved like a run configuration before anything runs. The cases run as
one Dask task each (:mod:`.runner`) on a ``LocalCluster`` of N single-threaded worker
processes (default: the number of cores) or on an existing cluster (``--scheduler``). Each
finished row goes to ``DIR/runs.jsonl`` at once; ``DIR/runs.parquet`` and ``runs.csv`` are
made from it; ``DIR/report.md`` and ``report.html`` (:mod:`.report`) at the end. Ctrl-C or a
kill leaves the journal intact and ``--resume`` finishes the rest. Bad input ends with one
line on stderr and exit status 2; an interrupt with status 130.

From Python: :func:`load_spec`, :func:`generate_cases`, :func:`run_campaign`,
:func:`write_report`, :func:`read_rows`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConfigError
from .report import wilson_interval, write_report
from .runner import CampaignInterrupted, read_rows, run_campaign, run_case
from .spec import generate_cases, load_spec, parse_spec

__all__ = [
    "command",
    "configure_parser",
    "generate_cases",
    "load_spec",
    "parse_spec",
    "read_rows",
    "run_campaign",
    "run_case",
    "wilson_interval",
    "write_report",
]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``campaign`` to its sub-parser."""
    parser.add_argument("spec", type=Path, help="campaign spec (TOML; see docs/campaigns.md)")
    parser.add_argument(
        "--out", type=Path, default=None, help="campaign directory (default: campaign-NAME)"
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes of the local Dask cluster, 1 thread each (default: cores)",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on an existing Dask cluster (e.g. tcp://host:8786) instead",
    )
    parser.add_argument(
        "--resume", action="store_true", help="finish the campaign in --out (same spec)"
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="only write the report again from the campaign in --out",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="check the spec and list the cases per group"
    )


def command(args: argparse.Namespace) -> int:
    """Run the campaign; exit 0 when it completed, 130 when interrupted."""
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {args.workers}")
    spec = load_spec(args.spec)
    out = args.out if args.out is not None else Path(f"campaign-{spec.name}")
    if args.report_only:
        paths = write_report(out)
        print(f"report: {paths['md']}, {paths['html']}")
        return 0
    cases = generate_cases(spec)
    if args.dry_run:
        print(f"{spec.source}: {len(cases)} cases, all valid")
        for group in spec.groups:
            count = sum(1 for c in cases if c.group == group.index)
            print(f"  {group.name}: {count}")
        return 0
    try:
        summary = run_campaign(
            spec,
            out,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            progress=not args.quiet,
            cases=cases,
        )
    except CampaignInterrupted as stop:
        s = stop.summary
        print(
            f"brachiation-cosim campaign: interrupted: {s.done} of {s.cases} runs are in "
            f"{out / 'runs.jsonl'}; finish with: brachiation-cosim campaign {args.spec} "
            f"--out {out} --resume",
            file=sys.stderr,
        )
        return 130
    paths = write_report(out)
    rate = wilson_interval(summary.succeeded, summary.done)
    print(
        f"campaign {spec.name}: {summary.done} runs ({summary.ran_now} now), "
        f"{summary.succeeded} succeeded ({100 * summary.succeeded / summary.done:.1f} %, "
        f"95 % interval {100 * rate[0]:.1f}-{100 * rate[1]:.1f} %), {summary.errors} errors"
    )
    print(f"table: {out / 'runs.parquet'}; report: {paths['html']}")
    return 0
