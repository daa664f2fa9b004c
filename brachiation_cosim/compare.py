"""``brachiation-cosim compare``: linear against nonlinear MPC, side by side.

Runs the paper's linear MPC (``paper_lmpc``), the nonlinear MPC solved by IPOPT (``nmpc``)
and its real-time iteration on ProxSuite (``nmpc_rti``), all with the paper's cost, and the
project's ``grasp_window`` controller (one Gauss-Newton step a sample) with its counterpart
that solves the same per-sample problem by IPOPT (``grasp_window_nmpc``), through
:func:`run_closed_loop` against the plant FMU, on the same tasks (:data:`TASKS`: ``paper``,
``transfer``, ``five``, ``robust``; each names the kinds it compares), and writes
``compare.md``, ``compare.html`` (self-contained: the figures are embedded) and
``compare.json`` (every number of the two, with units in the key names), plus the figures
as PNG files. A task may hold several runs per controller (``five``: 2 l and 1.8 l;
``robust``: six random plants): its table gives the successes and pools the samples, and a
second table each run's grasps.

Timing: every controller is built once per task and run (its build time is reported apart),
then the runs repeat ``--repeats`` times with the controllers alternating (the order rotated
by one each round), all in this process on one plant, so that a load that comes and goes on a
shared machine falls on all of them alike. The time per sample is the master's measurement
of ``compute()`` (``controller_time_s``); per run its median, p95 and max are taken, and the
table reports the median of each over the repeats. The grasp-window NMPC's online problems of
the first round are also solved again by the grasp window's Gauss-Newton step
(:func:`~brachiation_cosim.controllers.grasp_window_nmpc.replay_gauss_newton`): the two
steps on the very same problems, timed alike, and the cost of each answer. The horizon sweep
times the paper-cost kinds on the paper's task, shortened to ``--sweep-time``, for each
horizon of ``--horizons``.
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import html
import io
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import progress
from .config import RunConfig, controller_settings_class, resolve_config, with_overrides
from .controllers.grasp_window_settings import PRESETS as GRASP_WINDOW_PRESETS
from .errors import ConfigError

__all__ = [
    "CONTROLLERS",
    "DEFAULT_HORIZONS",
    "TASKS",
    "CompareTask",
    "command",
    "configure_parser",
    "run_comparison",
]

#: The compared controller kinds, with the label of the tables and figures.
CONTROLLERS: dict[str, str] = {
    "paper_lmpc": "LMPC (paper, ProxSuite)",
    "nmpc": "NMPC (IPOPT)",
    "nmpc_rti": "NMPC (RTI, ProxSuite)",
    "grasp_window": "grasp window (one Gauss-Newton step, ProxSuite)",
    "grasp_window_nmpc": "grasp window NMPC (IPOPT)",
}
#: The kinds with the paper's cost (a fixed horizon N, the ``horizon`` key of their table).
PAPER_COST = ("paper_lmpc", "nmpc", "nmpc_rti")
#: The grasp-window controller and its IPOPT counterpart on the same per-sample problem.
GRASP_WINDOW = ("grasp_window", "grasp_window_nmpc")
#: Horizons of the time-per-sample sweep, samples.
DEFAULT_HORIZONS = (2, 5, 10, 20, 30, 45, 60)
#: Seed and size of the ``robust`` task's random plants.
ROBUST_SEED = 2026
ROBUST_PLANTS = 6


@dataclass(frozen=True)
class CompareTask:
    """One task of the comparison.

    Attributes
    ----------
    name : str
        Its name on the command line.
    description : str
        One line for the report.
    run_keys : dict
        The run configuration's top-level keys (a document of :mod:`brachiation_cosim.config`,
        without the controller).
    horizon : int
        N of the kinds with the paper's cost, samples (the grasp-window kinds plan to the
        grasp: their horizon is the remaining swing).
    controller_tables : dict
        Extra keys of each kind's table (beside ``horizon``), by kind.
    energy_reference : bool
        Also solve the plant's minimum-energy transfer for the same grasp criterion
        (:func:`brachiation_cosim.analysis.energy_reference.reference_metrics`) and report it
        beside the controllers' energies (a task with a grasp).
    controllers : tuple of str
        The kinds compared on this task (those of ``--controllers`` among them run).
    variants : tuple of (label, run keys), or a function returning them
        Several runs per controller, each with these keys over ``run_keys`` (none: one run).
    """

    name: str
    description: str
    run_keys: dict[str, Any]
    horizon: int
    controller_tables: dict[str, dict[str, Any]] = field(default_factory=dict)
    energy_reference: bool = False
    controllers: tuple[str, ...] = PAPER_COST
    variants: tuple[tuple[str, dict[str, Any]], ...] | Callable[
        [], tuple[tuple[str, dict[str, Any]], ...]
    ] = ()

    def variant_list(self) -> tuple[tuple[str, dict[str, Any]], ...]:
        """The labelled run keys of each run per controller (one unlabelled run if none)."""
        variants = self.variants() if callable(self.variants) else self.variants
        return variants or (("", {}),)


def robust_plants(
    seed: int = ROBUST_SEED, count: int = ROBUST_PLANTS
) -> tuple[tuple[str, dict[str, Any]], ...]:
    """The ``robust`` task's plants: drawn as the campaigns draw them at 2 l.

    Each mass x U(0.9, 1.1), the friction of all joints x U(0, 3) (one factor), the length x
    U(1, 1.05), by :func:`brachiation_cosim.campaign.spec.generate_cases` with the campaign
    seed ``seed``: the first ``count`` plants of the "2 l" group of
    ``campaigns/robustness.toml`` (without its noise).
    """
    from .campaign.spec import generate_cases, parse_spec

    factor = {"factor": "uniform", "low": 0.9, "high": 1.1}
    spec = parse_spec({
        "campaign": {"name": "robust", "samples": int(count), "seed": int(seed)},
        "base": {"preset": "grasp_window", "target_dx": 1.0, "cycles": 1},
        "vary": {
            "plant.m1": factor, "plant.m2": factor, "plant.m3": factor,
            "friction": {"factor": "uniform", "low": 0.0, "high": 3.0,
                         "applies_to": ["plant.fv1", "plant.fv2", "plant.fv3"]},
            "plant.l": {"factor": "uniform", "low": 1.0, "high": 1.05},
        },
    })
    return tuple(
        (f"plant {case.sample + 1}", {"plant": case.document["plant"]})
        for case in generate_cases(spec)
    )


#: The run keys of a transfer with grip from the two-rung pose (the paper's preset below).
_TRANSFER = {"preset": "paper", "start_state": "rungs", "grip": True}
#: A transfer's stop time, s: the grasp window preset's, room for its four attempts (the
#: swing, its grasp window and three swings back and forth).
_TRANSFER_STOP_TIME = float(GRASP_WINDOW_PRESETS["grasp_window"]["stop_time"])
#: The grasp-window NMPC keeps its problems for the replay by the Gauss-Newton step.
_RECORD = {"grasp_window_nmpc": {"record_problems": True}}

#: The tasks by name.
TASKS: dict[str, CompareTask] = {
    "paper": CompareTask(
        "paper",
        "the paper's setting: from (-pi, 0, 0) at rest, target 2 l ahead, 3 s, no grip, "
        "N = 2, Q = diag(5, 150), R = 1",
        {"preset": "paper"},
        horizon=2,
    ),
    "transfer": CompareTask(
        "transfer",
        "one transfer at 2 l and at 1.8 l with grip (7.5 s at most, the grasp window's four "
        "attempts; stops at the grasp), "
        "the paper's cost at N = 30 (0.3 s ahead); the grasp window plans to the grasp "
        "(0.9 s)",
        {**_TRANSFER, "stop_time": _TRANSFER_STOP_TIME, "cycles": 1},
        horizon=30,
        energy_reference=True,
        controllers=PAPER_COST + GRASP_WINDOW,
        controller_tables=_RECORD,
        variants=(("2 l", {"target_dx": 1.0}), ("1.8 l", {"target_dx": 0.9})),
    ),
    "five": CompareTask(
        "five",
        "five transfers in a row at 2 l and at 1.8 l (22.5 s at most, a run ends at its "
        "first failed grasp), nominal plant; the NMPCs with the paper's cost at the grasp "
        "window's horizon, N = 90 (0.9 s, the planned swing); not the LMPC, whose QPs at "
        "N = 90 take up to minutes a sample",
        {**_TRANSFER, "stop_time": 22.5, "cycles": 5, "stop_on_failure": True},
        horizon=90,
        controllers=("nmpc", "nmpc_rti", *GRASP_WINDOW),
        controller_tables=_RECORD,
        variants=(("2 l", {"target_dx": 1.0}), ("1.8 l", {"target_dx": 0.9})),
    ),
    "robust": CompareTask(
        "robust",
        f"one transfer at 2 l on {ROBUST_PLANTS} random plants (masses x U(0.9, 1.1), "
        f"friction x U(0, 3), length x U(1, 1.05), campaign seed {ROBUST_SEED}, no noise; "
        f"{_TRANSFER_STOP_TIME:g} s at most), the paper's cost at N = 30",
        {**_TRANSFER, "stop_time": _TRANSFER_STOP_TIME, "cycles": 1, "target_dx": 1.0},
        horizon=30,
        controllers=PAPER_COST + GRASP_WINDOW,
        controller_tables=_RECORD,
        variants=robust_plants,
    ),
}


# --------------------------------------------------------------------------- measuring


class _Counting:
    """A controller as it is, plus the solver iterations of each sample (read after each
    ``compute``: NLP iterations, ProxSuite iterations)."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.nlp_iterations: list[int] = []
        self.qp_iterations: list[int] = []

    def __getattr__(self, name: str) -> Any:  # sample_time, stats, target_dx, ...
        return getattr(self._inner, name)

    def reset(self, measurement: Any) -> None:
        self.nlp_iterations, self.qp_iterations = [], []
        self._inner.reset(measurement)

    def compute(self, measurement: Any) -> float:
        u = self._inner.compute(measurement)
        solution = getattr(self._inner, "last_solution", None)
        if solution is not None:
            qp = getattr(solution, "qp_iterations", None)
            if qp is None:  # the LMPC's LTVMPCSolution: ProxSuite's iterations only
                self.qp_iterations.append(int(solution.iterations))
            else:
                self.nlp_iterations.append(int(solution.iterations))
                self.qp_iterations.append(int(qp))
        return u


