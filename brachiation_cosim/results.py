"""What a run leaves behind: trajectory.csv, metrics.json, the paper's figures, an animation.

Figures (matplotlib, Agg canvas, no pyplot state): ``joints.png`` (Fig. 2 of the paper: joint
angles), ``xy.png`` (Fig. 3: gripper path with stick figures, the target(s), the support line),
``torque.png`` (Fig. 4: the motor torque with its bounds); ``brachiation.gif`` is a stick-figure
animation (frames subsampled to at most ``GIF_MAX_FRAMES``, written with pillow).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import model, progress
from .cosim import DEADLINE_S, CosimResult

__all__ = [
    "compute_metrics",
    "motor_energy_per_step",
    "summary_table",
    "write_animation",
    "write_estimate_figure",
    "write_figures",
    "write_metrics",
    "write_outputs",
    "write_trajectory_csv",
]

#: The GIF keeps at most this many frames (the run is subsampled evenly), at GIF_FPS.
GIF_MAX_FRAMES = 120
GIF_FPS = 20
FIGURE_DPI = 110
#: torque.png draws the +-tau_max lines only if |u| reaches this fraction of tau_max; below it
#: the lines would flatten the torque to a line at zero, so the plot zooms on the torque.
TORQUE_ZOOM_FRACTION = 0.05


def _plant_model(result: CosimResult) -> model.RobotParameters:
    fields = model.RobotParameters.__dataclass_fields__
    return model.RobotParameters(
        **{k: v for k, v in result.plant_parameters.items() if k in fields}
    )


def motor_energy_per_step(result: CosimResult) -> NDArray:
    """|u omega2| integrated over each sample period, J per step.

    The master integrates it while it steps the FMU (:class:`~brachiation_cosim.cosim.
    CosimResult`'s ``motor_energy_J``): the trapezoid rule over each part of constant torque;
    a part with a grasp uses the rate at its start for both ends, since the relabelled omega2
    after the impact is no longer the motor's rate before it.
    """
    return np.asarray(result.motor_energy_J, dtype=float)


#: The latency quantiles of metrics.json's ``controller_step_ms``, percent.
LATENCY_QUANTILES = {"p50": 50.0, "p95": 95.0, "p99": 99.0, "p99.9": 99.9}


def latency_quantiles_ms(values_s: NDArray) -> dict[str, float]:
    """The controller's time per sample: p50, p95, p99, p99.9 and max, ms.

    Quantiles by linear interpolation between the samples (numpy's default): p99.9 of a run of
    fewer than 1000 samples lies between its two slowest ones.
    """
    ms = 1e3 * np.asarray(values_s, dtype=float)
    if ms.size == 0:
        return {**{name: math.nan for name in LATENCY_QUANTILES}, "max": math.nan}
    quantiles = np.percentile(ms, list(LATENCY_QUANTILES.values()))
    return {
        **{name: float(q) for name, q in zip(LATENCY_QUANTILES, quantiles, strict=True)},
        "max": float(np.max(ms)),
    }


def compute_metrics(
    result: CosimResult,
    *,
    success_distance_m: float = 0.01,
    success_speed_m_s: float = 0.1,
    cycles: int = 0,
    deadline_s: float = DEADLINE_S,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The metrics of a run (the content of metrics.json).

    Success: without grasps requested (``cycles = 0``), the free gripper came within
    ``success_distance_m`` of the target at some sample with speed <= ``success_speed_m_s``,
    and every grasp that did happen (``grip = true``) met that criterion.
    With ``cycles = K``, each of the K grasps closed within that distance of its target at that
    speed, all K happened, and no sample exceeded the torque bound or the joint bounds +-pi.
    """
    params = _plant_model(result)
    distance = np.hypot(result.x_ee - result.target_x, result.y_ee)
    velocity = model.gripper_velocity(result.state.T, params)
    speed = np.hypot(velocity[0], velocity[1])
    k_min = int(np.argmin(distance))
    close = (distance <= success_distance_m) & (speed <= success_speed_m_s)
    energy_steps = motor_energy_per_step(result)

    transfers = []
    for j, grasp in enumerate(result.grasps):
        ok = (
            grasp.target_distance_m <= success_distance_m
            and grasp.gripper_speed_m_s <= success_speed_m_s
        )
        transfers.append(
            {
                "index": j + 1,
                "time_s": grasp.time_s,
                "target_x_m": grasp.target_x_m,
                "pivot_x_m": grasp.pivot_x_m,
                "target_distance_m": grasp.target_distance_m,
                "gripper_speed_m_s": grasp.gripper_speed_m_s,
                "energy_input_J": grasp.energy_input_J,
                "impact_loss_J": grasp.impact_loss_J,
                "located_in_step": grasp.located,
                "success": bool(ok),
            }
        )
    if cycles > 0:
        # The whole criterion of a brachiation run: every grasp on target and slow, and the
        # torque and the joints within their bounds throughout (eq. 22-23).
        success = (
            len(transfers) >= cycles
            and all(t["success"] for t in transfers[:cycles])
            and result.torque_violations == 0
            and result.joint_violations == 0
        )
    else:
        success = bool(np.any(close)) and all(t["success"] for t in transfers)
    stats = result.controller_stats
    simulated = result.final_time
    metrics: dict[str, Any] = {
        "success": bool(success),
        "success_criterion": {
            "distance_m": success_distance_m,
            "speed_m_s": success_speed_m_s,
            "cycles": cycles,
        },
        "min_target_distance_m": float(distance[k_min]),
        "time_of_min_distance_s": float(result.time[k_min]),
        "gripper_speed_at_min_m_s": float(speed[k_min]),
        "gripper_position_at_min_m": [float(result.x_ee[k_min]), float(result.y_ee[k_min])],
        "first_success_time_s": float(result.time[np.argmax(close)]) if np.any(close) else None,
        "max_abs_u_Nm": float(np.max(np.abs(result.u))),
        "energy_input_J": float(np.sum(energy_steps)),
        "impact_loss_J": float(sum(g.impact_loss_J for g in result.grasps)),
        "constraint_violations": int(result.constraint_violations),
        "torque_violations": int(result.torque_violations),
        "joint_violations": int(result.joint_violations),
        "max_abs_theta_rad": float(np.max(np.abs(result.state[:, :3]))),
        "qp_failures": int(stats.qp_failures),
        "fallbacks": int(stats.fallbacks),
        "controller_step_ms": latency_quantiles_ms(result.controller_time_s),
        "deadline_s": float(deadline_s),
        # Samples whose controller took longer than the deadline (the delay is "measured" or
        # not: this is what a real-time loop would have missed).
        "deadline_misses": int(np.count_nonzero(result.controller_time_s > deadline_s)),
        "actuation_delay": result.actuation_delay,
        "samples": int(result.time.size),
        "sample_time_s": result.sample_time,
        "simulated_time_s": simulated,
        "wall_time_s": result.wall_time_s,
        "real_time_factor": simulated / result.wall_time_s if result.wall_time_s > 0 else None,
        "target_dx_m": result.target_dx,
        "tau_max_Nm": result.tau_max,
        "grasps": transfers,
        "plant_parameters": result.plant_parameters,
    }
    if extra:
        metrics.update(extra)
    return metrics


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _finite_or_none(value: Any) -> Any:
    """JSON has no NaN: non-finite floats become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value


def write_metrics(metrics: dict[str, Any], path: str | Path) -> Path:
    """Write metrics.json (non-finite numbers as null)."""
    path = Path(path)
    path.write_text(
        json.dumps(_finite_or_none(metrics), indent=2, default=_json_default) + "\n",
        encoding="utf-8",
    )
    return path


def write_trajectory_csv(result: CosimResult, path: str | Path) -> Path:
    """trajectory.csv: one row per sample (state at ``time``, torque ``u`` from ``time`` on)."""
    path = Path(path)
    columns = result.columns()
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    integer_columns = {"grasp_count", "support_arm"}
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        for row in data:
            writer.writerow(
                [
                    str(int(v)) if n in integer_columns else repr(float(v))
                    for n, v in zip(names, row, strict=True)
                ]
            )
    return path


def _new_figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=FIGURE_DPI)
    FigureCanvasAgg(fig)
    return fig


def _world_endpoints(result: CosimResult, k: int, params: model.RobotParameters) -> NDArray:
    """Stick figure at sample k, world frame: rows pivot, shoulder, gripper; shoulder, body tip."""
    points = model.link_endpoints(result.state[k, :3], params)
    offset = np.array([result.x_pivot[k], 0.0])
    return np.array(
        [
            points["pivot"] + offset,
            points["shoulder"] + offset,
            points["gripper"] + offset,
            points["shoulder"] + offset,
            points["body_tip"] + offset,
        ]
    )


def _grasp_lines(ax, result: CosimResult) -> None:
    for j, grasp in enumerate(result.grasps):
        ax.axvline(grasp.time_s, color="0.6", lw=0.8, ls=":", label="grasp" if j == 0 else None)


def write_figures(result: CosimResult, out_dir: str | Path, title: str = "") -> list[Path]:
    """joints.png, xy.png and torque.png (the paper's Fig. 2-4) in ``out_dir``."""
    out_dir = Path(out_dir)
    params = _plant_model(result)
    written = []
    suffix = f" ({title})" if title else ""

    fig = _new_figure(7.0, 4.0)
    ax = fig.add_subplot()
    for i, style in enumerate(("-", "--", "-.")):
        ax.plot(result.time, result.state[:, i], style, label=f"$\\theta_{i + 1}$")
    ax.axhline(math.pi, color="0.5", lw=0.8, ls=":")
    ax.axhline(-math.pi, color="0.5", lw=0.8, ls=":", label="$\\pm\\pi$ (eq. 23)")
    _grasp_lines(ax, result)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("joint angle [rad]")
    ax.set_title("Angular position of each joint" + suffix)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(out_dir / "joints.png")
    fig.savefig(written[-1])

    fig = _new_figure(7.0, 4.6)
    ax = fig.add_subplot()
    ax.plot(result.x_ee, result.y_ee, color="C0", lw=1.2, label="free gripper path")
    n = result.time.size
    instants = np.unique(np.linspace(0, n - 1, 7).round().astype(int))
    for j, k in enumerate(instants):
        pts = _world_endpoints(result, k, params)
        shade = 0.75 - 0.6 * j / max(len(instants) - 1, 1)
        ax.plot(pts[:3, 0], pts[:3, 1], "-o", color=str(shade), ms=2.5, lw=1.0)
        ax.plot(pts[3:, 0], pts[3:, 1], "-", color=str(shade), lw=2.5)
        ax.annotate(
            f"{result.time[k]:.2f} s",
            pts[2],
            fontsize=6,
            color=str(shade),
            textcoords="offset points",
            xytext=(2, 2),
        )
    targets = np.unique(np.round(result.target_x, 9))
    ax.plot(targets, np.zeros_like(targets), "r*", ms=10, label="target")
    ax.axhline(0.0, color="k", lw=1.5, label="support line")
    ax.set_aspect("equal")  # the figure already has the scene's aspect (within the clamp)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Trajectory on the XY plane" + suffix)
    ax.legend(loc="lower left", fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(out_dir / "xy.png")
    fig.savefig(written[-1])

    fig = _new_figure(7.0, 3.6)
    ax = fig.add_subplot()
    ax.step(result.time, result.u, where="post", label="u (commanded)")
    if np.any(np.abs(result.u_applied - result.u) > 1e-9):
        ax.step(result.time, result.u_applied, where="post", ls="--", label="u applied (FMU)")
    peak = float(np.max(np.abs(result.u))) if result.u.size else 0.0
    if peak >= TORQUE_ZOOM_FRACTION * result.tau_max:
        ax.axhline(result.tau_max, color="r", lw=0.8, ls=":")
        ax.axhline(-result.tau_max, color="r", lw=0.8, ls=":", label="$\\pm\\tau_{max}$")
    else:  # torques far inside the bounds: zoom on them instead of drawing a flat line
        ax.text(
            0.01,
            0.02,
            f"$\\pm\\tau_{{max}}$ = {result.tau_max:g} N m is off this scale",
            transform=ax.transAxes,
            fontsize=7,
            color="r",
        )
    _grasp_lines(ax, result)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("torque on joint 2 [N m]")
    ax.set_title("Torque applied on joint 2" + suffix)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(out_dir / "torque.png")
    fig.savefig(written[-1])
    return written


def write_animation(result: CosimResult, path: str | Path) -> Path:
    """brachiation.gif: a stick-figure animation, at most GIF_MAX_FRAMES frames at GIF_FPS."""
    from PIL import Image

    path = Path(path)
    params = _plant_model(result)
    n = result.time.size
    frames_idx = np.unique(np.linspace(0, n - 1, min(n, GIF_MAX_FRAMES)).round().astype(int))
    reach = 3.2 * params.l
    x_lo = min(float(np.min(result.x_pivot)), float(np.min(result.x_ee))) - 0.3 * params.l
    x_hi = max(float(np.max(result.x_pivot)), float(np.max(result.target_x))) + 0.3 * params.l
    y_lo, y_hi = -reach, 0.4 * params.l
    # The figure takes the scene's aspect, so equal axes leave no white band around it.
    width = 5.0
    height = min(max(width * (y_hi - y_lo) / (x_hi - x_lo), 1.5), 6.0)
    fig = _new_figure(width, height)
    fig.set_dpi(72)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.axhline(0.0, color="k", lw=1.5)
    targets = np.unique(np.round(result.target_x, 9))
    ax.plot(targets, np.zeros_like(targets), "r*", ms=9)
    (arms,) = ax.plot([], [], "-o", color="C0", lw=2.0, ms=3)
    (body,) = ax.plot([], [], "-", color="C1", lw=4.0)
    (trace,) = ax.plot([], [], "-", color="C0", lw=0.6, alpha=0.5)
    label = ax.text(0.02, 0.04, "", transform=ax.transAxes, fontsize=8)
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_aspect("equal")  # the figure already has the scene's aspect (within the clamp)
    ax.set_axis_off()
    # A scale bar of one link length, lower right.
    bar_x = x_hi - 0.15 * params.l - params.l
    bar_y = y_lo + 0.15 * params.l
    ax.plot([bar_x, bar_x + params.l], [bar_y, bar_y], "k-", lw=2)
    ax.text(bar_x + 0.5 * params.l, bar_y + 0.05 * params.l, f"{params.l:g} m", ha="center",
            va="bottom", fontsize=8)
    images = []
    with progress.bar(len(frames_idx), "animation", "frame") as drawn:
        for k in frames_idx:
            pts = _world_endpoints(result, int(k), params)
            arms.set_data(pts[:3, 0], pts[:3, 1])
            body.set_data(pts[3:, 0], pts[3:, 1])
            trace.set_data(result.x_ee[: k + 1], result.y_ee[: k + 1])
            label.set_text(f"t = {result.time[k]:.2f} s   grasps {int(result.grasp_count[k])}")
            fig.canvas.draw()
            rgba = np.asarray(fig.canvas.buffer_rgba())
            images.append(Image.fromarray(rgba[..., :3]).quantize(colors=32))
            drawn.update()
    images[0].save(
        path,
        save_all=True,
        append_images=images[1:],
        duration=int(1000 / GIF_FPS),
        loop=0,
        optimize=True,
    )
    return path


def verdict(metrics: dict[str, Any]) -> str:
    """One line: the run's success, or the first criterion it missed and by how much."""
    criterion = metrics["success_criterion"]
    distance, speed = criterion["distance_m"], criterion["speed_m_s"]
    wanted = int(criterion.get("cycles", 0))
    grasps = metrics["grasps"]
    if metrics["success"]:
        if wanted:
            return f"success: {wanted} of {wanted} grasps on target and slow"
        return "success: the gripper came within the criterion"
    for grasp in grasps[: wanted or len(grasps)]:
        if not grasp["success"]:
            found = grasp["gripper_speed_m_s"]
            found_text = "n/a" if found is None or not math.isfinite(found) else f"{found:.3f}"
            return (
                f"FAILED: grasp {grasp['index']} at {grasp['time_s']:.3f} s, "
                f"{1000 * grasp['target_distance_m']:.1f} mm from the target "
                f"(limit {1000 * distance:g} mm), {found_text} m/s (limit {speed:g} m/s)"
            )
    if not wanted:
        return (
            f"FAILED: the gripper never came within {1000 * distance:g} mm of the target at "
            f"<= {speed:g} m/s (closest {1000 * metrics['min_target_distance_m']:.1f} mm)"
        )
    if len(grasps) < wanted:
        return f"FAILED: {len(grasps)} of {wanted} grasps before the end of the run"
    if metrics["torque_violations"]:
        return f"FAILED: {metrics['torque_violations']} samples beyond the torque bound"
    if metrics["joint_violations"]:
        return (
            f"FAILED: {metrics['joint_violations']} samples with a joint beyond +-pi "
            f"(up to {metrics['max_abs_theta_rad']:.3f} rad)"
        )
    return "FAILED"


def summary_table(
    metrics: dict[str, Any], extra_rows: list[tuple[str, str]] | None = None
) -> str:
    """A short plain-text table of the main metrics, the verdict first, ``extra_rows`` last."""
    step = metrics["controller_step_ms"]
    rows = [("result", verdict(metrics))]
    for grasp in metrics["grasps"]:
        speed = grasp["gripper_speed_m_s"]
        speed_text = "n/a" if speed is None or not math.isfinite(speed) else f"{speed:.3f} m/s"
        rows.append(
            (
                f"grasp {grasp['index']}",
                f"t {grasp['time_s']:.3f} s, {grasp['target_distance_m']:.4f} m from target, "
                f"{speed_text}, {'ok' if grasp['success'] else 'FAIL'}",
            )
        )
    if not metrics["grasps"]:
        # Without grasps the sampled trajectory is all there is to judge by.
        rows += [
            ("min distance to target", f"{metrics['min_target_distance_m']:.4f} m"),
            ("  at time", f"{metrics['time_of_min_distance_s']:.2f} s"),
            ("  gripper speed there", f"{metrics['gripper_speed_at_min_m_s']:.3f} m/s"),
        ]
    rows += [
        ("max |u|", f"{metrics['max_abs_u_Nm']:.3f} N m (bound {metrics['tau_max_Nm']:g})"),
        ("energy input", f"{metrics['energy_input_J']:.4f} J"),
        ("constraint violations", str(metrics["constraint_violations"])),
        ("QP failures", str(metrics["qp_failures"])),
        (
            "controller step",
            f"p50 {step['p50']:.3f} ms, p99 {step['p99']:.3f} ms, p99.9 {step['p99.9']:.3f} ms, "
            f"max {step['max']:.3f} ms",
        ),
        (
            "deadline",
            f"{metrics['deadline_misses']} of {metrics['samples']} samples over "
            f"{1e3 * metrics['deadline_s']:g} ms (actuation delay {metrics['actuation_delay']})",
        ),
        (
            "loop wall time",
            f"{metrics['wall_time_s']:.3f} s for {metrics['simulated_time_s']:.2f} s simulated",
        ),
        *(extra_rows or []),
    ]
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def write_estimate_figure(
    estimate: dict[str, Any], plant: dict[str, float], path: str | Path
) -> Path:
    """``estimate.png``: the controller's estimate of each plant parameter over the run.

    One panel per parameter: the estimate after each update with its one-sigma band, the
    nominal value the controller started from, and the plant's true value (``plant``, the
    FMU's parameters), all divided by the nominal value (frictions in N m s/rad as they are,
    since their nominal may be near zero).
    """
    history = estimate["history"]
    names = list(estimate["nominal"])
    fig = _new_figure(9.0, 5.0)
    times = np.array([0.0] + [h["time_s"] for h in history])
    for index, name in enumerate(names):
        ax = fig.add_subplot(2, (len(names) + 1) // 2, index + 1)
        nominal = estimate["nominal"][name]
        friction = name.startswith("fv")
        scale = 1.0 if friction else nominal
        means = np.array([nominal] + [h["parameters"][name] for h in history]) / scale
        stds = np.array([np.nan] + [h["std"][name] for h in history]) / scale
        ax.fill_between(times, means - stds, means + stds, color="C0", alpha=0.25, lw=0)
        ax.plot(times, means, "C0.-", label="estimate")
        ax.axhline(nominal / scale, color="0.5", ls=":", label="model")
        if name in plant:
            ax.axhline(plant[name] / scale, color="C3", ls="--", label="plant")
        ax.set_title(name + (" (N m s/rad)" if friction else " / nominal"), fontsize=9)
        ax.tick_params(labelsize=8)
        if index == 0:
            ax.legend(fontsize=7)
    fig.supxlabel("time (s)", fontsize=9)
    fig.suptitle("Estimate of the plant's parameters", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


#: Every file a run may write into its output folder. A new run replaces all of them: what it
#: does not write this time (the GIF of an earlier ``--animate`` run, say) is removed.
RUN_FILES = (
    "trajectory.csv", "metrics.json", "joints.png", "xy.png", "torque.png", "estimate.png",
    "brachiation.gif",
)


def write_outputs(
    result: CosimResult,
    metrics: dict[str, Any],
    out_dir: str | Path,
    *,
    animate: bool = False,
    title: str = "",
) -> list[Path]:
    """Write trajectory.csv, metrics.json, the figures (and the GIF) to ``out_dir``.

    Whole or not at all: everything is written into a staging folder inside ``out_dir``
    first, then moved into place with metrics.json last (the old one removed first), so a
    metrics.json with ``"complete": true`` always belongs to the files beside it; an
    interruption leaves the previous run's files, or none.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=out_dir))
    try:
        with progress.bar(None, "figures", "file") as files:
            produced = [write_trajectory_csv(result, staging / "trajectory.csv")]
            produced += write_figures(result, staging, title=title)
            estimate = (metrics.get("planning") or {}).get("estimate")
            if estimate and estimate.get("history"):
                produced.append(write_estimate_figure(
                    estimate, metrics["plant_parameters"], staging / "estimate.png"
                ))
            files.update(len(produced))
        if animate:
            produced.append(write_animation(result, staging / "brachiation.gif"))
        produced.append(write_metrics({**metrics, "complete": True}, staging / "metrics.json"))
        names = {p.name for p in produced}
        (out_dir / "metrics.json").unlink(missing_ok=True)
        for name in RUN_FILES:
            if name not in names:
                (out_dir / name).unlink(missing_ok=True)
        written = []
        for path in sorted(produced, key=lambda p: p.name == "metrics.json"):
            written.append(Path(os.replace(path, out_dir / path.name) or out_dir / path.name))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return written
