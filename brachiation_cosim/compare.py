"""``brachiation-cosim compare``: linear against nonlinear MPC, side by side.

Runs the paper's linear MPC (``paper_lmpc``), the nonlinear MPC solved by IPOPT (``nmpc``)
and its real-time iteration on ProxSuite (``nmpc_rti``) through :func:`run_closed_loop`
against the plant FMU, on the same tasks with the same horizon, cost and bounds, and writes
``compare.md``, ``compare.html`` (self-contained: the figures are embedded) and
``compare.json`` (every number of the two, with units in the key names), plus the figures
as PNG files.

Timing: every controller is built once per task (its build time is reported apart), then
the runs repeat ``--repeats`` times with the controllers alternating (the order rotated by
one each round), all in this process on one plant, so that a load that comes and goes on a
shared machine falls on all of them alike. The time per sample is the master's measurement
of ``compute()`` (``controller_time_s``); per run its median, p95 and max are taken, and the
table reports the median of each over the repeats. The horizon sweep does the same on the
paper's task, shortened to ``--sweep-time``, for each horizon of ``--horizons``.
"""

from __future__ import annotations

import argparse
import base64
import html
import io
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import progress
from .config import RunConfig, resolve_config, with_overrides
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
}
#: Horizons of the time-per-sample sweep, samples.
DEFAULT_HORIZONS = (2, 5, 10, 20, 30, 45, 60)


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
        N of every compared controller, samples.
    controller_tables : dict
        Extra keys of each kind's table (beside ``horizon``), by kind.
    energy_reference : bool
        Also solve the plant's minimum-energy transfer for the same grasp criterion
        (:func:`brachiation_cosim.analysis.energy_reference.reference_metrics`) and report it
        beside the controllers' energies (a task with a grasp).
    """

    name: str
    description: str
    run_keys: dict[str, Any]
    horizon: int
    controller_tables: dict[str, dict[str, Any]] = field(default_factory=dict)
    energy_reference: bool = False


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
        "one transfer at 2 l with grip (5.5 s at most, stops at the grasp), the paper's "
        "cost at N = 30 (0.3 s ahead)",
        {
            "preset": "paper",
            "stop_time": 5.5,
            "start_state": "rungs",
            "grip": True,
            "cycles": 1,
        },
        horizon=30,
        energy_reference=True,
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


def _config(task: CompareTask, kind: str, horizon: int, stop_time: float | None) -> RunConfig:
    table = {"horizon": horizon, **task.controller_tables.get(kind, {})}
    config = resolve_config({**task.run_keys, "controller": kind, kind: table})
    if stop_time is not None:
        config = with_overrides(config, stop_time=float(stop_time))
    return config


def _time_stats(values_s: NDArray) -> dict[str, float]:
    ms = 1e3 * np.asarray(values_s, dtype=float)
    return {
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(np.max(ms)),
    }


def _counts(values: Sequence[int]) -> dict[str, float] | None:
    if not values:
        return None
    array = np.asarray(values, dtype=float)
    return {"median": float(np.median(array)), "max": float(np.max(array)),
            "mean": float(np.mean(array))}


def _alternating_runs(
    configs: dict[str, RunConfig], repeats: int, plant: Any, label: str
) -> dict[str, dict[str, Any]]:
    """Each controller built once, then ``repeats`` rounds of runs, the order rotated."""
    from .results import compute_metrics
    from .run import closed_loop

    kinds = list(configs)
    controllers: dict[str, _Counting] = {}
    built: dict[str, float] = {}
    for kind in kinds:
        start = time.perf_counter()
        controllers[kind] = _Counting(configs[kind].build_controller())
        built[kind] = time.perf_counter() - start
    runs: dict[str, list[dict[str, Any]]] = {kind: [] for kind in kinds}
    for round_index in range(repeats):
        shift = round_index % len(kinds)
        for kind in kinds[shift:] + kinds[:shift]:
            config, controller = configs[kind], controllers[kind]
            with progress.reporting(quiet=True):
                result = closed_loop(config, controller, plant)
            metrics = compute_metrics(
                result,
                success_distance_m=config.success_distance_m,
                success_speed_m_s=config.success_speed_m_s,
                cycles=config.cycles,
                deadline_s=config.deadline_s,
            )
            runs[kind].append({
                "result": result,
                "metrics": metrics,
                "times": _time_stats(result.controller_time_s),
                "nlp_iterations": list(controller.nlp_iterations),
                "qp_iterations": list(controller.qp_iterations),
                "relaxed_state_bounds": int(getattr(controller, "relaxed_state_bounds", 0)),
            })
            progress.note(
                f"{label}: {kind} round {round_index + 1}/{repeats}, "
                f"{runs[kind][-1]['times']['median_ms']:.3f} ms per sample (median)"
            )
    return {kind: {"build_time_s": built[kind], "runs": runs[kind]} for kind in kinds}


def _summary(kind: str, measured: dict[str, Any], config: RunConfig) -> dict[str, Any]:
    """The task table's entry of one controller (the run metrics of its first round; the
    times: the median over the rounds of each round's statistic)."""
    runs = measured["runs"]
    first = runs[0]["metrics"]
    times = {
        name: float(np.median([run["times"][name] for run in runs]))
        for name in ("median_ms", "p95_ms", "max_ms")
    }
    grasps = [
        {"distance_m": g["target_distance_m"], "speed_m_s": g["gripper_speed_m_s"],
         "time_s": g["time_s"], "success": g["success"]}
        for g in first["grasps"]
    ]
    return {
        "label": CONTROLLERS.get(kind, kind),
        "horizon": int(config.settings.horizon),
        "success": bool(first["success"]),
        "min_target_distance_m": first["min_target_distance_m"],
        "time_of_min_distance_s": first["time_of_min_distance_s"],
        "gripper_speed_at_min_m_s": first["gripper_speed_at_min_m_s"],
        "grasps": grasps,
        "energy_input_J": first["energy_input_J"],
        "max_abs_u_Nm": first["max_abs_u_Nm"],
        "joint_violations": first["joint_violations"],
        "torque_violations": first["torque_violations"],
        "solver_failures": first["qp_failures"],
        "relaxed_state_bounds": runs[0]["relaxed_state_bounds"],
        "samples": first["samples"],
        "nlp_iterations": _counts(runs[0]["nlp_iterations"]),
        "qp_iterations": _counts(runs[0]["qp_iterations"]),
        "time_per_sample": times,
        "time_per_sample_rounds_median_ms": [run["times"]["median_ms"] for run in runs],
        "deadline_s": config.deadline_s,
        "deadline_misses": first["deadline_misses"],
        "build_time_s": measured["build_time_s"],
        # The rounds follow the same trajectory (no noise, no measured delay) up to the
        # solvers' tolerances (a warm-started solver's state carries over between runs).
        "max_torque_difference_between_rounds_Nm": float(max(
            np.max(np.abs(run["result"].u_command - runs[0]["result"].u_command))
            if run["result"].u_command.shape == runs[0]["result"].u_command.shape else np.inf
            for run in runs
        )),
    }


