"""The analysis itself: every number of the report, computed from a trajectory.

Each function returns plain dictionaries and arrays (JSON-ready after :func:`to_jsonable`), so
the report, the notebook and the tests use the same numbers. Coordinates and tolerances are
those of :mod:`.linear` (scaled state, rank tolerance ``sigma_max * n * eps``, PBH threshold
``sqrt(eps)``).
"""

from __future__ import annotations

import math
from pathlib import Path

import control
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from ..model import (
    HANGING_STATE,
    PAPER_START_STATE,
    RobotParameters,
    gripper_jacobian,
    gripper_position,
    linearize,
    state_derivative,
)
from ..threads import single_threaded
from . import linear
from .linearizations import compare_linearizations
from .trajectory import Trajectory

__all__ = [
    "linearize_trajectory",
    "discretization_study",
    "trajectory_controllability",
    "gramian_study",
    "gripper_reach_study",
    "analyze_point",
    "equilibria_study",
    "equilibrium_family_study",
    "start_pose_study",
    "full_study",
    "to_jsonable",
    "slowest_swing_samples",
]

#: Sample times of the discretization comparison, s (1e-4 ... 1e-1, four per decade).
DISCRETIZATION_SAMPLE_TIMES = np.logspace(-4, -1, 13)


def to_jsonable(value):
    """Numpy arrays, scalars and complex numbers to lists/floats ([re, im] for complex)."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, complex | np.complexfloating):
        return [float(value.real), float(value.imag)]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        value = float(value)
        return value if math.isfinite(value) else str(value)
    if isinstance(value, linear.ModeTest):
        return to_jsonable(value.as_dict())
    return value


def linearize_trajectory(
    trajectory: Trajectory, params: RobotParameters
) -> tuple[NDArray, NDArray, NDArray]:
    """Analytic ``(f, f_x, f_u)`` at every sample (leading sample axis), N m input."""
    support = trajectory.support_arm
    if np.all(support == support[0]):
        return linearize(
            trajectory.states.T, trajectory.inputs, trajectory.parameters_at(0, params)
        )
    parts = [
        linearize(trajectory.states[i], trajectory.inputs[i], trajectory.parameters_at(i, params))
        for i in range(len(trajectory))
    ]
    return tuple(np.stack([p[k] for p in parts]) for k in range(3))  # type: ignore[return-value]


def slowest_swing_samples(params: RobotParameters, sample_time: float) -> int:
    """Samples in one period of the slowest oscillation at the hanging pose ("a full swing")."""
    _, f_x, _ = linearize(HANGING_STATE, 0.0, params)
    slowest = np.abs(np.linalg.eigvals(f_x).imag)
    slowest = slowest[slowest > 0].min()
    return int(round(2 * math.pi / slowest / sample_time))


# --- discretizations --------------------------------------------------------------------------


def discretization_study(
    f_x: NDArray, f_u: NDArray, sample_times: NDArray = DISCRETIZATION_SAMPLE_TIMES
) -> dict:
    """Forward difference (eq. 7) against the exact ZOH, over sample times.

    For every T, the largest (over the given samples) spectral-norm error of A and B, absolute
    and relative to the ZOH increment (``|A_zoh - I|``, ``|B_zoh|``), and the log-log slopes of
    the absolute errors fitted over T <= 0.01 s (where the leading term dominates).
    The errors are taken in the scaled coordinates of :mod:`.linear`.
    """
    x_scale = linear.state_scale()
    rows = []
    for T in sample_times:
        A_fd, B_fd = linear.forward_difference(f_x, f_u, T)
        A_zoh, B_zoh = linear.zero_order_hold(f_x, f_u, T)
        A_fd, B_fd = linear.scale_pair(A_fd, B_fd, x_scale, 1.0)
        A_zoh, B_zoh = linear.scale_pair(A_zoh, B_zoh, x_scale, 1.0)
        err_A = np.linalg.norm(A_fd - A_zoh, ord=2, axis=(-2, -1))
        err_B = np.linalg.norm(B_fd - B_zoh, ord=2, axis=(-2, -1))
        inc_A = np.linalg.norm(A_zoh - np.eye(6), ord=2, axis=(-2, -1))
        inc_B = np.linalg.norm(B_zoh, ord=2, axis=(-2, -1))
        rows.append(
            {
                "sample_time_s": float(T),
                "A_error": float(err_A.max()),
                "B_error": float(err_B.max()),
                "A_relative_error": float((err_A / inc_A).max()),
                "B_relative_error": float((err_B / inc_B).max()),
            }
        )
    times = np.array([r["sample_time_s"] for r in rows])
    fit = times <= 0.0100001
    slopes = {}
    for key in ("A_error", "B_error", "A_relative_error", "B_relative_error"):
        errors = np.array([r[key] for r in rows])
        slopes[key] = float(np.polyfit(np.log(times[fit]), np.log(errors[fit]), 1)[0])
    return {"rows": rows, "slopes": slopes, "samples": int(np.shape(f_x)[0])}


# --- along the trajectory ---------------------------------------------------------------------


def trajectory_controllability(A_s: NDArray, B_s: NDArray, discrete: bool = True) -> dict:
    """Per sample: ctrb rank, its singular values, and the PBH-weakest mode."""
    ranks, singular_values, tolerances = [], [], []
    weakest_sigma, weakest_eig, weakest_cos, weakest_states = [], [], [], []
    for A, B in zip(A_s, B_s, strict=True):
        result = linear.controllability(A, B)
        ranks.append(result.rank)
        singular_values.append(result.singular_values)
        tolerances.append(result.tolerance)
        mode = linear.weakest_mode(linear.pbh_test(A, B, discrete))
        weakest_sigma.append(mode.pbh_sigma_min)
        weakest_eig.append(mode.eigenvalue)
        weakest_cos.append(mode.input_cosine)
        weakest_states.append("/".join(mode.dominant_states))
    return {
        "ctrb_rank": np.array(ranks),
        "ctrb_singular_values": np.array(singular_values),
        "ctrb_tolerance": np.array(tolerances),
        "pbh_weakest_sigma": np.array(weakest_sigma),
        "pbh_weakest_eigenvalue": np.array(weakest_eig),
        "pbh_weakest_input_cosine": np.array(weakest_cos),
        "pbh_weakest_states": weakest_states,
    }


def gramian_study(A_s: NDArray, B_s: NDArray, start: int, horizon: int) -> dict:
    """Eigenvalues, rank and condition of the LTV reachability Gramians W_1..W_horizon."""
    horizon = min(horizon, len(A_s) - start)
    gramians = linear.ltv_reachability_gramians(A_s[start:], B_s[start:], horizon)
    summaries = [linear.summarize_gramian(w) for w in gramians]
    return {
        "start_index": int(start),
        "horizon": np.arange(1, horizon + 1),
        "eigenvalues": np.array([s.eigenvalues for s in summaries]),
        "rank": np.array([s.rank for s in summaries]),
        "condition": np.array([s.condition for s in summaries]),
    }


def gripper_reach_study(
    A: NDArray,
    B: NDArray,
    states: NDArray,
    params: RobotParameters,
    horizons: tuple[int, ...] = (1, 2, 3, 5, 10, 20),
    start: int = 0,
) -> dict:
    """How far the input can move the free gripper within N samples (unscaled pairs, m).

    With every input deviation ``|du| <= tau_max``: the farthest reach and the thinnest
    half-width of the reachable zonotope of :func:`linear.gripper_reach_generators`; and, for
    an input energy ``sum du^2 <= tau_max^2``, the semi-axes of the ellipse
    ``J W_theta J^T`` (the Gramian mapped through the gripper Jacobian).
    """
    jacobian = gripper_jacobian(states[start, :3], params)
    rows = []
    for N in horizons:
        if start + N > len(A):
            break
        generators = linear.gripper_reach_generators(
            A[start:], B[start:], jacobian, N, params.tau_max
        )
        far, thin = linear.zonotope_extent(generators)
        gramian = linear.ltv_reachability_gramians(A[start:], B[start:], N)[-1]
        mapped = jacobian @ gramian[:3, :3] @ jacobian.T * params.tau_max**2
        axes = np.sqrt(np.clip(np.linalg.eigvalsh(mapped), 0.0, None))[::-1]
        rows.append(
            {
                "horizon": N,
                "max_reach_m": far,
                "thinnest_half_width_m": thin,
                "energy_ellipse_semi_axes_m": axes,
            }
        )
    return {"start_index": int(start), "rows": rows}


def two_sample_reach_along(
    A: NDArray, B: NDArray, states: NDArray, params: RobotParameters
) -> dict:
    """Per sample: farthest gripper reach and thinnest half-width within 2 samples, m."""
    jac = gripper_jacobian(states[:, :3].T, params)  # (2, 3, K)
    far, thin = [], []
    for k in range(len(A) - 1):
        generators = linear.gripper_reach_generators(
            A[k : k + 2], B[k : k + 2], jac[:, :, k], 2, params.tau_max
        )
        a, b = linear.zonotope_extent(generators)
        far.append(a)
        thin.append(b)
    return {"max_reach_m": np.array(far), "thinnest_half_width_m": np.array(thin)}


# --- single points: equilibria and the start pose ---------------------------------------------


def analyze_point(
    name: str, state: NDArray, torque: float, params: RobotParameters, sample_time: float
) -> dict:
    """Everything the report says about one linearization point.

    Continuous pair (f_x, f_u) and its ZOH discretization at ``sample_time``, both scaled:
    eigenvalues, ``control.damp`` (natural frequency, damping), controllability rank and
    singular values (of the discrete pair, the one an MPC uses, and of the continuous pair),
    PBH per eigenvalue with the weakest mode, stabilizability, a discrete LQR design with its
    closed-loop eigenvalues, and the infinite-horizon Gramian when the pair is stable.
    """
    f, f_x, f_u = linearize(state, torque, params)
    x_scale = linear.state_scale()
    Fs, Gs = linear.scale_pair(f_x, f_u, x_scale, params.tau_max)
    A, B = linear.zero_order_hold(f_x, f_u, sample_time)
    As, Bs = linear.scale_pair(A, B, x_scale, params.tau_max)
    system = control.ss(Fs, Gs, np.eye(6), np.zeros((6, 1)))
    wn, zeta, poles = control.damp(system, doprint=False)
    discrete = linear.controllability(As, Bs)
    continuous = linear.controllability(Fs, Gs)
    modes_d = linear.pbh_test(As, Bs, discrete=True)
    modes_c = linear.pbh_test(Fs, Gs, discrete=False)
    weakest = linear.weakest_mode(modes_d)
    lqr = linear.dlqr_design(As, Bs)
    gramian, gram_method = linear.continuous_gramian(Fs, Gs)
    eigenvalues = np.linalg.eigvals(f_x).astype(complex)  # [re, im] in JSON even when real
    order = np.lexsort((eigenvalues.imag, eigenvalues.real))
    return {
        "name": name,
        "state": state,
        "torque_Nm": torque,
        "residual_acceleration": float(np.abs(f[3:]).max()),
        "eigenvalues": eigenvalues[order],
        "damping": [
            {"pole": complex(p), "natural_frequency_rad_s": w, "damping_ratio": z}
            for w, z, p in zip(wn, zeta, poles, strict=True)
        ],
        "unstable_eigenvalues": int(np.sum(eigenvalues.real > 0)),
        "ctrb_rank": discrete.rank,
        "ctrb_singular_values": discrete.singular_values,
        "ctrb_tolerance": discrete.tolerance,
        "ctrb_condition": discrete.condition,
        "continuous_ctrb_rank": continuous.rank,
        "continuous_ctrb_singular_values": continuous.singular_values,
        "weakest_mode": weakest.as_dict(),
        "pbh_discrete": [m.as_dict() for m in modes_d],
        "pbh_continuous": [m.as_dict() for m in modes_c],
        "stabilizable": linear.is_stabilizable(modes_d),
        "lqr": {
            "designed": lqr.gain is not None,
            "message": lqr.message,
            "gain": lqr.gain,
            "closed_loop_eigenvalues": None
            if lqr.closed_loop_eigenvalues is None
            else lqr.closed_loop_eigenvalues.astype(complex),
            "spectral_radius": lqr.spectral_radius,
            "stable": lqr.stable,
        },
        "continuous_gramian": {
            "method": gram_method,
            "eigenvalues": None if gramian is None else np.sort(np.linalg.eigvalsh(gramian))[::-1],
        },
    }


def equilibria_study(params: RobotParameters, sample_time: float) -> list[dict]:
    """:func:`analyze_point` at the eight static equilibria and three held-body poses."""
    points = linear.static_equilibria(params)
    points += [
        linear.torque_equilibrium(0.0, params),
        linear.torque_equilibrium(-math.pi / 4, params),
        linear.torque_equilibrium(-3 * math.pi / 4, params),
    ]
    return [analyze_point(e.name, e.state, e.torque, params, sample_time) for e in points]


def equilibrium_family_study(
    params: RobotParameters, sample_time: float, n_angles: int = 73
) -> dict:
    """The held-body family over the body angle: controllability and instability per branch."""
    angles = np.linspace(-math.pi, math.pi, n_angles)
    branches = {}
    x_scale = linear.state_scale()
    for arm1_branch in (-1, 1):
        for arm3_up in (False, True):
            label = (
                f"arm 1 {'below' if arm1_branch < 0 else 'above'}, arm 3 "
                f"{'up' if arm3_up else 'down'}"
            )
            weakest, ranks, unstable, torques = [], [], [], []
            for phi in angles:
                e = linear.torque_equilibrium(phi, params, arm1_branch, arm3_up)
                _, f_x, f_u = linearize(e.state, e.torque, params)
                A, B = linear.zero_order_hold(f_x, f_u, sample_time)
                As, Bs = linear.scale_pair(A, B, x_scale, params.tau_max)
                weakest.append(linear.weakest_mode(linear.pbh_test(As, Bs, True)).pbh_sigma_min)
                ranks.append(linear.controllability(As, Bs).rank)
                unstable.append(int(np.sum(np.linalg.eigvals(f_x).real > 0)))
                torques.append(e.torque)
            weakest = np.array(weakest)
            branches[label] = {
                "pbh_weakest_sigma": weakest,
                "ctrb_rank": np.array(ranks),
                "unstable_eigenvalues": np.array(unstable),
                "torque_Nm": np.array(torques),
                "local_minima": _refine_family_minima(
                    angles, weakest, params, sample_time, arm1_branch, arm3_up
                ),
            }
    return {"body_angle_rad": angles, "branches": branches}


def _family_weakest(
    phi: float, params: RobotParameters, sample_time: float, arm1_branch: int, arm3_up: bool
) -> tuple[linear.ModeTest, linear.Equilibrium]:
    e = linear.torque_equilibrium(phi, params, arm1_branch, arm3_up)
    _, f_x, f_u = linearize(e.state, e.torque, params)
    A, B = linear.zero_order_hold(f_x, f_u, sample_time)
    As, Bs = linear.scale_pair(A, B, linear.state_scale(), params.tau_max)
    return linear.weakest_mode(linear.pbh_test(As, Bs, True)), e


def _refine_family_minima(
    angles: NDArray,
    weakest: NDArray,
    params: RobotParameters,
    sample_time: float,
    arm1_branch: int,
    arm3_up: bool,
) -> list[dict]:
    """Local minima of the weakest PBH sigma over phi, refined between grid neighbours.

    A grid sees only the neighbourhood of a controllability loss at an isolated phi; a
    bounded scalar minimization (xatol 1e-10 rad) within one grid step on either side finds
    how deep the dip goes. Minima at the ends of the grid are skipped (phi wraps around).
    """
    from scipy.optimize import minimize_scalar

    step = angles[1] - angles[0]
    minima = []
    for i in range(1, len(angles) - 1):
        if not (weakest[i] <= weakest[i - 1] and weakest[i] <= weakest[i + 1]):
            continue
        found = minimize_scalar(
            lambda phi: (
                _family_weakest(phi, params, sample_time, arm1_branch, arm3_up)[0].pbh_sigma_min
            ),
            bounds=(angles[i] - step, angles[i] + step),
            method="bounded",
            options={"xatol": 1e-10},
        )
        mode, equilibrium = _family_weakest(found.x, params, sample_time, arm1_branch, arm3_up)
        continuous = np.log(complex(mode.eigenvalue)) / sample_time  # z = exp(s T)
        minima.append(
            {
                "body_angle_rad": float(found.x),
                "state": equilibrium.state,
                "torque_Nm": equilibrium.torque,
                "pbh_sigma_min": mode.pbh_sigma_min,
                "controllable": mode.controllable,
                "unstable": mode.unstable,
                "continuous_eigenvalue": continuous,
                "dominant_states": list(mode.dominant_states),
            }
        )
    return minima


def start_pose_study(params: RobotParameters, sample_time: float) -> dict:
    """The paper's start pose: what the linearization there can and cannot reach.

    At (-pi, 0, 0) every link lies along the line, so the gravity torques have no first-order
    dependence on the angles and f_x reduces to [[0, I], [0, -D^-1 F_v]]. The left null space
    of the controllability matrix is then spanned by ``(fv_i e_i, D e_i)`` for the two
    unactuated joints i = 1, 3: the friction-corrected generalized momenta
    ``p_i + fv_i theta_i``, which the torque at joint 2 cannot change to first order. The
    study computes that null space numerically and compares it with this prediction.
    """
    point = analyze_point(
        "paper start pose (-pi, 0, 0) at rest", PAPER_START_STATE, 0.0, params, sample_time
    )
    _, f_x, f_u = linearize(PAPER_START_STATE, 0.0, params)
    matrix = control.ctrb(f_x, f_u)  # unscaled: the null space is unit-dependent in numbers
    u_svd, singular_values, _ = np.linalg.svd(matrix)
    tol = linear.rank_tolerance(singular_values, matrix.shape)
    rank = int(np.sum(singular_values > tol))
    left_null = u_svd[:, rank:]
    from ..generated import robot_equations as eq

    mass = eq.mass_matrix(params.physical, PAPER_START_STATE[:3])
    friction = np.array([params.fv1, params.fv2, params.fv3])
    predicted = np.stack(
        [np.concatenate([friction[i] * np.eye(3)[i], mass[:, i]]) for i in (0, 2)], axis=1
    )
    # Distance between the subspaces: sines of the principal angles.
    angles = scipy.linalg.subspace_angles(left_null, predicted) if left_null.size else []
    # What full torque does to the gripper within 2 samples of eq. 7, the pair frozen here.
    A_fd, B_fd = linear.forward_difference(f_x, f_u, sample_time)
    generators = linear.gripper_reach_generators(
        np.stack([A_fd, A_fd]),
        np.stack([B_fd, B_fd]),
        gripper_jacobian(PAPER_START_STATE[:3], params),
        2,
        params.tau_max,
    )
    point.update(
        {
            "two_sample_reach_m": np.abs(generators).sum(axis=1),
            "acceleration_rad_s2": state_derivative(PAPER_START_STATE, 0.0, params)[3:],
            "gripper_position_m": gripper_position(PAPER_START_STATE[:3], params),
            "gripper_jacobian_m_rad": gripper_jacobian(PAPER_START_STATE[:3], params),
            "unscaled_continuous_ctrb_rank": rank,
            "uncontrollable_left_null_space": left_null.T,
            "predicted_left_null_space": predicted.T,
            "null_space_max_principal_angle_rad": float(np.max(angles)) if len(angles) else None,
        }
    )
    return point


def full_study(
    trajectory: Trajectory, params: RobotParameters, fmu_path: str | Path | None = None
) -> dict:
    """Run every part of the analysis on a trajectory; the report renders this dictionary."""
    # 6x6 and 7x7 matrices: BLAS threads cost far more than they save.
    with single_threaded():
        return _full_study(trajectory, params, fmu_path)


def _full_study(trajectory: Trajectory, params: RobotParameters, fmu_path) -> dict:
    T = trajectory.sample_time
    _, f_x, f_u = linearize_trajectory(trajectory, params)
    x_scale = linear.state_scale()
    A_fd, B_fd = linear.forward_difference(f_x, f_u, T)
    A_zoh, B_zoh = linear.zero_order_hold(f_x, f_u, T)
    A_fd_s, B_fd_s = linear.scale_pair(A_fd, B_fd, x_scale, params.tau_max)
    A_zoh_s, B_zoh_s = linear.scale_pair(A_zoh, B_zoh, x_scale, params.tau_max)
    spread = np.unique(np.linspace(0, len(trajectory) - 1, 25).round().astype(int))
    swing = slowest_swing_samples(params, T)
    fastest = int(np.argmax(np.linalg.norm(trajectory.states[:, 3:], axis=1)))
    return {
        "trajectory": {
            "source": trajectory.source,
            "samples": len(trajectory),
            "sample_time_s": T,
            "time_s": trajectory.time,
            "forward_difference": trajectory_controllability(A_fd_s, B_fd_s),
            "zoh": trajectory_controllability(A_zoh_s, B_zoh_s),
            "two_sample_reach_forward_difference": two_sample_reach_along(
                A_fd, B_fd, trajectory.states, params
            ),
            "two_sample_reach_zoh": two_sample_reach_along(A_zoh, B_zoh, trajectory.states, params),
        },
        "linearization_comparison": compare_linearizations(trajectory, params, fmu_path),
        "discretization_comparison": discretization_study(f_x[spread], f_u[spread]),
        "gramian": {
            "full_swing_samples": swing,
            "from_start": gramian_study(A_fd_s, B_fd_s, 0, swing),
            "from_fastest": gramian_study(A_fd_s, B_fd_s, fastest, swing),
        },
        "gripper_reach": {
            "forward_difference": gripper_reach_study(A_fd, B_fd, trajectory.states, params),
            "zoh": gripper_reach_study(A_zoh, B_zoh, trajectory.states, params),
            "forward_difference_from_fastest": gripper_reach_study(
                A_fd, B_fd, trajectory.states, params, start=fastest
            ),
            "zoh_from_fastest": gripper_reach_study(
                A_zoh, B_zoh, trajectory.states, params, start=fastest
            ),
        },
        "equilibria": equilibria_study(params, T),
        "equilibrium_family": equilibrium_family_study(params, T),
        "start_pose": start_pose_study(params, T),
        "parameters": params.as_dict(),
    }
