"""Benchmark of the ``tuned`` controller: time per sample and real-time factor.

Reports, over ``--repeats`` closed-loop runs through the FMU (median of the per-run values):

* the controller's time per sample (median, p95, max over all samples of a run; the samples
  of a grasp include the re-planning and are reported separately);
* the real-time factor of the closed loop (simulated time / wall time of
  ``run_closed_loop``), for a single transfer and for ``--cycles`` transfers;
* the offline planning time (first construction, uncached).

The compiled kernels (:mod:`brachiation_cosim.native`) are used when available;
``--numpy`` switches them off, to measure the numpy code instead.

Usage::

    python benchmarks/bench_tuned.py [--repeats 5] [--cycles 5] [--numpy]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from brachiation_cosim import cosim, model, native
from brachiation_cosim.controllers import tuned
from brachiation_cosim.controllers.tuned import TunedController, TunedSettings


def _run(plant: cosim.FMUPlant, cycles: int) -> dict[str, float]:
    params = model.RobotParameters()
    controller = TunedController(params, TunedSettings(), target_dx=2 * params.l, cycles=cycles)
    result = cosim.run_closed_loop(
        controller, plant=plant, stop_time=1.3 * cycles + 0.7, grip=True,
        target_dx=2 * params.l, stop_on_grasps=cycles,
    )
    times = np.asarray(result.controller_time_s)
    grasp_rows = np.flatnonzero(np.diff(result.grasp_count) > 0) + 1
    regular = np.delete(times, grasp_rows)
    simulated = result.final_time
    return {
        "median_ms": float(np.median(regular) * 1e3),
        "p95_ms": float(np.percentile(regular, 95) * 1e3),
        "max_ms": float(np.max(regular) * 1e3),
        "grasp_sample_max_ms": float(np.max(times[grasp_rows]) * 1e3) if grasp_rows.size else 0,
        "rtf": simulated / result.wall_time_s,
        "grasps": len(result.grasps),
        "simulated_s": simulated,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cycles", type=int, default=5)
    parser.add_argument("--numpy", action="store_true", help="without the C kernels")
    args = parser.parse_args(argv)
    if args.numpy:
        os.environ[native.DISABLE_VARIABLE] = "0"
    print(f"C kernels: {'on' if native.enabled() else 'off'}"
          + ("" if native.available() else f" ({native.unavailable_reason()})"))

    tuned._gait.cache_clear()
    params = model.RobotParameters()
    tic = time.perf_counter()
    TunedController(params, TunedSettings(), target_dx=2 * params.l, cycles=1)
    plan_1 = time.perf_counter() - tic
    tic = time.perf_counter()
    TunedController(params, TunedSettings(), target_dx=2 * params.l, cycles=args.cycles)
    plan_k = time.perf_counter() - tic
    print(f"offline planning: 1 swing {plan_1:.2f} s, {args.cycles} swings {plan_k:.2f} s "
          f"(uncached, once per parameter set)")

    plant = cosim.FMUPlant(None)
    try:
        for cycles in (1, args.cycles):
            runs = [_run(plant, cycles) for _ in range(args.repeats)]
            med = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
            print(
                f"{cycles} transfer(s), horizon {TunedSettings().horizon}: controller per sample "
                f"median {med['median_ms']:.3f} ms, p95 {med['p95_ms']:.3f} ms, max "
                f"{med['max_ms']:.3f} ms; grasp samples (re-planning) max "
                f"{med['grasp_sample_max_ms']:.0f} ms; real-time factor {med['rtf']:.1f} "
                f"({med['simulated_s']:.2f} s simulated, {med['grasps']:.0f} grasps; medians of "
                f"{args.repeats} runs)"
            )
    finally:
        plant.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