#: A run of the comparison: the controller kind and the index of the task's variant.
_Key = tuple[str, int]


def _config(
    task: CompareTask,
    kind: str,
    horizon: int,
    stop_time: float | None,
    variant_keys: dict[str, Any] | None = None,
) -> RunConfig:
    """The run configuration of ``kind`` on ``task`` (its variant's keys over the task's);
    ``horizon`` goes to the kinds whose table has that key."""
    table = dict(task.controller_tables.get(kind, {}))
    if "horizon" in {f.name for f in dataclasses.fields(controller_settings_class(kind))}:
        table = {"horizon": horizon, **table}
    config = resolve_config(
        {**task.run_keys, **(variant_keys or {}), "controller": kind, kind: table}
    )
    if stop_time is not None:
        config = with_overrides(config, stop_time=float(stop_time))
    return config


def _horizon(config: RunConfig) -> int:
    """N of a fixed-horizon kind, or the grasp window's horizon at the release (the planned
    swing, which shrinks to the grasp), samples."""
    settings = config.settings
    horizon = getattr(settings, "horizon", None)
    return int(horizon if horizon is not None else settings.swing_samples)


def _time_stats(values_s: NDArray) -> dict[str, float]:
    ms = 1e3 * np.asarray(values_s, dtype=float)
    return {
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(np.max(ms)),
    }


