"""The report's figures, drawn with matplotlib (Agg) from :func:`.study.full_study`'s result.

Each function takes the study (and an output directory), writes one PNG and returns its path.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display; before pyplot is imported
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["draw_all"]

DPI = 110


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def ctrb_singular_values(study: dict, out: Path) -> Path:
    traj = study["trajectory"]
    time = np.asarray(traj["time_s"])
    fd = traj["forward_difference"]
    fig, (ax, ax_rank) = plt.subplots(
        2, 1, figsize=(8, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    sv = np.asarray(fd["ctrb_singular_values"])
    # Singular values far below the rank tolerance are zero to rounding (1e-31 at the start
    # pose); drawn at a floor three decades under the tolerance, they do not squash the axis.
    floor = 1e-3 * float(np.min(fd["ctrb_tolerance"]))
    for i in range(sv.shape[1]):
        ax.semilogy(time, np.maximum(sv[:, i], floor), label=f"$\\sigma_{i + 1}$")
    ax.set_ylim(bottom=0.5 * floor)
    ax.semilogy(time, fd["ctrb_tolerance"], "k--", lw=1, label="rank tolerance")
    ax.semilogy(time, fd["pbh_weakest_sigma"], "k:", lw=1.2, label="weakest PBH (relative)")
    ax.set_ylabel("singular value (scaled units)")
    ax.set_title("Controllability matrix of (A(k), B(k)), forward difference, scaled")
    ax.legend(ncol=4, fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax_rank.step(time, fd["ctrb_rank"], where="post", label="forward difference")
    ax_rank.step(time, traj["zoh"]["ctrb_rank"], "--", where="post", label="ZOH")
    ax_rank.set_ylim(-0.2, 6.5)
    ax_rank.set_ylabel("rank")
    ax_rank.set_xlabel("time (s)")
    ax_rank.legend(fontsize=8)
    ax_rank.grid(True, alpha=0.3)
    return _save(fig, out / "ctrb_singular_values.png")


def gramian_eigenvalues(study: dict, out: Path) -> Path:
    gram = study["gramian"]
    T = study["trajectory"]["sample_time_s"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, key, title in (
        (axes[0], "from_start", "from the first sample"),
        (axes[1], "from_fastest", "from the fastest sample"),
    ):
        part = gram[key]
        horizon = np.asarray(part["horizon"])
        eig = np.asarray(part["eigenvalues"], dtype=float)
        for i in range(eig.shape[1]):
            values = np.where(eig[:, i] > 0, eig[:, i], np.nan)
            ax.loglog(horizon, values, label=f"$\\lambda_{i + 1}$")
        ax.axvline(2, color="k", ls=":", lw=1, label="N = 2 (the paper)")
        start_time = part["start_index"] * T
        ax.set_title(f"W_N {title} (t = {start_time:.2f} s)", fontsize=10)
        ax.set_xlabel("horizon N (samples)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("eigenvalue of W_N (scaled units)")
    axes[0].set_ylim(1e-18, None)
    axes[1].legend(fontsize=8)
    return _save(fig, out / "gramian_eigenvalues.png")


def equilibria_eigenvalues(study: dict, out: Path) -> Path:
    points = [*study["equilibria"][:8], study["start_pose"]]
    fig, axes = plt.subplots(3, 3, figsize=(10, 9))
    for ax, point in zip(axes.ravel(), points, strict=True):
        eig = np.asarray(point["eigenvalues"])
        ax.plot(eig.real, eig.imag, "x", ms=8, label="open loop (1/s)")
        weak = point["pbh_continuous"][0]["eigenvalue"]
        ax.plot(weak[0], weak[1], "o", mfc="none", ms=14, color="r", label="weakest PBH")
        ax.axvline(0, color="k", lw=0.8)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_title(point["name"], fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("Re s (1/s)")
    for ax in axes[:, 0]:
        ax.set_ylabel("Im s (1/s)")
    return _save(fig, out / "equilibria_eigenvalues.png")


def lqr_eigenvalues(study: dict, out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 5.5))
    angle = np.linspace(-0.25, 0.25, 200)
    ax.plot(np.cos(angle), np.sin(angle), "k-", lw=1, label="unit circle")
    for i, point in enumerate(study["equilibria"][:8]):
        lqr = point["lqr"]
        if lqr["closed_loop_eigenvalues"] is None:
            continue
        z = np.asarray(lqr["closed_loop_eigenvalues"])
        ax.plot(z.real, z.imag, ".", ms=7, color=f"C{i}", label=point["name"][:34])
    ax.set_xlabel("Re z")
    ax.set_ylabel("Im z")
    ax.set_title("Discrete LQR (Q = I, R = 1, scaled): closed-loop eigenvalues", fontsize=10)
    ax.legend(fontsize=6)
    ax.grid(True, alpha=0.3)
    return _save(fig, out / "lqr_closed_loop.png")


def linearization_comparison(study: dict, out: Path) -> Path:
    comparison = study["linearization_comparison"]
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for key, values in comparison.per_sample.items():
        ax.semilogy(comparison.time, np.maximum(values, 1e-17), ".-", ms=3, label=key)
    ax.axhline(1e-6, color="k", ls="--", lw=1, label="1e-6 (required)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("max |J_a - J_b| / max |J_a|")
    ax.set_title("Three linearizations of f along the trajectory")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, out / "linearization_comparison.png")


def discretization_error(study: dict, out: Path) -> Path:
    part = study["discretization_comparison"]
    rows = part["rows"]
    T = np.array([r["sample_time_s"] for r in rows])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for key, style in (
        ("A_error", "o-"),
        ("B_error", "s-"),
        ("A_relative_error", "o--"),
        ("B_relative_error", "s--"),
    ):
        label = f"{key.replace('_', ' ')} (slope {part['slopes'][key]:.2f})"
        ax.loglog(T, [r[key] for r in rows], style, ms=4, label=label)
    ax.axvline(study["trajectory"]["sample_time_s"], color="k", ls=":", lw=1)
    ax.set_xlabel("sample time T (s)")
    ax.set_ylabel("|forward difference - exact ZOH|_2 (scaled)")
    ax.set_title("Eq. 7 against the exact zero-order hold (max over the trajectory)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, out / "discretization_error.png")


def gripper_reach(study: dict, out: Path) -> Path:
    traj = study["trajectory"]
    time = np.asarray(traj["time_s"])[:-1]
    fig, (ax, ax_n) = plt.subplots(1, 2, figsize=(11, 4))
    fd = traj["two_sample_reach_forward_difference"]
    zoh = traj["two_sample_reach_zoh"]
    thin = np.asarray(zoh["thinnest_half_width_m"])
    ax.semilogy(time, 1e3 * np.asarray(fd["max_reach_m"]), label="farthest, forward difference")
    ax.semilogy(time, 1e3 * np.asarray(zoh["max_reach_m"]), "--", label="farthest, ZOH")
    ax.semilogy(
        time,
        1e3 * np.where(thin > 0, thin, np.nan),
        ":",
        label="thinnest half-width, ZOH",
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("gripper displacement (mm)")
    ax.set_title("What 2 samples with |du| <= tau_max can do to the gripper", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    for key, style in (
        ("forward_difference", "o-"),
        ("zoh", "s-"),
        ("forward_difference_from_fastest", "o--"),
        ("zoh_from_fastest", "s--"),
    ):
        rows = study["gripper_reach"][key]["rows"]
        reach = np.array([r["max_reach_m"] for r in rows]) * 1e3
        ax_n.loglog(
            [r["horizon"] for r in rows],
            np.where(reach > 0, reach, np.nan),  # eq. 7 cannot move the gripper in 1 sample
            style,
            label=key.replace("_", " ").replace("forward difference", "eq. 7"),
        )
    ax_n.set_xlabel("horizon N (samples)")
    ax_n.set_ylabel("gripper displacement (mm)")
    ax_n.set_title("Farthest reach against the horizon", fontsize=10)
    ax_n.legend(fontsize=8)
    ax_n.grid(True, which="both", alpha=0.3)
    return _save(fig, out / "gripper_reach.png")


def equilibrium_family(study: dict, out: Path) -> Path:
    family = study["equilibrium_family"]
    phi = np.degrees(np.asarray(family["body_angle_rad"]))
    fig, (ax, ax_u) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, branch in family["branches"].items():
        ax.semilogy(phi, branch["pbh_weakest_sigma"], label=label)
    ax.set_ylabel("weakest PBH sigma (relative)")
    ax.set_title("Equilibria with the body held by a constant torque")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    first = next(iter(family["branches"].values()))
    ax_u.plot(phi, first["torque_Nm"])
    ax_u.set_ylabel("holding torque u (N m)")
    ax_u.set_xlabel("absolute body angle phi = theta1 + theta2 (deg)")
    ax_u.grid(True, alpha=0.3)
    return _save(fig, out / "equilibrium_family.png")


def draw_all(study: dict, out: Path) -> dict[str, Path]:
    """Every figure of the report, written to ``out``; returns file stem -> path."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        function(study, out)
        for function in (
            ctrb_singular_values,
            gramian_eigenvalues,
            gripper_reach,
            equilibria_eigenvalues,
            lqr_eigenvalues,
            equilibrium_family,
            linearization_comparison,
            discretization_error,
        )
    ]
    return {path.stem: path for path in paths}
