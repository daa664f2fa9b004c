"""Benchmark of the ``grasp_window`` controller: latency per sample and real-time factor.

Reports, over ``--repeats`` runs through the FMU of each case: the controller's latency per
sample (p50, p99, p99.9 and max over the samples of a run), the samples over the 2 ms deadline
(:data:`brachiation_cosim.cosim.DEADLINE_S`), the real-time factor of the closed loop
(simulated time / wall time of ``run_closed_loop``) and the offline planning time; each as
min / median / max over the repeats, so that the machine's noise shows. Cases: the nominal
plant at 2 l; a plant off its model (m2 x1.1, friction x3) with measurement noise (1e-3 rad,
1e-2 rad/s) at 2 l; m2 x1.1 with that noise at 1.8 l (a bent grasp from the two-rung start);
five transfers at 1.8 l; ten at 1.8 l and at 1.6 l (the runs of the 2 ms deadline's aim;
several transfers at 2 l are not possible yet); the nominal 2 l transfer with each torque
applied when the controller has computed it (``actuation_delay = "measured"``); and a
random plant whose first swing at 1.8 l misses, so that the samples around its second
attempt are timed too.

Usage::

    python benchmarks/bench_grasp_window.py [--repeats 5] [--paced] [--replan-worker loop|process]

``--paced`` runs each loop at real time, as on a robot: before each sample the loop sleeps
until that sample's instant (through the master's ``catch_up``, so not in the computing
time), and every sample then follows ~9 ms of idle time. Without it the co-simulation's
samples follow one another at once, and their times are those of a warm processor.

``--replan-worker`` says where a new attempt's swing is planned (``[grasp_window]
replan_worker``): in a planner process beside the loop (the default) or in the loop itself.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from brachiation_cosim import cosim, model
from brachiation_cosim.controllers.grasp_window import (
    GraspWindowController,
    GraspWindowSettings,
)
from brachiation_cosim.results import latency_quantiles_ms

_OFF_MODEL = {"m2": 2.2, "fv1": 0.03, "fv2": 0.03, "fv3": 0.03}
#: A random plant of the Monte Carlo whose first swing at 1.8 l misses and whose second
#: attempt grasps (tests/test_grasp_window.py), with its noise seed.
_MISS_THEN_GRASP = {"fv1": 0.0165, "fv2": 0.0165, "fv3": 0.0165, "l": 0.5045, "m1": 1.038,
                    "m2": 1.985, "m3": 0.975}
#: name -> (spacing as a multiple of l, plant parameters, angle noise, rate noise, transfers,
#: actuation delay, noise seed, simulated time per transfer in s)
CASES = {
    "nominal, 2 l": (2.0, {}, 0.0, 0.0, 1, "none", 1, 1.2),
    "m2 x1.1, friction x3, noise, 2 l": (2.0, _OFF_MODEL, 1e-3, 1e-2, 1, "none", 1, 1.2),
    "m2 x1.1, noise, 1.8 l": (1.8, {"m2": 2.2}, 1e-3, 1e-2, 1, "none", 1, 6.5),
    "nominal, five transfers, 1.8 l": (1.8, {}, 0.0, 0.0, 5, "none", 1, 1.2),
    "nominal, ten transfers, 1.8 l": (1.8, {}, 0.0, 0.0, 10, "none", 1, 1.2),
    "nominal, ten transfers, 1.6 l": (1.6, {}, 0.0, 0.0, 10, "none", 1, 1.2),
    "nominal, 2 l, torque applied when computed": (2.0, {}, 0.0, 0.0, 1, "measured", 1, 1.2),
    "a miss and a second attempt, noise, 1.8 l": (
        1.8, _MISS_THEN_GRASP, 1e-3, 1e-2, 1, "none", 1573832104, 3.0
    ),
}


class _PacedLoop:
    """A controller in a loop paced at real time: before each sample, after the controller's
    own ``catch_up``, the loop sleeps until the sample's instant (the run's first sample plus
    k sample times of wall time); everything else is the controller's."""

    def __init__(self, controller: GraspWindowController) -> None:
        self._controller = controller
        self._origin: float | None = None

    def __getattr__(self, name: str):  # noqa: ANN204 - whatever the controller has
        return getattr(self._controller, name)

    def reset(self, measurement) -> None:  # noqa: ANN001 - a Measurement
        self._controller.reset(measurement)
        self._origin = None

    def compute(self, measurement) -> float:  # noqa: ANN001 - a Measurement
        return self._controller.compute(measurement)

    def catch_up(self, measurement) -> None:  # noqa: ANN001 - a Measurement
        self._controller.catch_up(measurement)
        now = time.perf_counter()
        if self._origin is None:
            self._origin = now - measurement.time
        pause = self._origin + measurement.time - now
        if pause > 0.0:
            time.sleep(pause)