def _counts(values: Sequence[int]) -> dict[str, float] | None:
    if not len(values):
        return None
    array = np.asarray(values, dtype=float)
    return {"median": float(np.median(array)), "max": float(np.max(array)),
            "mean": float(np.mean(array))}


def _alternating_runs(
    configs: dict[_Key, RunConfig], repeats: int, plant: Any, label: str
) -> dict[_Key, dict[str, Any]]:
    """Each controller built once, then ``repeats`` rounds of runs, the order rotated.

    In the first round, a controller that keeps its problems (the grasp-window NMPC's
    ``records``) has them replayed by the Gauss-Newton step after its run
    (:func:`~brachiation_cosim.controllers.grasp_window_nmpc.replay_gauss_newton`).
    """
    from .controllers.grasp_window_nmpc import replay_gauss_newton
    from .results import compute_metrics
    from .run import closed_loop

    keys = list(configs)
    controllers: dict[_Key, _Counting] = {}
    built: dict[_Key, float] = {}
    for key in keys:
        start = time.perf_counter()
        controllers[key] = _Counting(configs[key].build_controller())
        built[key] = time.perf_counter() - start
    runs: dict[_Key, list[dict[str, Any]]] = {key: [] for key in keys}
    for round_index in range(repeats):
        shift = round_index % len(keys)
        for key in keys[shift:] + keys[:shift]:
            config, controller = configs[key], controllers[key]
            with progress.reporting(quiet=True):
                result = closed_loop(config, controller, plant)
            metrics = compute_metrics(
                result,
                success_distance_m=config.success_distance_m,
                success_speed_m_s=config.success_speed_m_s,
                cycles=config.cycles,
                deadline_s=config.deadline_s,
            )
            records = getattr(controller, "records", None)
            planning = getattr(controller, "planning_summary", None)
            planning = planning() if planning is not None else {}
            runs[key].append({
                "attempts": planning.get("attempts"),
                "stopped_reason": planning.get("stopped_reason"),
                "nlp_builds_in_loop": getattr(controller, "nlp_builds_in_loop", None),
                "result": result,
                "metrics": metrics,
                "times": _time_stats(result.controller_time_s),
                "nlp_iterations": list(controller.nlp_iterations),
                "qp_iterations": list(controller.qp_iterations),
                "relaxed_state_bounds": int(getattr(controller, "relaxed_state_bounds", 0)),
                "replay": replay_gauss_newton(records) if records and round_index == 0
                else None,
            })
            progress.note(
                f"{label}: {key[0]} run {key[1] + 1} round {round_index + 1}/{repeats}, "
                f"{runs[key][-1]['times']['median_ms']:.3f} ms per sample (median)"
            )
    return {
        key: {
            "build_time_s": built[key],
            # the grasp-window NMPC's NLPs, part of its build time
            "nlp_build_time_s": getattr(controllers[key], "nlp_build_time_s", None),
            "runs": runs[key],
        }
        for key in keys
    }


def _run_entry(label: str, run: dict[str, Any]) -> dict[str, Any]:
    """The outcome of one run (metrics.json's numbers the tables show)."""
    metrics = run["metrics"]
    return {
        "variant": label,
        "success": bool(metrics["success"]),
        "min_target_distance_m": metrics["min_target_distance_m"],
        "time_of_min_distance_s": metrics["time_of_min_distance_s"],
        "gripper_speed_at_min_m_s": metrics["gripper_speed_at_min_m_s"],
        "grasps": [
            {"distance_m": g["target_distance_m"], "speed_m_s": g["gripper_speed_m_s"],
             "time_s": g["time_s"], "success": g["success"]}
            for g in metrics["grasps"]
        ],
        "energy_input_J": metrics["energy_input_J"],
        "max_abs_u_Nm": metrics["max_abs_u_Nm"],
        "joint_violations": metrics["joint_violations"],
        "torque_violations": metrics["torque_violations"],
        "solver_failures": metrics["qp_failures"],
        "relaxed_state_bounds": run["relaxed_state_bounds"],
        "samples": metrics["samples"],
        "deadline_misses": metrics["deadline_misses"],
        "time_per_sample": run["times"],
        "attempts": run["attempts"],
        "stopped_reason": run["stopped_reason"],
        "nlp_builds_in_loop": run["nlp_builds_in_loop"],
    }


def _replay_summary(replays: list[dict[str, NDArray]]) -> dict[str, Any] | None:
    """The Gauss-Newton step against IPOPT on the same problems (the first round's runs)."""
    replays = [r for r in replays if r is not None and r["ipopt_s"].size]
    if not replays:
        return None
    merged = {key: np.concatenate([r[key] for r in replays]) for key in replays[0]}
    gauss_newton, ipopt = merged["gauss_newton_s"], merged["ipopt_s"]
    gn_cost, ipopt_cost = merged["gauss_newton_cost"], merged["ipopt_cost"]
    excess = (gn_cost - ipopt_cost) / np.maximum(np.abs(ipopt_cost), 1e-300)
    return {
        "samples": int(ipopt.size),
        "gauss_newton_step": _time_stats(gauss_newton),
        "ipopt_step": _time_stats(ipopt),
        "ratio_of_medians": float(np.median(ipopt) / np.median(gauss_newton)),
        "median_ratio_per_sample": float(np.median(ipopt / gauss_newton)),
        "samples_ipopt_cost_lower": int(np.sum(ipopt_cost < gn_cost)),
        "gauss_newton_cost_above_ipopt_relative": {
            "median": float(np.median(excess)), "max": float(np.max(excess)),
            "min": float(np.min(excess)),
        },
        "qp_iterations": _counts(merged["qp_iterations"]),
    }


