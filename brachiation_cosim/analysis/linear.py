"""Plain functions on linear(ized) pairs (A, B): discretization, controllability, Gramians, LQR.

Conventions used throughout the analysis
----------------------------------------
*Scaling.* Ranks and singular values depend on the units, so every controllability number the
report quotes is computed in scaled coordinates ``x_s = x / x_scale``, ``u_s = u / u_scale``
with ``x_scale = (pi, pi, pi, 10, 10, 10)`` (rad, rad/s: the joint range of eq. 23 and the
order of the largest joint speeds of a swing, see :data:`RATE_SCALE`) and ``u_scale = tau_max``
(30 N m, eq. 22). One unit of scaled input is then full torque, one unit of scaled state is a
half turn or 10 rad/s.

*Rank tolerance.* A numerical rank counts the singular values above
``tol = sigma_max * max(rows, cols) * eps`` (:func:`rank_tolerance`, numpy's default for
``matrix_rank``): the level below which a singular value cannot be told apart from rounding
in double precision. Nothing is called rank-deficient above that level; how *weakly* a
direction is controllable is reported separately through the singular values and the
condition number, never folded into the rank.

*PBH tolerance.* The PBH test evaluates ``[lambda I - A, B]`` at computed eigenvalues, which
carry an error of order ``sqrt(eps) * |A|`` for a double eigenvalue (more for a defective one)
rather than ``eps * |A|``; a mode is called uncontrollable when the smallest singular value
of that matrix is below :data:`PBH_RELATIVE_TOLERANCE` (``sqrt(eps)``, about 1.5e-8) times its
largest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from ..generated import robot_equations as eq
from ..model import STATE_NAMES, RobotParameters

__all__ = [
    "ANGLE_SCALE",
    "RATE_SCALE",
    "PBH_RELATIVE_TOLERANCE",
    "forward_difference",
    "zero_order_hold",
    "state_scale",
    "scale_pair",
    "rank_tolerance",
    "numerical_rank",
    "ControllabilityResult",
    "controllability",
    "ModeTest",
    "pbh_test",
    "weakest_mode",
    "is_stabilizable",
    "ltv_reachability_gramians",
    "GramianSummary",
    "summarize_gramian",
    "gripper_reach_generators",
    "zonotope_extent",
    "Equilibrium",
    "gravity_torques",
    "static_equilibria",
    "torque_equilibrium",
    "LqrResult",
    "dlqr_design",
    "continuous_gramian",
]

#: Scale of the joint angles, rad (the joint range of eq. 23 is [-pi, pi]).
ANGLE_SCALE = math.pi
#: Scale of the joint rates, rad/s: the order of the joint speeds of a swing (the free swing
#: from the start pose peaks at 12 rad/s at joint 1 and 26 rad/s at the relative joints 2, 3),
#: so one scaled unit is "a large speed".
RATE_SCALE = 10.0
#: Relative threshold of the PBH test, see the module docstring.
PBH_RELATIVE_TOLERANCE = math.sqrt(np.finfo(float).eps)



# --- discretization ---------------------------------------------------------------------------


def forward_difference(
    f_x: ArrayLike, f_u: ArrayLike, sample_time: float
) -> tuple[NDArray, NDArray]:
    """The paper's discretization (eq. 7): ``A = I + T f_x``, ``B = T f_u``.

    Parameters
    ----------
    f_x : array, shape (..., n, n)
        Continuous-time state Jacobian, 1/s.
    f_u : array, shape (..., n, m)
        Continuous-time input Jacobian (per unit input per second).
    sample_time : float
        Sampling period T, s.

    Returns
    -------
    A, B : ndarray
        Discrete-time pair, same shapes as the inputs (A dimensionless, B per unit input).
    """
    f_x = np.asarray(f_x, dtype=float)
    f_u = np.asarray(f_u, dtype=float)
    return np.eye(f_x.shape[-1]) + sample_time * f_x, sample_time * f_u


def zero_order_hold(f_x: ArrayLike, f_u: ArrayLike, sample_time: float) -> tuple[NDArray, NDArray]:
    """Exact zero-order-hold discretization through the augmented matrix exponential.

    ``expm(T [[f_x, f_u], [0, 0]]) = [[A, B], [0, I]]`` with ``A = e^{T f_x}`` and
    ``B = int_0^T e^{s f_x} ds f_u`` (the input held constant over the sample).

    Parameters and returns as :func:`forward_difference`; batches over leading axes.
    """
    f_x = np.asarray(f_x, dtype=float)
    f_u = np.asarray(f_u, dtype=float)
    n, m = f_x.shape[-1], f_u.shape[-1]
    batch = np.broadcast_shapes(f_x.shape[:-2], f_u.shape[:-2])
    augmented = np.zeros(batch + (n + m, n + m))
    augmented[..., :n, :n] = f_x
    augmented[..., :n, n:] = f_u
    exponential = scipy.linalg.expm(sample_time * augmented)
    return exponential[..., :n, :n], exponential[..., :n, n:]


# --- scaling and rank -------------------------------------------------------------------------


def state_scale(n_joints: int = 3) -> NDArray:
    """Scale of each state: :data:`ANGLE_SCALE` for angles, :data:`RATE_SCALE` for rates."""
    return np.concatenate([np.full(n_joints, ANGLE_SCALE), np.full(n_joints, RATE_SCALE)])


def scale_pair(
    A: ArrayLike, B: ArrayLike, x_scale: ArrayLike, u_scale: float | ArrayLike
) -> tuple[NDArray, NDArray]:
    """The pair in scaled coordinates ``x_s = x / x_scale``, ``u_s = u / u_scale``.

    ``A_s = S^-1 A S`` and ``B_s = S^-1 B U`` with ``S = diag(x_scale)``, ``U = diag(u_scale)``;
    works for continuous and discrete pairs and batches over leading axes.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    x_scale = np.asarray(x_scale, dtype=float)
    u_scale = np.broadcast_to(np.asarray(u_scale, dtype=float), (B.shape[-1],))
    A_s = A * x_scale[None, :] / x_scale[:, None]
    B_s = B * u_scale[None, :] / x_scale[:, None]
    return A_s, B_s