def _run(
    plant: cosim.FMUPlant, spacing: float, parameters: dict, angle_noise: float,
    rate_noise: float, transfers: int = 1, delay: str = "none", seed: int = 1,
    transfer_time: float = 1.2, replan_worker: str = GraspWindowSettings.replan_worker,
    paced: bool = False,
):
    nominal = model.RobotParameters()
    target = spacing * nominal.l
    start = model.rungs_start_state(target, nominal)
    started = time.perf_counter()
    controller = GraspWindowController(
        nominal, GraspWindowSettings(replan_worker=replan_worker), target_dx=target,
        start_state=start, transfers=transfers,
        actuation_delay=delay,
    )
    planning = time.perf_counter() - started
    result = cosim.run_closed_loop(
        _PacedLoop(controller) if paced else controller, plant=plant,
        stop_time=transfer_time * transfers + 0.1, grip=True,
        plant_parameters=parameters,
        start_state=start, target_dx=target,
        measurement_noise_std=angle_noise, measurement_noise_rate_std=rate_noise, seed=seed,
        stop_on_grasps=transfers, actuation_delay=delay,
    )
    latency = latency_quantiles_ms(result.controller_time_s)
    return {
        **{f"{name}_ms": value for name, value in latency.items()},
        "over_deadline": int(np.count_nonzero(result.controller_time_s > cosim.DEADLINE_S)),
        "samples": int(result.time.size),
        "rtf": result.final_time / result.wall_time_s,
        "planning_s": planning,
        "grasped": len(result.grasps) == transfers,
    }


def _spread(runs: list[dict], key: str, digits: int) -> str:
    values = [r[key] for r in runs]
    return (f"{min(values):.{digits}f} / {statistics.median(values):.{digits}f} / "
            f"{max(values):.{digits}f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--paced", action="store_true",
                        help="each sample at its real-time instant, the loop idle between")
    parser.add_argument("--replan-worker", choices=("process", "loop"),
                        default=GraspWindowSettings.replan_worker)
    args = parser.parse_args(argv)
    worker = args.replan_worker
    with cosim.FMUPlant() as plant:
        # warm-up: imports, kernels, FMU (and the planner process)
        _run(plant, 2.0, {}, 0.0, 0.0, replan_worker=worker)
        pacing = ", paced at real time" if args.paced else ""
        print(f"grasp_window (new attempts planned in the {worker}{pacing}): min / median / "
              "max over the repeats")
        for name, case in CASES.items():
            runs = [_run(plant, *case, replan_worker=worker, paced=args.paced)
                    for _ in range(args.repeats)]
            print(
                f"grasp_window, {name}: per sample p50 {_spread(runs, 'p50_ms', 3)} ms, "
                f"p99 {_spread(runs, 'p99_ms', 3)} ms, p99.9 {_spread(runs, 'p99.9_ms', 3)} ms, "
                f"max {_spread(runs, 'max_ms', 2)} ms; over {1e3 * cosim.DEADLINE_S:g} ms "
                f"{_spread(runs, 'over_deadline', 0)} of {runs[0]['samples']} samples; "
                f"real-time factor {_spread(runs, 'rtf', 1)}; offline planning "
                f"{_spread(runs, 'planning_s', 2)} s; grasped in "
                f"{sum(r['grasped'] for r in runs)}/{len(runs)}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