def _summary(
    kind: str, measured: list[dict[str, Any]], configs: list[RunConfig], labels: list[str]
) -> dict[str, Any]:
    """The task table's entry of one controller over the task's variants: each variant's
    outcome in its first round; the times per sample over all the variants' samples of a
    round (median, p95, max), then the median over the rounds."""
    rounds = len(measured[0]["runs"])
    pooled = [
        _time_stats(np.concatenate([m["runs"][r]["result"].controller_time_s for m in measured]))
        for r in range(rounds)
    ]
    times = {
        name: float(np.median([stats[name] for stats in pooled]))
        for name in ("median_ms", "p95_ms", "max_ms")
    }
    variants = [_run_entry(label, m["runs"][0]) for label, m in zip(labels, measured, strict=True)]
    entry: dict[str, Any] = {
        "label": CONTROLLERS.get(kind, kind),
        "horizon": _horizon(configs[0]),
        "shrinking_horizon": kind in GRASP_WINDOW,
    }
    if len(variants) == 1:
        entry.update({k: v for k, v in variants[0].items() if k != "variant"})
    else:
        entry.update({
            "success": all(v["success"] for v in variants),
            "energy_input_J": float(np.median([v["energy_input_J"] for v in variants])),
            "max_abs_u_Nm": float(max(v["max_abs_u_Nm"] for v in variants)),
            **{name: int(sum(v[name] for v in variants)) for name in (
                "joint_violations", "torque_violations", "solver_failures",
                "relaxed_state_bounds", "samples", "deadline_misses")},
            "nlp_builds_in_loop": None if variants[0]["nlp_builds_in_loop"] is None
            else int(sum(v["nlp_builds_in_loop"] for v in variants)),
        })
    entry.update({
        "successes": sum(v["success"] for v in variants),
        "runs": len(variants),
        "variants": variants if len(variants) > 1 else None,
        "nlp_iterations": _counts([i for m in measured for i in m["runs"][0]["nlp_iterations"]]),
        "qp_iterations": _counts([i for m in measured for i in m["runs"][0]["qp_iterations"]]),
        "time_per_sample": times,
        "time_per_sample_rounds_median_ms": [stats["median_ms"] for stats in pooled],
        "deadline_s": configs[0].deadline_s,
        "build_time_s": float(sum(m["build_time_s"] for m in measured)),
        "nlp_build_time_s": None if measured[0]["nlp_build_time_s"] is None
        else float(sum(m["nlp_build_time_s"] for m in measured)),
        # The rounds follow the same trajectory (no noise, no measured delay) up to the
        # solvers' tolerances (a warm-started solver's state carries over between runs).
        "max_torque_difference_between_rounds_Nm": float(max(
            np.max(np.abs(run["result"].u_command - m["runs"][0]["result"].u_command))
            if run["result"].u_command.shape == m["runs"][0]["result"].u_command.shape
            else np.inf
            for m in measured for run in m["runs"]
        )),
        "same_problem": _replay_summary([m["runs"][0]["replay"] for m in measured]),
    })
    return entry


def _ratios(entries: dict[str, dict[str, Any]], base: str = "paper_lmpc") -> dict[str, float]:
    if base not in entries:
        return {}
    reference = entries[base]["time_per_sample"]["median_ms"]
    return {
        f"{kind}/{base}": entry["time_per_sample"]["median_ms"] / reference
        for kind, entry in entries.items() if kind != base
    }