def rank_tolerance(singular_values: ArrayLike, shape: tuple[int, int]) -> float:
    """``sigma_max * max(shape) * eps``: the rank threshold (see the module docstring)."""
    singular_values = np.asarray(singular_values, dtype=float)
    if singular_values.size == 0:
        return 0.0
    return float(singular_values.max() * max(shape) * np.finfo(float).eps)


def numerical_rank(matrix: ArrayLike) -> tuple[int, NDArray, float]:
    """Rank, singular values (descending) and the tolerance used, for one matrix."""
    matrix = np.asarray(matrix, dtype=float)
    singular_values = np.linalg.svd(matrix, compute_uv=False)
    tol = rank_tolerance(singular_values, matrix.shape)
    return int(np.sum(singular_values > tol)), singular_values, tol


@dataclass(frozen=True)
class ControllabilityResult:
    """Rank test of a controllability matrix [B, AB, ..., A^{n-1} B].

    Attributes
    ----------
    rank : int
        Numerical rank at :attr:`tolerance`.
    singular_values : ndarray
        Singular values of the controllability matrix, descending (scaled units).
    tolerance : float
        The threshold of :func:`rank_tolerance`.
    """

    rank: int
    singular_values: NDArray
    tolerance: float

    @property
    def condition(self) -> float:
        """sigma_max / sigma_min (inf when sigma_min is exactly zero)."""
        smallest = self.singular_values[-1]
        return float(self.singular_values[0] / smallest) if smallest > 0 else math.inf

    @property
    def full_rank(self) -> bool:
        return self.rank == len(self.singular_values)


def controllability(A: ArrayLike, B: ArrayLike) -> ControllabilityResult:
    """Controllability matrix (python-control's ``ctrb``) and its numerical rank.

    Parameters
    ----------
    A : array, shape (n, n)
    B : array, shape (n, m)
        A continuous or discrete pair, preferably scaled (:func:`scale_pair`).
    """
    matrix = control.ctrb(np.asarray(A, dtype=float), np.asarray(B, dtype=float))
    rank, singular_values, tol = numerical_rank(matrix)
    return ControllabilityResult(rank, singular_values[: matrix.shape[0]], tol)


