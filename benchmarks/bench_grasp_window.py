"""Benchmark of the ``grasp_window`` controller: time per sample and real-time factor.

Reports, over ``--repeats`` single transfers through the FMU (medians of the per-run
values): the controller's time per sample (median, p95 and max over the samples of a run),
the real-time factor of the closed loop (simulated time / wall time of ``run_closed_loop``)
and the offline planning time. Three cases: the nominal plant at 2 l, a plant off its model
(m2 x1.1, friction x3) with measurement noise (1e-3 rad, 1e-2 rad/s) at 2 l, m2 x1.1 with that
noise at 1.8 l (a bent grasp from the two-rung start), and five transfers at 1.8 l.

Usage::

    python benchmarks/bench_grasp_window.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from brachiation_cosim import cosim, model
from brachiation_cosim.controllers.grasp_window import GraspWindowController

_OFF_MODEL = {"m2": 2.2, "fv1": 0.03, "fv2": 0.03, "fv3": 0.03}
#: name -> (spacing as a multiple of l, plant parameters, angle noise, rate noise, transfers)
CASES = {
    "nominal, 2 l": (2.0, {}, 0.0, 0.0, 1),
    "m2 x1.1, friction x3, noise, 2 l": (2.0, _OFF_MODEL, 1e-3, 1e-2, 1),
    "m2 x1.1, noise, 1.8 l": (1.8, {"m2": 2.2}, 1e-3, 1e-2, 1),
    "nominal, five transfers, 1.8 l": (1.8, {}, 0.0, 0.0, 5),
}


def _run(
    plant: cosim.FMUPlant, spacing: float, parameters: dict, angle_noise: float,
    rate_noise: float, transfers: int = 1,
):
    nominal = model.RobotParameters()
    target = spacing * nominal.l
    start = model.rungs_start_state(target, nominal)
    started = time.perf_counter()
    controller = GraspWindowController(
        nominal, target_dx=target, start_state=start, transfers=transfers
    )
    planning = time.perf_counter() - started
    result = cosim.run_closed_loop(
        controller, plant=plant, stop_time=1.2 * transfers + 0.1, grip=True,
        plant_parameters=parameters,
        start_state=start, target_dx=target,
        measurement_noise_std=angle_noise, measurement_noise_rate_std=rate_noise, seed=1,
        stop_on_grasps=transfers,
    )
    times = np.asarray(result.controller_time_s) * 1e3
    return {
        "median_ms": float(np.median(times)),
        "p95_ms": float(np.percentile(times, 95)),
        "max_ms": float(np.max(times)),
        "rtf": result.final_time / result.wall_time_s,
        "planning_s": planning,
        "grasped": len(result.grasps) == transfers,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    with cosim.FMUPlant() as plant:
        _run(plant, 2.0, {}, 0.0, 0.0)  # warm-up: imports, kernels, FMU
        for name, case in CASES.items():
            runs = [_run(plant, *case) for _ in range(args.repeats)]
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0] if k != "grasped"}
            print(
                f"grasp_window, {name}: per sample median {med['median_ms']:.3f} ms, "
                f"p95 {med['p95_ms']:.3f} ms, max {med['max_ms']:.2f} ms; real-time factor "
                f"{med['rtf']:.1f}; offline planning {med['planning_s']:.2f} s; grasped in "
                f"{sum(r['grasped'] for r in runs)}/{len(runs)} (medians of {args.repeats})"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