def _pair(entries: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The grasp window against its IPOPT counterpart: closed-loop time per sample, the
    step on the same problems, success and energy."""
    if not all(kind in entries for kind in GRASP_WINDOW):
        return None
    step, nlp = (entries[kind] for kind in GRASP_WINDOW)
    return {
        "time_per_sample_ratio_median": nlp["time_per_sample"]["median_ms"]
        / step["time_per_sample"]["median_ms"],
        "time_per_sample_ratio_p95": nlp["time_per_sample"]["p95_ms"]
        / step["time_per_sample"]["p95_ms"],
        "successes": {kind: entries[kind]["successes"] for kind in GRASP_WINDOW},
        "runs": step["runs"],
        "energy_input_J": {kind: entries[kind]["energy_input_J"] for kind in GRASP_WINDOW},
        "same_problem": nlp["same_problem"],
    }


def run_comparison(
    tasks: Sequence[str] = ("paper",),
    *,
    controllers: Sequence[str] = tuple(CONTROLLERS),
    repeats: int = 3,
    horizons: Sequence[int] = DEFAULT_HORIZONS,
    sweep_time: float = 1.0,
    stop_time: float | None = None,
    fmu_path: str | Path | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Measure the controllers on the tasks and over the horizons (see the module docstring).

    Parameters
    ----------
    tasks : sequence of str
        Names of :data:`TASKS`.
    controllers : sequence of str
        Controller kinds (default: :data:`CONTROLLERS`); each task runs those of them it
        compares (:attr:`CompareTask.controllers`), the sweep those with the paper's cost.
    repeats : int
        Rounds of alternating runs, >= 1.
    horizons : sequence of int
        Horizons of the sweep, samples (empty: no sweep).
    sweep_time : float
        Simulated time of each sweep run, s.
    stop_time : float, optional
        Simulated time of each task run, s (default: the task's).
    fmu_path : path, optional
        The plant FMU (default: the package's).

    Returns
    -------
    (report, trajectories)
        ``report`` is the content of compare.json; ``trajectories`` maps task -> a list with,
        per variant of the task, kind -> the first round's
        :class:`~brachiation_cosim.cosim.CosimResult` (for the figures).
    """
    from . import __version__
    from .cosim import FMUPlant

    unknown = [name for name in tasks if name not in TASKS]
    if unknown or not tasks:
        raise ConfigError(
            f"--tasks: unknown task {unknown[0] if unknown else '(none)'!r} "
            f"(known: {', '.join(TASKS)})"
        )
    bad = [kind for kind in controllers if kind not in CONTROLLERS]
    if bad or not controllers:
        raise ConfigError(
            f"--controllers: unknown controller {bad[0] if bad else '(none)'!r} "
            f"(known: {', '.join(CONTROLLERS)})"
        )
    for name in tasks:
        if not any(kind in TASKS[name].controllers for kind in controllers):
            raise ConfigError(
                f"--controllers: none of them is compared on task {name!r} (its "
                f"controllers: {', '.join(TASKS[name].controllers)})"
            )
    if repeats < 1:
        raise ConfigError(f"--repeats: must be at least 1, got {repeats}")
    if any(int(n) < 1 for n in horizons):
        raise ConfigError("--horizons: every horizon must be >= 1")
    if not (math.isfinite(sweep_time) and sweep_time > 0):
        raise ConfigError(f"--sweep-time: must be > 0, got {sweep_time}")
    if stop_time is not None and not (math.isfinite(stop_time) and stop_time > 0):
        raise ConfigError(f"--stop-time: must be > 0, got {stop_time}")

    load_before = _load_average()
    started = time.perf_counter()
    report: dict[str, Any] = {
        "version": __version__,
        "repeats": int(repeats),
        "controllers": {kind: CONTROLLERS[kind] for kind in controllers},
        "tasks": {},
        "sweep": None,
    }
    trajectories: dict[str, list[dict[str, Any]]] = {}
    with FMUPlant(fmu_path) as plant:
        for name in tasks:
            task = TASKS[name]
            kinds = [kind for kind in controllers if kind in task.controllers]
            variants = task.variant_list()
            labels = [label for label, _ in variants]
            configs = {
                (kind, index): _config(task, kind, task.horizon, stop_time, keys)
                for kind in kinds for index, (_, keys) in enumerate(variants)
            }
            measured = _alternating_runs(configs, repeats, plant, f"task {name}")
            entries = {
                kind: _summary(
                    kind, [measured[(kind, i)] for i in range(len(variants))],
                    [configs[(kind, i)] for i in range(len(variants))], labels,
                )
                for kind in kinds
            }
            first = configs[(kinds[0], 0)]
            report["tasks"][name] = {
                "description": task.description,
                "horizon": task.horizon,
                "stop_time_s": first.stop_time,
                "grip": first.grip_enabled,
                "cycles": first.cycles,
                "target_dx_m": [configs[(kinds[0], i)].target_distance
                                for i in range(len(variants))]
                if len(variants) > 1 else first.target_distance,
                "variants": [
                    {"label": label, "run_keys": keys} for label, keys in variants
                ] if len(variants) > 1 else None,
                "success_criterion": {
                    "distance_m": first.success_distance_m, "speed_m_s": first.success_speed_m_s
                },
                "controllers": entries,
                "time_ratios_to_lmpc": _ratios(entries),
                "grasp_window_against_ipopt": _pair(entries),
            }
            if task.energy_reference:
                # Of each variant's plant and spacing: in its entry, or the task's if one.
                for index, entry in enumerate(
                    report["tasks"][name]["variants"] or [report["tasks"][name]]
                ):
                    entry.update(_energy_reference(
                        measured[(kinds[0], index)]["runs"][0]["result"],
                        configs[(kinds[0], index)],
                    ))
            trajectories[name] = [
                {kind: measured[(kind, i)]["runs"][0]["result"] for kind in kinds}
                for i in range(len(variants))
            ]
        swept = [kind for kind in controllers if kind in PAPER_COST]
        if horizons and swept:
            sweep: dict[str, Any] = {
                "task": "paper",
                "simulated_time_s": float(sweep_time),
                "horizons": [int(n) for n in horizons],
                "controllers": {kind: {} for kind in swept},
            }
            for n in horizons:
                configs = {
                    (kind, 0): _config(TASKS["paper"], kind, int(n), sweep_time)
                    for kind in swept
                }
                measured = _alternating_runs(configs, repeats, plant, f"sweep N = {n}")
                for kind in swept:
                    runs = measured[(kind, 0)]["runs"]
                    point = {
                        stat: float(np.median([run["times"][stat] for run in runs]))
                        for stat in ("median_ms", "p95_ms", "max_ms")
                    }
                    point["nlp_iterations"] = _counts(runs[0]["nlp_iterations"])
                    point["qp_iterations"] = _counts(runs[0]["qp_iterations"])
                    first = runs[0]["metrics"]
                    point["solver_failures"] = int(first["qp_failures"])
                    point["min_target_distance_m"] = first["min_target_distance_m"]
                    point["gripper_speed_at_min_m_s"] = first["gripper_speed_at_min_m_s"]
                    point["max_abs_u_Nm"] = first["max_abs_u_Nm"]
                    point["joint_violations"] = int(first["joint_violations"])
                    point["build_time_s"] = measured[(kind, 0)]["build_time_s"]
                    sweep["controllers"][kind][str(int(n))] = point
            report["sweep"] = sweep
    report["machine"] = {
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": _load_average(),
        "casadi": _version("casadi"),
        "proxsuite": _version("proxsuite"),
    }
    report["wall_time_s"] = time.perf_counter() - started
    return report, trajectories


def _energy_reference(result: Any, config: RunConfig) -> dict[str, Any]:
    """``energy_reference_J`` (J) and how it was obtained, for the plant of ``result``."""
    from .analysis.energy_reference import reference_metrics
    from .cosim import _plant_model

    plant = _plant_model(result.plant_parameters)
    return reference_metrics(
        plant,
        config.target_distance,
        success_distance_m=config.success_distance_m,
        success_speed_m_s=config.success_speed_m_s,
    )


def _load_average() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover - not on this platform
        return None


def _version(module: str) -> str:
    try:
        return str(__import__(module).__version__)
    except (ImportError, AttributeError):  # pragma: no cover
        return "unknown"


# --------------------------------------------------------------------------- outputs


def _figure_png(fig: Any) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()


def sweep_figure(report: dict[str, Any]) -> bytes | None:
    """PNG of the time per sample against N, one line per controller (median, p95 band)."""
    from .results import _new_figure

    sweep = report.get("sweep")
    if not sweep:
        return None
    fig = _new_figure(6.4, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    for kind, points in sweep["controllers"].items():
        horizons = [int(n) for n in points]
        median = [points[str(n)]["median_ms"] for n in horizons]
        p95 = [points[str(n)]["p95_ms"] for n in horizons]
        line, = ax.plot(horizons, median, "o-", label=CONTROLLERS.get(kind, kind))
        ax.fill_between(horizons, median, p95, color=line.get_color(), alpha=0.15)
    ax.axhline(1e3 * report["tasks"].get("paper", {}).get("controllers", {}).get(
        "paper_lmpc", {}).get("deadline_s", 2e-3), color="0.5", ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("horizon N (samples of 10 ms)")
    ax.set_ylabel("controller time per sample, ms")
    ax.set_title("time per sample: median (line) to p95 (band); dashed: 2 ms deadline")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return _figure_png(fig)


def trajectory_figure(name: str, results: dict[str, Any]) -> bytes:
    """PNG of one task's runs overlaid: gripper path (world frame), torque, target distance."""
    from .results import _new_figure

    fig = _new_figure(11.0, 3.6)
    ax_xy, ax_u, ax_d = (fig.add_subplot(1, 3, i) for i in (1, 2, 3))
    for kind, result in results.items():
        label = CONTROLLERS.get(kind, kind)
        ax_xy.plot(result.x_ee, result.y_ee, lw=1.0, label=label)
        ax_u.plot(result.time, result.u, lw=1.0, label=label)
        distance = np.hypot(result.x_ee - result.target_x, result.y_ee)
        ax_d.plot(result.time, distance, lw=1.0, label=label)
    any_result = next(iter(results.values()))
    ax_xy.plot([any_result.target_x[0]], [0.0], "k+", ms=10, label="target")
    ax_xy.axhline(0.0, color="0.6", lw=0.8)
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x, m")
    ax_xy.set_ylabel("y, m")
    ax_xy.set_title(f"{name}: free gripper path")
    ax_u.set_xlabel("t, s")
    ax_u.set_ylabel("u, N m")
    ax_u.set_title("torque")
    ax_d.set_yscale("log")
    ax_d.set_xlabel("t, s")
    ax_d.set_ylabel("distance to target, m")
    ax_d.set_title("gripper distance to target")
    for ax in (ax_xy, ax_u, ax_d):
        ax.grid(True, alpha=0.3)
    ax_xy.legend(fontsize=7)
    fig.tight_layout()
    return _figure_png(fig)


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.{digits}g}"
    return str(value)


def _horizon_text(entry: dict[str, Any]) -> str:
    return f"{entry['horizon']} (shrinking)" if entry.get("shrinking_horizon") else str(
        entry["horizon"]
    )


def _iterations_text(counts: dict[str, float] | None) -> str:
    return f"{_fmt(counts['median'])}, {_fmt(counts['max'])}" if counts else "-"


def _task_rows(task: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """One row per controller; a task with variants shows successes k/n, the median energy
    and the worst |u| here, each variant's grasps in :func:`_variant_rows`."""
    header = [
        "controller", "N", "success", "closest / grasp distance m", "speed there m/s",
        "energy J", "max abs u N m", "joint violations", "solver failures", "bounds lifted",
        "NLP iterations (median, max)", "QP iterations (median, max)",
        "time per sample ms: median", "p95", "max", "build s",
    ]
    rows = []
    for entry in task["controllers"].values():
        if entry["variants"]:
            success = f"{entry['successes']}/{entry['runs']}"
            distance = speed = "(per run below)"
        else:
            success = _fmt(entry["success"])
            if entry["grasps"]:
                grasp = entry["grasps"][0]
                distance = _fmt(grasp["distance_m"]) + " (grasp)"
                speed = _fmt(grasp["speed_m_s"])
            else:
                distance = _fmt(entry["min_target_distance_m"])
                speed = _fmt(entry["gripper_speed_at_min_m_s"])
        times = entry["time_per_sample"]
        rows.append([
            entry["label"], _horizon_text(entry), success, distance, speed,
            _fmt(entry["energy_input_J"]), _fmt(entry["max_abs_u_Nm"]),
            str(entry["joint_violations"]), str(entry["solver_failures"]),
            str(entry["relaxed_state_bounds"]),
            _iterations_text(entry["nlp_iterations"]), _iterations_text(entry["qp_iterations"]),
            _fmt(times["median_ms"]), _fmt(times["p95_ms"]), _fmt(times["max_ms"]),
            _fmt(entry["build_time_s"], 2),
        ])
    return header, rows


def _grasps_text(grasps: list[dict[str, Any]]) -> str:
    if not grasps:
        return "none"
    return "; ".join(
        f"{1e3 * g['distance_m']:.1f} mm, {g['speed_m_s']:.3f} m/s "
        f"{'ok' if g['success'] else 'FAILED'}"
        for g in grasps
    )


def _variant_rows(task: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """One row per controller and variant: each grasp's distance and speed, the energy."""
    header = [
        "run", "controller", "success", "grasps: distance, speed", "closest m (speed m/s)",
        "energy J", "max abs u N m", "solver failures", "samples", "time per sample ms: median",
    ]
    rows = []
    labels = [variant["label"] for variant in task["variants"] or []]
    for index, label in enumerate(labels):
        for entry in task["controllers"].values():
            run = entry["variants"][index]
            rows.append([
                label, entry["label"], _fmt(run["success"]), _grasps_text(run["grasps"]),
                f"{_fmt(run['min_target_distance_m'])} ({_fmt(run['gripper_speed_at_min_m_s'])})",
                _fmt(run["energy_input_J"]), _fmt(run["max_abs_u_Nm"]),
                str(run["solver_failures"]), str(run["samples"]),
                _fmt(run["time_per_sample"]["median_ms"]),
            ])
    return header, rows


def _pair_rows(report: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Per task: the grasp window against IPOPT on its problem, in closed loop and on the
    very same problems."""
    header = [
        "task", "success: one step / IPOPT", "energy J: one step / IPOPT",
        "closed loop ms per sample, median (p95): one step", "IPOPT", "ratio (median, p95)",
        "same problems: samples", "step ms, median (p95): Gauss-Newton", "IPOPT",
        "ratio of medians", "median ratio per sample",
        "samples where IPOPT's cost is lower", "Gauss-Newton cost above IPOPT's: median, max",
        "QP iterations (median, max)",
    ]
    rows = []
    for name, task in report["tasks"].items():
        pair = task.get("grasp_window_against_ipopt")
        if not pair:
            continue
        step, nlp = (task["controllers"][kind] for kind in GRASP_WINDOW)
        same = pair["same_problem"] or {}
        row = [
            name,
            " / ".join(f"{pair['successes'][k]}/{pair['runs']}" for k in GRASP_WINDOW),
            " / ".join(_fmt(pair["energy_input_J"][k]) for k in GRASP_WINDOW),
            *(f"{_fmt(e['time_per_sample']['median_ms'])} ({_fmt(e['time_per_sample']['p95_ms'])})"
              for e in (step, nlp)),
            f"{pair['time_per_sample_ratio_median']:.0f}x, "
            f"{pair['time_per_sample_ratio_p95']:.0f}x",
        ]
        if same:
            excess = same["gauss_newton_cost_above_ipopt_relative"]
            row += [
                str(same["samples"]),
                *(f"{_fmt(same[k]['median_ms'])} ({_fmt(same[k]['p95_ms'])})"
                  for k in ("gauss_newton_step", "ipopt_step")),
                f"{same['ratio_of_medians']:.0f}x", f"{same['median_ratio_per_sample']:.0f}x",
                f"{same['samples_ipopt_cost_lower']}/{same['samples']}",
                f"{excess['median']:.2g}, {excess['max']:.2g}",
                _iterations_text(same["qp_iterations"]),
            ]
        else:
            row += ["-"] * 8
        rows.append(row)
    return header, rows


def _sweep_rows(report: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    sweep = report["sweep"]
    kinds = list(sweep["controllers"])
    header = ["N"] + [f"{CONTROLLERS.get(k, k)} median (p95) ms" for k in kinds]
    if "paper_lmpc" in kinds:
        header += [f"{CONTROLLERS.get(k, k)} / LMPC" for k in kinds if k != "paper_lmpc"]
    rows = []
    for n in sweep["horizons"]:
        points = {k: sweep["controllers"][k][str(n)] for k in kinds}
        row = [str(n)] + [
            f"{_fmt(points[k]['median_ms'])} ({_fmt(points[k]['p95_ms'])})" for k in kinds
        ]
        if "paper_lmpc" in kinds:
            base = points["paper_lmpc"]["median_ms"]
            row += [f"{points[k]['median_ms'] / base:.1f}x" for k in kinds if k != "paper_lmpc"]
        rows.append(row)
    return header, rows


def _sweep_outcome_rows(report: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Per horizon and controller: the closest approach of the sweep run (m, at m/s), the
    solver failures and the joint violations."""
    sweep = report["sweep"]
    kinds = list(sweep["controllers"])
    header = ["N"] + [
        f"{CONTROLLERS.get(k, k)}: closest m (speed m/s), failures, joint violations"
        for k in kinds
    ]
    rows = []
    for n in sweep["horizons"]:
        row = [str(n)]
        for k in kinds:
            point = sweep["controllers"][k][str(n)]
            closest = _fmt(point["min_target_distance_m"])
            speed = _fmt(point["gripper_speed_at_min_m_s"])
            row.append(
                f"{closest} ({speed}), {point['solver_failures']}, {point['joint_violations']}"
            )
        rows.append(row)
    return header, rows


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _html_table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _preamble(report: dict[str, Any]) -> list[str]:
    machine = report["machine"]
    return [
        f"brachiation-cosim {report['version']}; command: `{report.get('command_line') or '-'}`",
        f"{report['repeats']} rounds of alternating runs in one process; times per sample "
        "are the medians over the rounds of each run's median, p95 and max (the master's "
        "measurement of compute()); the other columns are the first round's run (the rounds "
        "follow the same trajectory to the solvers' tolerances: compare.json gives the largest "
        "torque difference between rounds).",
        f"machine: {machine['platform']}, {machine['cpu_count']} CPUs, load average "
        f"{machine['load_average_before']} before and {machine['load_average_after']} after "
        f"(shared: other jobs use the CPUs); casadi {machine['casadi']}, proxsuite "
        f"{machine['proxsuite']}; wall time {report['wall_time_s']:.0f} s.",
    ]


def write_outputs(
    report: dict[str, Any], trajectories: dict[str, list[dict[str, Any]]], out_dir: str | Path
) -> list[Path]:
    """Write compare.json, compare.md, compare.html and the PNG figures into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, bytes] = {}
    for name, per_variant in trajectories.items():
        labels = [v["label"] for v in report["tasks"][name]["variants"] or []]
        for index, results in enumerate(per_variant):
            title = f"{name}, {labels[index]}" if labels else name
            figures[_figure_name(name, index, len(per_variant))] = trajectory_figure(
                title, results
            )
    sweep_png = sweep_figure(report)
    if sweep_png is not None:
        figures["time_per_sample_vs_horizon.png"] = sweep_png
    written = []
    for file_name, data in figures.items():
        (out / file_name).write_bytes(data)
        written.append(out / file_name)

    md = ["# Linear against nonlinear MPC", "", *(_preamble(report)), ""]
    page = ["<h1>Linear against nonlinear MPC</h1>"]
    page += [f"<p>{html.escape(line).replace('`', '')}</p>" for line in _preamble(report)]

    def heading(title: str, code: str = "") -> None:
        md.extend([f"## {title}" + (f" `{code}`" if code else ""), ""])
        page.append(f"<h2>{html.escape(title + (' ' + code if code else ''))}</h2>")

    def paragraph(line: str) -> None:
        md.extend([line, ""])
        page.append(f"<p>{html.escape(line)}</p>")

    def table(header: list[str], rows: list[list[str]]) -> None:
        md.extend([_markdown_table(header, rows), ""])
        page.append(_html_table(header, rows))

    def figure(file_name: str, alt: str) -> None:
        md.extend([f"![{alt}]({file_name})", ""])
        encoded = base64.b64encode(figures[file_name]).decode("ascii")
        page.append(f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{encoded}">')

    for name, task in report["tasks"].items():
        heading("Task", name)
        paragraph(task["description"] + ".")
        table(*_task_rows(task))
        if task["variants"]:
            paragraph("Each run (the first round's):")
            table(*_variant_rows(task))
        references = [
            (variant["label"] + ": " if task["variants"] else "") + _fmt(variant[
                "energy_reference_J"]) + " J"
            for variant in task["variants"] or [task] if "energy_reference_J" in variant
        ]
        if references:
            paragraph(
                "Minimum-energy transfer of the plant for the same grasp criterion (offline, "
                f"IPOPT; the energy reference): {', '.join(references)}."
            )
        ratios = ", ".join(f"{k}: {v:.1f}x" for k, v in task["time_ratios_to_lmpc"].items())
        if ratios:
            paragraph(f"Median time per sample relative to the LMPC: {ratios}.")
        count = len(trajectories[name])
        for index in range(count):
            figure(_figure_name(name, index, count), f"trajectories of {name}")
    header, rows = _pair_rows(report)
    if rows:
        heading("The grasp window's one step against IPOPT on the same problem")
        paragraph(
            "Closed loop: each controller's time per sample (compute(), the estimator "
            "included). Same problems: every online problem of the IPOPT controller's first "
            "round, solved again by the grasp window's Gauss-Newton step (one ProxSuite QP), "
            "each step timed whole (rollout, QP or NLP); the costs are those of the "
            "per-sample problem at each answer."
        )
        table(header, rows)
    if report["sweep"]:
        sweep = report["sweep"]
        heading("Time per sample against the horizon")
        paragraph(f"Time per sample against the horizon N, on the paper's task shortened to "
                  f"{sweep['simulated_time_s']:g} s ({report['repeats']} alternating rounds).")
        table(*_sweep_rows(report))
        figure("time_per_sample_vs_horizon.png", "time per sample against N")
        paragraph(f"What the same runs achieve in their {sweep['simulated_time_s']:g} s "
                  "(the free swing first comes up to the line at about 0.9 s).")
        table(*_sweep_outcome_rows(report))
    (out / "compare.md").write_text("\n".join(md), encoding="utf-8")
    style = ("body{font-family:sans-serif;max-width:1200px;margin:auto}"
             "table{border-collapse:collapse;font-size:12px}"
             "td,th{border:1px solid #ccc;padding:3px 6px}img{max-width:100%}")
    document = (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>Linear against nonlinear "
        f"MPC</title><style>{style}</style></head><body>" + "\n".join(page) + "</body></html>"
    )
    (out / "compare.html").write_text(document, encoding="utf-8")
    (out / "compare.json").write_text(
        json.dumps(report, indent=2, default=_json_default), encoding="utf-8"
    )
    return [out / "compare.md", out / "compare.html", out / "compare.json", *written]


def _figure_name(task: str, index: int, count: int) -> str:
    """The trajectory figure of a task's run (one per variant when it has several)."""
    return f"trajectories_{task}.png" if count == 1 else f"trajectories_{task}_{index + 1}.png"


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


# --------------------------------------------------------------------------- command line


def _integers(text: str, option: str) -> list[int]:
    try:
        values = [int(item) for item in text.split(",") if item.strip()]
    except ValueError:
        raise ConfigError(
            f"{option}: expected integers separated by commas, got {text!r}"
        ) from None
    return values


def _names(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``compare`` to its sub-parser."""
    parser.add_argument(
        "--tasks", default="paper",
        help=f"tasks, separated by commas (default: paper; known: {', '.join(TASKS)})",
    )
    parser.add_argument(
        "--controllers", default=",".join(CONTROLLERS),
        help=f"controller kinds, separated by commas (default: {','.join(CONTROLLERS)})",
    )
    parser.add_argument("--out", type=Path, default=Path("brachiation-compare"),
                        help="output directory")
    parser.add_argument("--repeats", type=int, default=3,
                        help="rounds of alternating runs (default 3)")
    parser.add_argument(
        "--horizons", default=",".join(str(n) for n in DEFAULT_HORIZONS),
        help="horizons of the time-per-sample sweep, separated by commas ('' for none)",
    )
    parser.add_argument("--sweep-time", type=float, default=1.0,
                        help="simulated time of each sweep run, s (default 1)")
    parser.add_argument("--stop-time", type=float, default=None,
                        help="simulated time of each task run, s (default: the task's)")
    parser.add_argument("--fmu", type=Path, default=None, help="plant FMU (default: built-in)")


def command(args: argparse.Namespace) -> int:
    """Run the comparison, write its outputs and print the task tables; exit status 0."""
    report, trajectories = run_comparison(
        _names(args.tasks),
        controllers=_names(args.controllers),
        repeats=int(args.repeats),
        horizons=_integers(args.horizons, "--horizons"),
        sweep_time=float(args.sweep_time),
        stop_time=args.stop_time,
        fmu_path=args.fmu,
    )
    report["command_line"] = " ".join(["brachiation-cosim", "compare", *sys.argv[2:]]) \
        if sys.argv[1:2] == ["compare"] else None
    write_outputs(report, trajectories, args.out)
    for name, task in report["tasks"].items():
        header, rows = _task_rows(task)
        print(f"task {name}:")
        print(_markdown_table(header, rows))
    print(f"outputs in {args.out}")
    return 0