# --- PBH --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModeTest:
    """PBH test of one eigenvalue.

    Attributes
    ----------
    eigenvalue : complex
        Eigenvalue of A (1/s for a continuous pair, dimensionless for a discrete one).
    pbh_sigma_min : float
        Smallest singular value of ``[lambda I - A, B]`` divided by its largest: 0 for an
        uncontrollable mode, small for a weakly controllable one.
    input_cosine : float
        ``|w^H B| / (|w| |B|)`` for the left eigenvector w: how squarely the input pushes on
        the mode (0: not at all, 1: the input acts on this mode only).
    unstable : bool
        Re(lambda) >= 0 (continuous) or |lambda| >= 1 (discrete).
    controllable : bool
        ``pbh_sigma_min > PBH_RELATIVE_TOLERANCE``.
    dominant_states : tuple of str
        Names of the state components that make up most of the mode's right eigenvector
        (largest magnitudes in scaled units, covering at least 80 % of its squared norm).
    pbh_defect : int
        ``n - rank [lambda I - A, B]`` at the PBH threshold: how many independent directions
        of this eigenvalue the input cannot reach (a repeated eigenvalue is listed once per
        copy, each copy with the same defect).
    """

    eigenvalue: complex
    pbh_sigma_min: float
    input_cosine: float
    unstable: bool
    controllable: bool
    dominant_states: tuple[str, ...]
    pbh_defect: int = 0

    def as_dict(self) -> dict:
        return {
            "eigenvalue": [float(self.eigenvalue.real), float(self.eigenvalue.imag)],
            "pbh_sigma_min": self.pbh_sigma_min,
            "input_cosine": self.input_cosine,
            "unstable": self.unstable,
            "controllable": self.controllable,
            "dominant_states": list(self.dominant_states),
            "pbh_defect": self.pbh_defect,
        }


def _dominant(vector: NDArray, names: tuple[str, ...]) -> tuple[str, ...]:
    weights = np.abs(vector) ** 2
    weights = weights / weights.sum()
    order = np.argsort(weights)[::-1]
    chosen, covered = [], 0.0
    for index in order:
        chosen.append(names[index])
        covered += weights[index]
        if covered >= 0.8:
            break
    return tuple(chosen)


