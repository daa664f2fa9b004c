"""Campaign throughput on a LocalCluster: runs per minute with 1 and 2 workers, and the
scheduler's overhead per task.

Each worker is warmed up first (imports, the FMU, the offline swing planning, which a
worker process caches per parameter set), so the rates are those of a long campaign. A
measurement submits ``--runs`` identical nominal runs at once and times them to the last
result. The overhead per task is measured two ways with a task that does nothing: the
round trip of one task at a time (latency), and the time per task of many submitted at once
(what a campaign of short runs pays, amortised).

Usage::

    python benchmarks/bench_campaign.py [--repeats 3] [--preset tuned] [--workers 1,2]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import time

from brachiation_cosim.campaign.runner import _noop, open_client, run_case
from brachiation_cosim.campaign.spec import generate_cases, parse_spec

#: Runs per throughput measurement: single transfers, five transfers.
RUNS = {1: 40, 5: 10}
#: No-op tasks of the overhead measurements: one at a time, and all at once.
LATENCY_TASKS = 50
BATCH_TASKS = 1000


def _task(preset: str, cycles: int) -> dict:
    spec = parse_spec({"base": {"preset": preset, "cycles": cycles}}, source="bench")
    return generate_cases(spec)[0].to_task()


def _throughput(client, task: dict, runs: int) -> float:
    """Runs per minute of ``runs`` copies of a task submitted at once."""
    started = time.perf_counter()
    futures = [client.submit(run_case, task, pure=False) for _ in range(runs)]
    rows = client.gather(futures)
    elapsed = time.perf_counter() - started
    failed = [r["error"] for r in rows if r["error"]]
    if failed:
        raise RuntimeError(f"benchmark run failed: {failed[0]}")
    return 60.0 * runs / elapsed


def _overheads(client) -> tuple[float, float]:
    """(round trip of one no-op task, time per no-op task submitted in a batch), ms."""
    client.submit(_noop, -1, pure=False).result()
    started = time.perf_counter()
    for i in range(LATENCY_TASKS):
        client.submit(_noop, i, pure=False).result()
    latency = (time.perf_counter() - started) / LATENCY_TASKS
    started = time.perf_counter()
    client.gather(client.map(_noop, range(BATCH_TASKS), pure=False))
    batch = (time.perf_counter() - started) / BATCH_TASKS
    return 1e3 * latency, 1e3 * batch


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--preset", default="tuned", help="preset of the runs (default tuned)")
    parser.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    args = parser.parse_args(argv)
    counts = [int(w) for w in args.workers.split(",")]
    logging.getLogger("distributed").setLevel(logging.ERROR)  # no INFO lines at shutdown
    tasks = {cycles: _task(args.preset, cycles) for cycles in RUNS}
    samples: dict[tuple[int, int], list[float]] = {(w, c): [] for w in counts for c in RUNS}
    overheads: dict[int, list[tuple[float, float]]] = {w: [] for w in counts}
    # All clusters up and warm at once, and their measurements interleaved: a load that
    # drifts on a shared machine then biases no worker count more than the other.
    clusters = {}
    try:
        for workers in counts:
            clusters[workers] = open_client(workers)
            for task in tasks.values():  # every worker: imports, FMU, planning
                clusters[workers][0].run(run_case, task)
        for _ in range(args.repeats):
            for cycles, task in tasks.items():
                for workers in counts:
                    client = clusters[workers][0]
                    samples[(workers, cycles)].append(_throughput(client, task, RUNS[cycles]))
            for workers in counts:
                overheads[workers].append(_overheads(clusters[workers][0]))
    finally:
        for client, cluster in clusters.values():
            client.close()
            if cluster is not None:
                cluster.close()
    rates = {key: statistics.median(values) for key, values in samples.items()}
    for (workers, cycles), rate in rates.items():
        print(
            f"{workers} worker(s), {cycles} transfer(s) per run ({args.preset}): {rate:.0f} "
            f"runs/min (median of {args.repeats}; {RUNS[cycles]} runs each)"
        )
    for workers, values in overheads.items():
        print(
            f"{workers} worker(s), no-op task: round trip "
            f"{statistics.median(o[0] for o in values):.2f} ms one at a time, "
            f"{statistics.median(o[1] for o in values):.3f} ms per task in a batch of "
            f"{BATCH_TASKS}"
        )
    if 1 in counts:
        for other in (c for c in counts if c != 1):
            for cycles in RUNS:
                ratio = rates[(other, cycles)] / rates[(1, cycles)]
                print(f"speed-up {other} workers / 1 worker, {cycles} transfer(s): {ratio:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
