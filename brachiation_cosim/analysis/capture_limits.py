"""What physics allows a slow grasp: the acceleration no torque changes, and the best success
a swing permits under measurement noise.

**The free acceleration.** With the arms at rest the shoulder can only accelerate across arm 1,
and the free arm is a passive rod on it, so the free gripper's acceleration lies on one line
whatever the motor, the body, the masses or the friction do
(:func:`brachiation_cosim.model.free_gripper_acceleration`). A grasp slower than the success
speed leaves the arms (nearly) at rest, except at the stretched pose (2 l), where the gripper
can be slow while the arms turn. Short of 2 l, the component across that line points down at
10-12 m/s^2: the gripper *coasts* to the line like a thrown ball, and the motor cannot hold
its height.

**The apex window.** A gripper decelerating at ``a`` that crosses the capture height upward
slower than ``v`` (the success speed) has its apex at most ``v^2 / (2 a)`` above that height:
0.41 mm at 1.8 l, 0.49 mm at 1.6 l (``l = 0.5`` m). The controller must put the apex into that
window, which needs the gripper's height at the grasp known to a fraction of it.

**The information bound.** How well can the height be known? The swing starts at rest at a
known pose; the unknowns are the seven parameters the estimator learns (prior
:data:`~brachiation_cosim.controllers.estimation.PRIOR_STD_FRACTION`); every sample measures
the six states with Gaussian noise. The Cramér-Rao bound on the final height is

    sigma_h^2 = c S_N I^-1 S_N^T c^T,   I = P0^-1 + sum_k S_k^T R^-1 S_k,

with ``S_k = dx_k / dp`` along the swing (forward differences of the RK4 rollout under the
swing's torques), ``R`` the measurement covariance, ``P0`` the prior and ``c`` the gradient
of the gripper's height. No estimator does better to first order. Even if the controller
could then place the apex exactly where it believes it to be, up to the grasp itself, the
success probability is at most ``2 Phi(w / (2 sigma_h)) - 1`` (apex aimed at the middle of
the window ``w``): the **success bound**. It is optimistic (the last samples leave no time to
act), so a controller that falls below it may still be improved, but none exceeds it; the
bound from the measurements up to k samples before the grasp is what a controller that
loses its authority over the apex k samples early can reach.

``brachiation-cosim limits`` writes these numbers for the spacings it is given, on the swings
the ``grasp_window`` controller plans for the nominal model.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import model
from ..model import RobotParameters

__all__ = [
    "CaptureWindow",
    "capture_window",
    "height_information",
    "height_std_bound",
    "success_bound",
    "capture_limits",
    "configure_parser",
    "command",
]

#: The success bound is also given from the measurements up to this many samples before the
#: grasp: what a controller that loses its authority over the apex that early can use.
LOST_AUTHORITY_SAMPLES = (5, 10, 20)
#: Relative step of the forward differences of the rollout in the parameters (the rollout
#: is smooth; 1e-6 keeps the truncation and the rounding error below 1e-6 relative).
DIFFERENCE_STEP = 1e-6


@dataclass(frozen=True)
class CaptureWindow:
    """The free gripper's acceleration at the grasp pose of one spacing.

    Attributes
    ----------
    spacing_m : float
        Distance of the grasp from the pivot along the line, m.
    theta1, theta3 : float
        The grasp pose, shoulder below the line, rad.
    direction : tuple of float
        Unit vector along which the torque moves the gripper's acceleration.
    free_acceleration : tuple of float
        The acceleration's component across ``direction``, m/s^2 (x along the line, y up).
    downward_m_s2 : float
        Its downward part, m/s^2 (0 or less: the motor can hold the gripper's height).
    apex_window_m : float
        How far above the capture height the apex may lie for a crossing slower than the
        success speed, m (``inf`` when nothing pulls the gripper down).
    """

    spacing_m: float
    theta1: float
    theta3: float
    direction: tuple[float, float]
    free_acceleration: tuple[float, float]
    downward_m_s2: float
    apex_window_m: float


def capture_window(
    spacing: float,
    params: RobotParameters,
    capture_tolerance: float = 1e-3,
    success_speed: float = 0.1,
) -> CaptureWindow:
    """The free acceleration and the apex window of a grasp ``spacing`` ahead of the pivot.

    Parameters
    ----------
    spacing : float
        m, in (0, 2 l]; at 2 l the pose is the stretched one.
    params : RobotParameters
        The robot (only ``l`` and ``g`` matter).
    capture_tolerance : float
        The FMU's capture height below the line, m.
    success_speed : float
        The grasp criterion's speed, m/s.
    """
    if not 0.0 < spacing <= 2.0 * params.l:
        raise ValueError(f"spacing must lie in (0, 2 l = {2 * params.l} m], got {spacing}")
    theta1, theta3 = model.arm_pose(
        (spacing, -capture_tolerance), params, shoulder_below=True, nearest=True
    )
    direction, free = model.free_gripper_acceleration(theta1, theta3, params)
    downward = float(-free[1])
    window = success_speed**2 / (2.0 * downward) if downward > 1e-9 else math.inf
    return CaptureWindow(
        spacing_m=float(spacing),
        theta1=float(theta1),
        theta3=float(theta3),
        direction=(float(direction[0]), float(direction[1])),
        free_acceleration=(float(free[0]), float(free[1])),
        downward_m_s2=downward,
        apex_window_m=float(window),
    )


def _prior_std(params: RobotParameters) -> tuple[tuple[str, ...], NDArray]:
    from ..controllers.estimation import ESTIMATED_PARAMETERS, parameter_prior

    return ESTIMATED_PARAMETERS, parameter_prior(params)[1]


def _rollout(start: NDArray, torques: NDArray, params: RobotParameters, h: float) -> NDArray:
    from ..controllers.discrete_model import rollout_with_feedback

    n = torques.size
    states, _ = rollout_with_feedback(
        start, np.zeros((6, n + 1)), torques, np.zeros((n, 1, 6)), h, math.inf, params
    )
    return states


def height_information(
    start_state: ArrayLike,
    torques: ArrayLike,
    params: RobotParameters,
    sample_time: float,
) -> tuple[NDArray, NDArray, NDArray]:
    """Sensitivities of a swing to the estimated parameters, for :func:`height_std_bound`.

    Returns
    -------
    sensitivities : ndarray, shape (n + 1, 6, 7)
        dx_k/dp for every sample k of the swing (k = 0 is the known start: zero).
    height_gradient : ndarray, shape (7,)
        d(gripper height at the end)/dp, m per unit of each parameter.
    prior_std : ndarray, shape (7,)
        The prior standard deviations of the parameters.
    """
    start = np.asarray(start_state, dtype=float)
    torques = np.asarray(torques, dtype=float)
    names, prior = _prior_std(params)
    base = _rollout(start, torques, params, sample_time)
    sens = np.empty((base.shape[1], 6, len(names)))
    for j, name in enumerate(names):
        value = getattr(params, name)
        step = DIFFERENCE_STEP * max(abs(value), 1e-2)
        shifted = _rollout(start, torques, replace(params, **{name: value + step}), sample_time)
        sens[:, :, j] = ((shifted - base) / step).T
    jac = model.gripper_jacobian(base[:3, -1], params)
    return sens, jac[1] @ sens[-1, :3, :], prior


def height_std_bound(
    sensitivities: NDArray,
    height_gradient: NDArray,
    prior_std: NDArray,
    angle_std: float,
    rate_std: float,
) -> float:
    """Cramér-Rao bound on the gripper's height at the end of a swing, m (see the module).

    Parameters
    ----------
    sensitivities, height_gradient, prior_std
        From :func:`height_information`.
    angle_std, rate_std : float
        Measurement noise on every sample's angles (rad) and rates (rad/s), > 0.
    """
    if not (angle_std > 0 and rate_std > 0):
        raise ValueError(f"noise must be > 0, got angle {angle_std}, rate {rate_std}")
    weights = np.r_[np.full(3, angle_std**-2), np.full(3, rate_std**-2)]
    info = np.diag(prior_std**-2.0) + np.einsum(
        "kip,i,kiq->pq", sensitivities[1:], weights, sensitivities[1:]
    )
    return float(math.sqrt(height_gradient @ np.linalg.solve(info, height_gradient)))


def success_bound(apex_window: float, height_std: float) -> float:
    """Largest probability that a Gaussian apex error of ``height_std`` (m) stays inside a
    window of ``apex_window`` (m): the apex aimed at its middle."""
    if math.isinf(apex_window):
        return 1.0
    if height_std <= 0.0:
        return 1.0
    return math.erf(apex_window / (2.0 * height_std) / math.sqrt(2.0))


def capture_limits(
    spacings: list[float],
    params: RobotParameters | None = None,
    angle_std: float = 1e-3,
    rate_std: float = 1e-2,
    noise_scales: ArrayLike = (0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0),
) -> list[dict[str, Any]]:
    """The window, the height bound and the success bound per spacing.

    The swing of each spacing is the one the ``grasp_window`` controller plans offline for
    the nominal model from the two-rung start. ``noise_scales`` multiply both noise levels
    for the curve of the success bound against the noise.
    """
    from ..controllers.grasp_window import GraspWindowController, GraspWindowSettings

    params = RobotParameters() if params is None else params
    settings = GraspWindowSettings()
    rows = []
    for spacing in spacings:
        window = capture_window(spacing, params, settings.capture_tolerance)
        start = model.rungs_start_state(spacing, params)
        controller = GraspWindowController(
            params, settings, target_dx=spacing, start_state=start
        )
        torques = controller.offline_torques
        grasp = controller.offline_grasp_sample
        sens, grad, prior = height_information(
            start, torques[:grasp], params, settings.sample_time
        )
        curve = []
        for scale in np.asarray(noise_scales, dtype=float):
            std = height_std_bound(sens, grad, prior, scale * angle_std, scale * rate_std)
            curve.append({
                "angle_std_rad": float(scale * angle_std),
                "rate_std_rad_s": float(scale * rate_std),
                "height_std_m": std,
                "success_bound": success_bound(window.apex_window_m, std),
            })
        std = height_std_bound(sens, grad, prior, angle_std, rate_std)
        # A controller that can no longer move the apex in the last k samples acts on what
        # it knew k samples before the grasp.
        earlier = []
        for k in LOST_AUTHORITY_SAMPLES:
            early = height_std_bound(sens[: sens.shape[0] - k], grad, prior, angle_std,
                                     rate_std)
            earlier.append({
                "samples_before_grasp": k,
                "height_std_m": early,
                "success_bound": success_bound(window.apex_window_m, early),
            })
        rows.append({
            **asdict(window),
            "swing_samples": int(grasp),
            "angle_std_rad": angle_std,
            "rate_std_rad_s": rate_std,
            "height_std_m": std,
            "success_bound": success_bound(window.apex_window_m, std),
            "noise_curve": curve,
            "measured_until": earlier,
        })
    return rows


# --- command line -----------------------------------------------------------------------------


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--spacing", metavar="DX", type=float, action="append",
        help="grasp spacing, m (repeatable; default 2 l, 1.8 l and 1.6 l)",
    )
    parser.add_argument("--noise", type=float, default=1e-3, help="angle noise std, rad")
    parser.add_argument("--noise-rate", type=float, default=1e-2, help="rate noise std, rad/s")
    parser.add_argument("--out", metavar="DIR", default="limits", help="output directory")


def _figure(rows: list[dict[str, Any]], path: Path, angle_std: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for row in rows:
        if math.isinf(row["apex_window_m"]):
            continue
        noise = [c["angle_std_rad"] for c in row["noise_curve"]]
        bound = [100.0 * c["success_bound"] for c in row["noise_curve"]]
        ax.semilogx(noise, bound, "o-", label=f"{row['spacing_m']:g} m")
    ax.axvline(angle_std, color="0.5", ls=":", lw=1)
    ax.axhline(95.0, color="0.7", ls="--", lw=1)
    ax.set_xlabel("angle noise std, rad (rate noise 10x, rad/s)")
    ax.set_ylabel("success bound, %")
    ax.set_ylim(0, 102)
    ax.set_title("Success bound of one swing against the measurement noise")
    ax.legend(title="spacing")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "# Capture limits",
        "",
        "Free acceleration at the grasp pose (shoulder below the line), the apex window of a "
        "crossing slower than the success speed, and the Cramér-Rao bound on the gripper's "
        "height at the grasp from noisy measurements of the planned nominal swing (masses, "
        "length and friction unknown within the estimator's prior). See "
        "`brachiation_cosim/analysis/capture_limits.py`.",
        "",
        "| spacing | free acceleration (x, y) | apex window | height std (bound) "
        "| success bound | the same from measurements until "
        + ", ".join(f"{k}" for k in LOST_AUTHORITY_SAMPLES) + " samples before |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        ax, ay = row["free_acceleration"]
        window = row["apex_window_m"]
        window_text = "none (the motor holds the height)" if math.isinf(window) else (
            f"{1000 * window:.2f} mm"
        )
        lines.append(
            f"| {row['spacing_m']:g} m | ({ax:.2f}, {ay:.2f}) m/s² | {window_text} | "
            f"{1000 * row['height_std_m']:.3f} mm | {100 * row['success_bound']:.1f} % | "
            + ", ".join(f"{100 * e['success_bound']:.1f} %" for e in row["measured_until"])
            + " |"
        )
    return "\n".join(lines) + "\n"


def command(args: argparse.Namespace) -> int:
    params = RobotParameters()
    spacings = args.spacing or [2.0 * params.l, 1.8 * params.l, 1.6 * params.l]
    for name, value in (("--noise", args.noise), ("--noise-rate", args.noise_rate)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number, got {value}")
    for spacing in spacings:
        if not 0.0 < spacing <= 2.0 * params.l:
            raise ValueError(f"--spacing {spacing}: must lie in (0, 2 l = {2 * params.l} m]")
    rows = capture_limits(spacings, params, args.noise, args.noise_rate)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "limits.json").write_text(json.dumps(rows, indent=2, default=str) + "\n")
    text = _markdown(rows)
    (out / "limits.md").write_text(text)
    _figure(rows, out / "success_bound.png", args.noise)
    print(text, end="")
    print(f"wrote {out / 'limits.md'}, limits.json and success_bound.png")
    return 0