def pbh_test(
    A: ArrayLike,
    B: ArrayLike,
    discrete: bool,
    names: tuple[str, ...] = STATE_NAMES,
) -> list[ModeTest]:
    """Popov-Belevitch-Hautus test at every eigenvalue of A.

    Parameters
    ----------
    A : array, shape (n, n)
    B : array, shape (n, m)
        The pair, preferably scaled.
    discrete : bool
        Whether the pair is discrete-time (decides what "unstable" means).
    names : tuple of str
        Names of the state components, for :attr:`ModeTest.dominant_states`.

    Returns
    -------
    list of ModeTest
        One per eigenvalue (complex pairs appear twice), sorted by ``pbh_sigma_min``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    eigenvalues, left, right = scipy.linalg.eig(A, left=True, right=True)
    b_norm = np.linalg.norm(B)
    modes = []
    for index, lam in enumerate(eigenvalues):
        pencil = np.hstack([lam * np.eye(n) - A, B.astype(complex)])
        singular_values = np.linalg.svd(pencil, compute_uv=False)
        relative = float(singular_values[-1] / singular_values[0])
        w = left[:, index]
        cosine = float(np.linalg.norm(w.conj() @ B) / (np.linalg.norm(w) * b_norm))
        unstable = bool(abs(lam) >= 1.0) if discrete else bool(lam.real >= 0.0)
        modes.append(
            ModeTest(
                eigenvalue=complex(lam),
                pbh_sigma_min=relative,
                input_cosine=cosine,
                unstable=unstable,
                controllable=relative > PBH_RELATIVE_TOLERANCE,
                dominant_states=_dominant(right[:, index], names),
                pbh_defect=int(
                    np.sum(singular_values <= PBH_RELATIVE_TOLERANCE * singular_values[0])
                ),
            )
        )
    return sorted(modes, key=lambda mode: mode.pbh_sigma_min)


def weakest_mode(modes: list[ModeTest]) -> ModeTest:
    """The mode with the smallest relative PBH singular value."""
    return min(modes, key=lambda mode: mode.pbh_sigma_min)


def is_stabilizable(modes: list[ModeTest]) -> bool:
    """True when every unstable (or marginal) mode passes the PBH test."""
    return all(mode.controllable for mode in modes if mode.unstable)


# --- reachability Gramians --------------------------------------------------------------------


def ltv_reachability_gramians(A_seq: ArrayLike, B_seq: ArrayLike, horizon: int) -> NDArray:
    """N-step reachability Gramians of ``x(j+1) = A(j) x(j) + B(j) u(j)`` from sample 0.

    ``W_N = sum_{j=0}^{N-1} Phi(N, j+1) B(j) B(j)^T Phi(N, j+1)^T`` with
    ``Phi(N, j+1) = A(N-1) ... A(j+1)``, computed by the recursion
    ``W_{N+1} = A(N) W_N A(N)^T + B(N) B(N)^T`` (``W_0 = 0``). python-control's ``gram`` only
    handles a stable time-invariant system's infinite-horizon Gramian, so this is computed
    directly. ``x(N) - Phi(N, 0) x(0)`` can reach exactly ``range(W_N)``, and with an input
    energy ``sum u^2 <= 1`` the ellipsoid ``{W_N^{1/2} v : |v| <= 1}``.

    Parameters
    ----------
    A_seq : array, shape (K, n, n)
    B_seq : array, shape (K, n, m)
        The pairs of samples 0..K-1 (K >= horizon).
    horizon : int
        Largest N.

    Returns
    -------
    ndarray, shape (horizon, n, n)
        ``W_1 ... W_horizon``.
    """
    A_seq = np.asarray(A_seq, dtype=float)
    B_seq = np.asarray(B_seq, dtype=float)
    if horizon < 1 or horizon > len(A_seq):
        raise ValueError(f"horizon must be in [1, {len(A_seq)}], got {horizon}")
    n = A_seq.shape[-1]
    gramians = np.empty((horizon, n, n))
    current = np.zeros((n, n))
    for step in range(horizon):
        current = A_seq[step] @ current @ A_seq[step].T + B_seq[step] @ B_seq[step].T
        current = 0.5 * (current + current.T)  # keep it symmetric against rounding drift
        gramians[step] = current
    return gramians


@dataclass(frozen=True)
class GramianSummary:
    """Eigenvalues (descending), numerical rank and condition of a Gramian."""

    eigenvalues: NDArray
    rank: int
    condition: float


def summarize_gramian(gramian: ArrayLike) -> GramianSummary:
    """Eigenvalues, rank (at :func:`rank_tolerance`) and condition number of a Gramian."""
    gramian = np.asarray(gramian, dtype=float)
    eigenvalues = np.sort(np.clip(np.linalg.eigvalsh(gramian), 0.0, None))[::-1]
    tol = rank_tolerance(eigenvalues, gramian.shape)
    rank = int(np.sum(eigenvalues > tol))
    condition = float(eigenvalues[0] / eigenvalues[-1]) if eigenvalues[-1] > 0 else math.inf
    return GramianSummary(eigenvalues, rank, condition)


def gripper_reach_generators(
    A_seq: ArrayLike, B_seq: ArrayLike, jacobian: ArrayLike, horizon: int, input_bound: float
) -> NDArray:
    """Gripper displacements that each input of an N-step horizon can cause, m.

    To first order, the gripper moves by ``J dtheta(N)`` where ``dtheta(N)`` is the angle part
    of ``sum_j Phi(N, j+1) B(j) du(j)``; with ``|du(j)| <= input_bound`` the reachable
    displacements form the zonotope ``{G v : |v_j| <= 1}`` with generators
    ``G[:, j] = input_bound * J Phi(N, j+1) B(j)[:3]`` (single input).

    Parameters
    ----------
    A_seq, B_seq : arrays, shapes (K, 6, 6) and (K, 6, 1)
        Unscaled discrete pairs (rad, rad/s, N m) from the current sample on.
    jacobian : array, shape (2, 3)
        Gripper Jacobian at the current sample, m/rad.
    horizon : int
        N.
    input_bound : float
        Bound on each input deviation, N m.

    Returns
    -------
    ndarray, shape (2, horizon)
    """
    A_seq = np.asarray(A_seq, dtype=float)
    B_seq = np.asarray(B_seq, dtype=float)
    jacobian = np.asarray(jacobian, dtype=float)
    generators = np.empty((2, horizon))
    transition = np.eye(A_seq.shape[-1])  # Phi(N, j+1), built backwards from j = N-1
    for j in range(horizon - 1, -1, -1):
        generators[:, j] = input_bound * (jacobian @ (transition @ B_seq[j][:, 0])[:3])
        transition = transition @ A_seq[j]
    return generators


def zonotope_extent(generators: ArrayLike, n_directions: int = 720) -> tuple[float, float]:
    """Largest and smallest half-width of a planar zonotope ``{G v : |v_j| <= 1}``, m.

    The support function along a unit direction d is ``sum_j |d . g_j|``; its maximum over d is
    the farthest reach, its minimum the half-width in the thinnest direction (0 when all
    generators are parallel). Evaluated on ``n_directions`` directions over a half turn (the
    support function is even), a 0.25 degree grid: the maximum is then exact to a relative
    1 - cos(0.125 deg) < 3e-6.
    """
    generators = np.asarray(generators, dtype=float)
    angles = np.linspace(0.0, math.pi, n_directions, endpoint=False)
    directions = np.stack([np.cos(angles), np.sin(angles)])
    support = np.abs(directions.T @ generators).sum(axis=1)
    # The minimum width of a zonotope is attained normal to one of its generators.
    normals = np.stack([-generators[1], generators[0]])
    lengths = np.linalg.norm(normals, axis=0)
    if np.any(lengths > 0):
        normals = normals[:, lengths > 0] / lengths[lengths > 0]
        smallest = float(np.abs(normals.T @ generators).sum(axis=1).min())
    else:
        smallest = 0.0
    return float(support.max()), min(smallest, float(support.min()))


# --- equilibria -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Equilibrium:
    """An equilibrium of the robot: the state at rest and the constant torque holding it.

    Attributes
    ----------
    name : str
        Description of the pose.
    state : ndarray, shape (6,)
        theta (rad, relative angles wrapped to [-pi, pi)) and zero rates.
    torque : float
        Constant motor torque at joint 2, N m.
    """

    name: str
    state: NDArray
    torque: float


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def gravity_torques(theta: ArrayLike, params: RobotParameters) -> NDArray:
    """G(theta), the gravity load at joints 1..3, N m (the bias forces at zero rates)."""
    theta = np.asarray(theta, dtype=float)
    return eq.bias_forces(params.physical, theta, np.zeros(3))


def static_equilibria(params: RobotParameters) -> list[Equilibrium]:
    """The eight equilibria with zero torque: every link vertical.

    At rest ``G(theta) = P u``; with u = 0 all three gravity torques vanish. ``g3 = 0`` needs
    arm 3 vertical (``theta1 + theta3 = +-pi/2``), ``g2 = 0`` the body vertical
    (``theta1 + theta2 = +-pi/2``), and then ``g1 = (m1/2 + m2 + m3) g l cos(theta1) = 0`` arm 1
    vertical. Each link points down (-pi/2) or up (+pi/2): 2^3 poses.
    """
    equilibria = []
    for arm1 in (-math.pi / 2, math.pi / 2):
        for body in (-math.pi / 2, math.pi / 2):
            for arm3 in (-math.pi / 2, math.pi / 2):
                theta = np.array([arm1, _wrap(body - arm1), _wrap(arm3 - arm1)])
                words = [
                    f"{label} {'down' if angle < 0 else 'up'}"
                    for label, angle in (("arm 1", arm1), ("body", body), ("arm 3", arm3))
                ]
                name = ", ".join(words)
                if arm1 < 0 and body < 0 and arm3 < 0:
                    name = "hanging (" + name + ")"
                equilibria.append(Equilibrium(name, np.concatenate([theta, np.zeros(3)]), 0.0))
    return equilibria


def torque_equilibrium(
    body_angle: float,
    params: RobotParameters,
    arm1_branch: int = -1,
    arm3_up: bool = False,
) -> Equilibrium:
    """The equilibrium with the body held at an absolute angle by a constant torque.

    With joint 2 actuated, a constant torque ``u = g2 = m2 g l cos(phi) / 2`` holds the body at
    any absolute angle ``phi = theta1 + theta2``; joint 3 is passive, so arm 3 must hang or
    stand vertical (``g3 = 0``), and joint 1 needs
    ``(m1/2 + m2 + m3) cos(theta1) + (m2/2) cos(phi) = 0``, which always has the two solutions
    ``theta1 = +-arccos(...)`` because ``m2/2 < m1/2 + m2 + m3``. This is a one-parameter family
    (in phi) of equilibria with ``|u| <= m2 g l / 2`` (4.9 N m with the defaults), containing the
    eight static ones at ``cos(phi) = 0``.

    Parameters
    ----------
    body_angle : float
        phi, rad from +x.
    params : RobotParameters
    arm1_branch : int
        -1 for ``theta1 = -arccos(...)`` (arm 1 below the line), +1 for the upper branch.
    arm3_up : bool
        Arm 3 pointing up (+pi/2) instead of down (-pi/2).
    """
    ratio = -(params.m2 / 2) * math.cos(body_angle) / (params.m1 / 2 + params.m2 + params.m3)
    theta1 = arm1_branch * math.acos(ratio)
    arm3 = math.pi / 2 if arm3_up else -math.pi / 2
    theta = np.array([theta1, _wrap(body_angle - theta1), _wrap(arm3 - theta1)])
    torque = params.m2 * params.g * params.l * math.cos(body_angle) / 2
    name = (
        f"body held at {math.degrees(body_angle):.0f} deg, arm 1 "
        f"{'below' if arm1_branch < 0 else 'above'} the line, arm 3 {'up' if arm3_up else 'down'}"
    )
    return Equilibrium(name, np.concatenate([theta, np.zeros(3)]), torque)


# --- LQR and Gramians of time-invariant pairs -------------------------------------------------


@dataclass(frozen=True)
class LqrResult:
    """A discrete LQR design (python-control's ``dlqr``) and its check.

    Attributes
    ----------
    gain : ndarray, shape (m, n) or None
        ``u_s = -K x_s`` in scaled units; None when the design failed.
    closed_loop_eigenvalues : ndarray or None
        Eigenvalues of ``A - B K``.
    spectral_radius : float
        Largest closed-loop eigenvalue magnitude (must be < 1); nan when the design failed.
    message : str
        Empty, or why the design failed.
    """

    gain: NDArray | None
    closed_loop_eigenvalues: NDArray | None
    spectral_radius: float
    message: str = ""

    @property
    def stable(self) -> bool:
        return self.gain is not None and self.spectral_radius < 1.0


def dlqr_design(
    A: ArrayLike, B: ArrayLike, state_weight: ArrayLike | None = None, input_weight: float = 1.0
) -> LqrResult:
    """Discrete LQR on a (scaled) pair, with the closed-loop eigenvalues as a check.

    The default weights are identities in scaled units (``Q = I``, ``R = 1``): a half turn of
    error costs as much as full torque. A pair that is not stabilizable has no stabilizing
    Riccati solution; the failure is returned, not raised.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    Q = np.eye(A.shape[0]) if state_weight is None else np.asarray(state_weight, dtype=float)
    R = np.atleast_2d(input_weight)
    try:
        # scipy's DARE solver whether or not slycot is installed: same numbers everywhere.
        gain, _, closed = control.dlqr(A, B, Q, R, method="scipy")
    except (ValueError, ArithmeticError, np.linalg.LinAlgError, control.ControlArgument) as exc:
        return LqrResult(None, None, math.nan, " ".join(str(exc).split()))
    gain = np.asarray(gain)
    closed = np.linalg.eigvals(A - B @ gain)  # recomputed: the check should not trust dlqr
    return LqrResult(gain, closed, float(np.abs(closed).max()))


def continuous_gramian(f_x: ArrayLike, f_u: ArrayLike) -> tuple[NDArray | None, str]:
    """Infinite-horizon controllability Gramian of a stable continuous pair.

    Uses python-control's ``gram`` (which needs slycot) and falls back to scipy's Lyapunov
    solver, ``f_x W + W f_x^T + f_u f_u^T = 0``. For an unstable pair the integral diverges:
    returns ``(None, reason)``.

    Returns
    -------
    gramian : ndarray or None
    method : str
        ``"control.gram"``, ``"scipy.linalg.solve_continuous_lyapunov"`` or why none exists.
    """
    f_x = np.asarray(f_x, dtype=float)
    f_u = np.asarray(f_u, dtype=float)
    if np.linalg.eigvals(f_x).real.max() >= 0:
        return None, "not asymptotically stable: the infinite-horizon Gramian does not exist"
    system = control.ss(f_x, f_u, np.eye(f_x.shape[0]), np.zeros((f_x.shape[0], f_u.shape[1])))
    try:
        return np.asarray(control.gram(system, "c")), "control.gram"
    except control.ControlSlycot:
        gramian = scipy.linalg.solve_continuous_lyapunov(f_x, -f_u @ f_u.T)
        return gramian, "scipy.linalg.solve_continuous_lyapunov"
