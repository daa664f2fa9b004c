"""Benchmark of the paper preset: controller time per sample and whole-run wall time.

Each repeat runs the paper preset's closed loop (3 s, 300 samples) through the public API.
Reported, as medians over the repeats:

* controller time per sample (``PaperLMPC.compute``: linearization, QP build, ProxSuite
  solve), median and p95 within each run;
* the closed loop's wall time with an FMU already instantiated (``run_closed_loop`` on an open
  :class:`~brachiation_cosim.cosim.FMUPlant`);
* the whole run's wall time including FMU extraction and instantiation (a fresh plant).

Run: ``python benchmarks/bench_paper.py [--repeats N] [--json FILE]`` or
``brachiation-cosim bench paper``. Aims: median <= 0.2 ms per sample, whole run < 1 s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:  # run from a source checkout without installing
    sys.path.insert(0, str(REPO))

from brachiation_cosim.config import resolve_config  # noqa: E402
from brachiation_cosim.cosim import FMUPlant, run_closed_loop  # noqa: E402


def _one_run(config, plant=None, fmu_path=None):
    controller = config.build_controller()
    start = time.perf_counter()
    result = run_closed_loop(
        controller,
        plant=plant,
        fmu_path=fmu_path,
        stop_time=config.stop_time,
        plant_parameters=config.plant,
        start_state=config.initial_state,
    )
    wall = time.perf_counter() - start
    step_ms = 1e3 * result.controller_time_s
    return wall, float(np.median(step_ms)), float(np.percentile(step_ms, 95)), result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="runs per measurement (>= 1)")
    parser.add_argument("--fmu", type=Path, default=None, help="plant FMU (default: built-in)")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    from brachiation_cosim.fmu import default_fmu_path

    fmu_path = args.fmu or default_fmu_path()
    config = resolve_config(preset="paper")

    loop_walls, medians, p95s = [], [], []
    with FMUPlant(fmu_path) as plant:
        _one_run(config, plant=plant)  # warm-up: imports, first ProxSuite init, caches
        for _ in range(args.repeats):
            wall, median, p95, result = _one_run(config, plant=plant)
            loop_walls.append(wall)
            medians.append(median)
            p95s.append(p95)
    full_walls = [_one_run(config, fmu_path=fmu_path)[0] for _ in range(args.repeats)]

    numbers = {
        "samples_per_run": int(result.time.size),
        "repeats": args.repeats,
        "controller_ms_per_sample_median": statistics.median(medians),
        "controller_ms_per_sample_p95": statistics.median(p95s),
        "closed_loop_wall_s_median": statistics.median(loop_walls),
        "whole_run_wall_s_median": statistics.median(full_walls),
        "real_time_factor": config.stop_time / statistics.median(full_walls),
        "aim_controller_ms_median": 0.2,
        "aim_whole_run_wall_s": 1.0,
    }
    print(f"paper preset: {numbers['samples_per_run']} samples, {args.repeats} repeats (medians)")
    print(
        f"  controller per sample : median {numbers['controller_ms_per_sample_median']:.3f} ms,"
        f" p95 {numbers['controller_ms_per_sample_p95']:.3f} ms   (aim <= 0.2 ms median)"
    )
    print(f"  closed loop, FMU open : {numbers['closed_loop_wall_s_median']:.3f} s wall")
    print(
        f"  whole run incl. FMU   : {numbers['whole_run_wall_s_median']:.3f} s wall"
        f"   (aim < 1 s; real-time factor {numbers['real_time_factor']:.1f})"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(numbers, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