def _ratios(entries: dict[str, dict[str, Any]], base: str = "paper_lmpc") -> dict[str, float]:
    if base not in entries:
        return {}
    reference = entries[base]["time_per_sample"]["median_ms"]
    return {
        f"{kind}/{base}": entry["time_per_sample"]["median_ms"] / reference
        for kind, entry in entries.items() if kind != base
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
        Controller kinds (default: :data:`CONTROLLERS`).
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
        ``report`` is the content of compare.json; ``trajectories`` maps task -> kind -> the
        first round's :class:`~brachiation_cosim.cosim.CosimResult` (for the figures).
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
    trajectories: dict[str, dict[str, Any]] = {}
    with FMUPlant(fmu_path) as plant:
        for name in tasks:
            task = TASKS[name]
            configs = {kind: _config(task, kind, task.horizon, stop_time) for kind in controllers}
            measured = _alternating_runs(configs, repeats, plant, f"task {name}")
            entries = {kind: _summary(kind, measured[kind], configs[kind]) for kind in controllers}
            first = next(iter(configs.values()))
            report["tasks"][name] = {
                "description": task.description,
                "horizon": task.horizon,
                "stop_time_s": first.stop_time,
                "grip": first.grip_enabled,
                "cycles": first.cycles,
                "target_dx_m": first.target_distance,
                "success_criterion": {
                    "distance_m": first.success_distance_m, "speed_m_s": first.success_speed_m_s
                },
                "controllers": entries,
                "time_ratios_to_lmpc": _ratios(entries),
            }
            if task.energy_reference:
                report["tasks"][name].update(_energy_reference(measured, first))
            trajectories[name] = {kind: measured[kind]["runs"][0]["result"] for kind in controllers}
        if horizons:
            sweep: dict[str, Any] = {
                "task": "paper",
                "simulated_time_s": float(sweep_time),
                "horizons": [int(n) for n in horizons],
                "controllers": {kind: {} for kind in controllers},
            }
            for n in horizons:
                configs = {
                    kind: _config(TASKS["paper"], kind, int(n), sweep_time) for kind in controllers
                }
                measured = _alternating_runs(configs, repeats, plant, f"sweep N = {n}")
                for kind in controllers:
                    runs = measured[kind]["runs"]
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
                    point["build_time_s"] = measured[kind]["build_time_s"]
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


def _energy_reference(measured: dict[str, Any], config: RunConfig) -> dict[str, Any]:
    """``energy_reference_J`` (J) and how it was obtained, for the plant of the runs."""
    from .analysis.energy_reference import reference_metrics
    from .cosim import _plant_model

    result = next(iter(measured.values()))["runs"][0]["result"]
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


def _task_rows(task: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    header = [
        "controller", "N", "success", "closest / grasp distance m", "speed there m/s",
        "energy J", "max abs u N m", "joint violations", "solver failures", "bounds lifted",
        "NLP iterations (median, max)", "QP iterations (median, max)",
        "time per sample ms: median", "p95", "max", "build s",
    ]
    rows = []
    for entry in task["controllers"].values():
        if entry["grasps"]:
            grasp = entry["grasps"][0]
            distance, speed = grasp["distance_m"], grasp["speed_m_s"]
        else:
            distance, speed = entry["min_target_distance_m"], entry["gripper_speed_at_min_m_s"]
        nlp, qp = entry["nlp_iterations"], entry["qp_iterations"]
        times = entry["time_per_sample"]
        rows.append([
            entry["label"], str(entry["horizon"]), _fmt(entry["success"]),
            _fmt(distance) + (" (grasp)" if entry["grasps"] else ""), _fmt(speed),
            _fmt(entry["energy_input_J"]), _fmt(entry["max_abs_u_Nm"]),
            str(entry["joint_violations"]), str(entry["solver_failures"]),
            str(entry["relaxed_state_bounds"]),
            f"{_fmt(nlp['median'])}, {_fmt(nlp['max'])}" if nlp else "-",
            f"{_fmt(qp['median'])}, {_fmt(qp['max'])}" if qp else "-",
            _fmt(times["median_ms"]), _fmt(times["p95_ms"]), _fmt(times["max_ms"]),
            _fmt(entry["build_time_s"], 2),
        ])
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
    report: dict[str, Any], trajectories: dict[str, dict[str, Any]], out_dir: str | Path
) -> list[Path]:
    """Write compare.json, compare.md, compare.html and the PNG figures into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, bytes] = {}
    for name, results in trajectories.items():
        figures[f"trajectories_{name}.png"] = trajectory_figure(name, results)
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
    for name, task in report["tasks"].items():
        header, rows = _task_rows(task)
        ratios = ", ".join(f"{k}: {v:.1f}x" for k, v in task["time_ratios_to_lmpc"].items())
        md += [f"## Task `{name}`", "", task["description"] + ".", "",
               _markdown_table(header, rows), ""]
        page += [
            f"<h2>Task {html.escape(name)}</h2>",
            f"<p>{html.escape(task['description'])}.</p>",
            _html_table(header, rows),
        ]
        if "energy_reference_J" in task:
            line = (
                f"Minimum-energy transfer of the plant for the same grasp criterion (offline, "
                f"IPOPT; the energy reference): {_fmt(task['energy_reference_J'])} J."
            )
            md += [line, ""]
            page.append(f"<p>{html.escape(line)}</p>")
        if ratios:
            md += [f"Median time per sample relative to the LMPC: {ratios}.", ""]
            page.append(
                f"<p>Median time per sample relative to the LMPC: {html.escape(ratios)}.</p>"
            )
        file_name = f"trajectories_{name}.png"
        md += [f"![trajectories of {name}]({file_name})", ""]
        encoded = base64.b64encode(figures[file_name]).decode("ascii")
        page.append(f'<img alt="trajectories of {html.escape(name)}" '
                    f'src="data:image/png;base64,{encoded}">')
    if report["sweep"]:
        sweep = report["sweep"]
        header, rows = _sweep_rows(report)
        text = (f"Time per sample against the horizon N, on the paper's task shortened to "
                f"{sweep['simulated_time_s']:g} s ({report['repeats']} alternating rounds).")
        outcome_header, outcome_rows = _sweep_outcome_rows(report)
        outcome_text = (f"What the same runs achieve in their {sweep['simulated_time_s']:g} s "
                        "(the free swing first comes up to the line at about 0.9 s).")
        md += ["## Time per sample against the horizon", "", text, "",
               _markdown_table(header, rows), "",
               "![time per sample against N](time_per_sample_vs_horizon.png)", "",
               outcome_text, "", _markdown_table(outcome_header, outcome_rows), ""]
        encoded = base64.b64encode(figures["time_per_sample_vs_horizon.png"]).decode("ascii")
        page += ["<h2>Time per sample against the horizon</h2>", f"<p>{html.escape(text)}</p>",
                 _html_table(header, rows),
                 f'<img alt="time per sample against N" src="data:image/png;base64,{encoded}">',
                 f"<p>{html.escape(outcome_text)}</p>",
                 _html_table(outcome_header, outcome_rows)]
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
