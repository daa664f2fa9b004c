"""The robot's nonlinear model in Python, as the controllers and the analysis use it.

Built on the code generated from :mod:`brachiation_cosim.equations` (see
:mod:`brachiation_cosim.codegen`); this module only adds the linear algebra: solving
``D theta_dd = P u - bias`` (eq. 3 of the paper) and the chain rule for its Jacobians.

The state is ``x = [theta1, theta2, theta3, omega1, omega2, omega3]`` (rad, rad/s), the input
``u`` is the torque at joint 2 (N m). Every function accepts a single state of shape (6,) or a
batch of shape (6, n) (a trajectory), and plain functions over numpy arrays keep no state.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .fmu_variables import STATE_NAMES as STATE_NAMES  # re-exported: the state's order
from .generated import robot_equations as eq

__all__ = [
    "RobotParameters",
    "PAPER_START_STATE",
    "HANGING_STATE",
    "rungs_start_state",
    "state_derivative",
    "joint_accelerations",
    "linearize",
    "gripper_position",
    "gripper_velocity",
    "gripper_jacobian",
    "link_endpoints",
    "mechanical_energy",
    "grasp_transition",
    "arm_pose",
    "free_acceleration_components",
    "free_gripper_acceleration",
]

#: The paper's initial pose (section 4): stretched along the support line, at rest.
PAPER_START_STATE = np.array([-math.pi, 0.0, 0.0, 0.0, 0.0, 0.0])
#: Hanging straight down from the pivot, at rest (a stable equilibrium).
HANGING_STATE = np.array([-math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])


#: The order of :attr:`RobotParameters.physical`: the argument of the generated functions
#: (:data:`brachiation_cosim.equations.PARAMETER_NAMES`) and of the C kernels.
PHYSICAL_NAMES = ("m1", "m2", "m3", "l", "g", "fv1", "fv2", "fv3")


@dataclass(frozen=True)
class RobotParameters:
    """Physical parameters of the robot (SI units).

    The paper gives no masses, length or friction; these defaults are the project's
    assumptions and the FMU's defaults: arms of 1 kg, a body with payload of 2 kg, links of
    0.5 m, light viscous friction in every joint.

    Attributes
    ----------
    m1, m2, m3 : float
        Masses of arm 1 (holding), the body and arm 3 (free), kg.
    l : float
        Length of every link, m.
    g : float
        Gravitational acceleration, m/s^2.
    fv1, fv2, fv3 : float
        Viscous friction coefficients of joints 1..3, N m s/rad.
    tau_max : float
        Torque limit of the motor at joint 2, N m (eq. 22).
    """

    m1: float = 1.0
    m2: float = 2.0
    m3: float = 1.0
    l: float = 0.5  # noqa: E741 - the paper's name
    g: float = 9.81
    fv1: float = 0.01
    fv2: float = 0.01
    fv3: float = 0.01
    tau_max: float = 30.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"parameter {f.name} must be finite, got {value}")
        for name in ("m1", "m2", "m3", "l", "g"):
            if getattr(self, name) <= 0:
                raise ValueError(f"parameter {name} must be positive, got {getattr(self, name)}")
        for name in ("fv1", "fv2", "fv3", "tau_max"):
            if getattr(self, name) < 0:
                raise ValueError(
                    f"parameter {name} must be non-negative, got {getattr(self, name)}"
                )

    def with_estimate(self, **changes: float) -> RobotParameters:
        """A copy with some parameters changed as an estimator holds them: checked as
        :meth:`with_values`, except that the viscous frictions may be negative.

        The estimate of a friction near zero passes below it as often as the measurement
        noise pushes it there, and a filter that clips it at zero biases the other
        parameters (:class:`~brachiation_cosim.controllers.estimation.JointEstimator`).
        A model for the plant or the planner keeps the check.
        """
        friction = {name: changes.get(name, getattr(self, name)) for name in ("fv1", "fv2", "fv3")}
        params = replace(self, **{**changes, **{n: abs(v) for n, v in friction.items()}})
        for name, value in friction.items():
            object.__setattr__(params, name, float(value))  # frozen: past the check
        return params

    @property
    def physical(self) -> tuple[float, ...]:
        """(m1, m2, m3, l, g, fv1, fv2, fv3): the argument of the generated functions."""
        return (self.m1, self.m2, self.m3, self.l, self.g, self.fv1, self.fv2, self.fv3)

    def with_values(self, **changes: float) -> RobotParameters:
        """A copy with some parameters changed (validated)."""
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _split(x: ArrayLike) -> tuple[NDArray, NDArray]:
    x = np.asarray(x, dtype=float)
    if x.shape[0] != 6:
        raise ValueError(f"state must have 6 rows (theta1..3, omega1..3), got shape {x.shape}")
    return x[:3], x[3:]


def _batch_first(a: NDArray, ndim: int) -> NDArray:
    """Move the trailing batch axes of a generated (rows, cols, *batch) array to the front."""
    return np.moveaxis(a, tuple(range(ndim)), tuple(range(-ndim, 0)))


def joint_accelerations(x: ArrayLike, u: ArrayLike, params: RobotParameters) -> NDArray:
    """theta_dd = D^-1 (P u - H - G - F_v omega), rad/s^2, shape (3,) or (3, n)."""
    theta, omega = _split(x)
    if theta.ndim == 1:
        # One state (rollouts call this in a loop): the 3x3 system solved by cofactors in
        # plain floats, ~5x faster than batched np.linalg.solve (D is symmetric positive
        # definite, condition number below 1e3 over the joint range, so this is accurate).
        r0, r1, r2 = (-eq.bias_forces(params.physical, theta, omega)).tolist()
        r1 += float(u)
        (a, b, c), (_, e, f), (_, _, i) = eq.mass_matrix(params.physical, theta).tolist()
        c00, c01, c02 = e * i - f * f, c * f - b * i, b * f - c * e
        c11, c12, c22 = a * i - c * c, b * c - a * f, a * e - b * b
        det = a * c00 + b * c01 + c * c02
        return np.array([
            (c00 * r0 + c01 * r1 + c02 * r2) / det,
            (c01 * r0 + c11 * r1 + c12 * r2) / det,
            (c02 * r0 + c12 * r1 + c22 * r2) / det,
        ])
    mass = _batch_first(eq.mass_matrix(params.physical, theta), 2)
    rhs = -_batch_first(eq.bias_forces(params.physical, theta, omega), 1)
    rhs[..., 1] += np.asarray(u, dtype=float)
    acc = np.linalg.solve(mass, rhs[..., None])[..., 0]
    return np.moveaxis(acc, -1, 0)


def state_derivative(x: ArrayLike, u: ArrayLike, params: RobotParameters) -> NDArray:
    """f(x, u) of eq. 2-3: [omega, theta_dd], shape (6,) or (6, n)."""
    x = np.asarray(x, dtype=float)
    return np.concatenate([x[3:], joint_accelerations(x, u, params)], axis=0)


def linearize(
    x: ArrayLike, u: ArrayLike, params: RobotParameters
) -> tuple[NDArray, NDArray, NDArray]:
    """Analytic Jacobians of f at (x, u) (eq. 4-5 of the paper).

    Returns
    -------
    f : ndarray, shape (6,) or (n, 6)
        f(x, u).
    f_x : ndarray, shape (6, 6) or (n, 6, 6)
        df/dx, 1/s.
    f_u : ndarray, shape (6, 1) or (n, 6, 1)
        df/du, 1/(kg m^2).

    Notes
    -----
    With theta_dd = D^-1 (P u - b): d(theta_dd)/d(theta_k) = -D^-1 (db/dtheta_k +
    dD/dtheta_k theta_dd), d(theta_dd)/d(omega) = -D^-1 db/domega, d(theta_dd)/du = D^-1 P.
    For a batch, the leading axis is the sample (the layout a horizon of QP matrices wants).
    """
    theta, omega = _split(x)
    p = params.physical
    if theta.ndim == 1:
        return _linearize_single(p, theta, omega, float(u))
    mass = _batch_first(eq.mass_matrix(p, theta), 2)
    bias = eq.bias_forces(p, theta, omega)
    dmass = eq.mass_matrix_partials(p, theta)  # (3 k, 9) + batch
    db_dtheta, db_domega = eq.bias_partials(p, theta, omega)
    rhs = -_batch_first(bias, 1)
    rhs[..., 1] += np.asarray(u, dtype=float)
    dmass = _batch_first(dmass, 2).reshape(dmass.shape[2:] + (3, 3, 3))  # [..., k, i, j]
    db_dtheta = _batch_first(db_dtheta, 2).reshape(db_dtheta.shape[2:] + (3, 3))
    db_domega = _batch_first(db_domega, 2).reshape(db_domega.shape[2:] + (3, 3))
    acc = np.linalg.solve(mass, rhs[..., None])[..., 0]
    # Columns: -db/dtheta_k - dD/dtheta_k @ acc, for k = 0..2.
    d_rhs_dtheta = -db_dtheta - np.einsum("...kij,...j->...ik", dmass, acc)
    stacked = np.concatenate(
        [d_rhs_dtheta, -db_domega, np.eye(3)[..., 1:2] * np.ones(mass.shape[:-2] + (1, 1))],
        axis=-1,
    )
    solved = np.linalg.solve(mass, stacked)  # [..., 3, 7]
    batch = mass.shape[:-2]
    f_x = np.zeros(batch + (6, 6))
    f_x[..., :3, 3:] = np.eye(3)
    f_x[..., 3:, :] = solved[..., :6]
    f_u = np.zeros(batch + (6, 1))
    f_u[..., 3:, :] = solved[..., 6:7]
    f = np.concatenate([np.moveaxis(omega, 0, -1), acc], axis=-1)
    return f, f_x, f_u


def _linearize_single(
    p: tuple[float, ...], theta: NDArray, omega: NDArray, u: float
) -> tuple[NDArray, NDArray, NDArray]:
    """:func:`linearize` for one state: the same algebra with one 3x3 inverse instead of
    batched solves (a controller calls this every sample; it is ~3x faster)."""
    mass_inv = np.linalg.inv(eq.mass_matrix(p, theta))
    rhs = -eq.bias_forces(p, theta, omega)
    rhs[1] += u
    acc = mass_inv @ rhs
    dmass = eq.mass_matrix_partials(p, theta).reshape(3, 3, 3)  # [k, i, j]
    db_dtheta, db_domega = eq.bias_partials(p, theta, omega)
    f_x = np.zeros((6, 6))
    f_x[:3, 3:] = np.eye(3)
    f_x[3:, :3] = -mass_inv @ (db_dtheta + (dmass @ acc).T)
    f_x[3:, 3:] = -mass_inv @ db_domega
    f_u = np.zeros((6, 1))
    f_u[3:, 0] = mass_inv[:, 1]
    return np.concatenate([omega, acc]), f_x, f_u


def rungs_start_state(spacing: float, params: RobotParameters) -> NDArray:
    """At rest, hanging from two points of the support line ``spacing`` apart.

    The pivot is at the origin and the free gripper ``spacing`` behind it, the shoulder
    below the line: ``theta1 = -pi + a``, ``theta3 = -2 a`` with ``a = arccos(spacing / (2 l))``,
    and the body hanging straight down (absolute angle -pi/2). At ``spacing = 2 l`` the arms
    lie stretched along the line and the body along them: :data:`PAPER_START_STATE`, the
    paper's pose, from which the stretched gait is planned.

    Parameters
    ----------
    spacing : float
        Distance of the two grippers along the line, m, in (0, 2 l].
    params : RobotParameters
        Gives the link length l.

    Returns
    -------
    ndarray, shape (6,)
        theta1..3 (rad), omega1..3 (rad/s).

    Raises
    ------
    ValueError
        If the spacing is not in (0, 2 l].
    """
    ratio = spacing / (2.0 * params.l)
    if not 0.0 < ratio <= 1.0 + 1e-12:
        raise ValueError(f"spacing={spacing} m must lie in (0, 2 l = {2 * params.l} m]")
    if ratio >= 1.0 - 1e-9:
        return PAPER_START_STATE.copy()
    fold = math.acos(ratio)
    theta1 = -math.pi + fold
    return np.array([theta1, -0.5 * math.pi - theta1, -2.0 * fold, 0.0, 0.0, 0.0])


def gripper_position(theta: ArrayLike, params: RobotParameters) -> NDArray:
    """Free gripper position (x, y) in the support frame, m, shape (2,) or (2, n)."""
    theta = np.asarray(theta, dtype=float)[:3]
    return eq.kinematics(params.physical, theta)[1]


def gripper_jacobian(theta: ArrayLike, params: RobotParameters) -> NDArray:
    """d(gripper_position)/d(theta), m/rad, shape (2, 3) or (2, 3, n)."""
    theta = np.asarray(theta, dtype=float)[:3]
    return eq.kinematics(params.physical, theta)[3]


def gripper_velocity(x: ArrayLike, params: RobotParameters) -> NDArray:
    """Free gripper velocity, m/s, shape (2,) or (2, n)."""
    theta, omega = _split(x)
    return np.einsum("ij...,j...->i...", gripper_jacobian(theta, params), omega)


def link_endpoints(theta: ArrayLike, params: RobotParameters) -> dict[str, NDArray]:
    """Pivot, shoulder, body tip and free gripper positions, m, for drawing stick figures."""
    theta = np.asarray(theta, dtype=float)[:3]
    shoulder, gripper, body_tip, _ = eq.kinematics(params.physical, theta)
    return {
        "pivot": np.zeros_like(shoulder),
        "shoulder": shoulder,
        "body_tip": body_tip,
        "gripper": gripper,
    }


def mechanical_energy(x: ArrayLike, params: RobotParameters) -> NDArray:
    """Kinetic + potential energy, J (potential zero on the support line)."""
    theta, omega = _split(x)
    energy = eq.energy(params.physical, theta, omega)
    return energy[0] + energy[1]


def grasp_transition(
    x: ArrayLike, params: RobotParameters
) -> tuple[NDArray, RobotParameters, float]:
    """The grasp impact: the free gripper becomes the pivot, the old pivot lets go.

    Impact model: in extended coordinates q = (pivot_x, pivot_y, theta) with the holding
    gripper free to translate, a plastic impulse ``Lambda`` at the free gripper gives
    ``M (q_dot+ - q_dot-) = J^T Lambda`` with ``J q_dot+ = 0`` (the new pivot stops). The old
    pivot carries no impulse (it releases), so angular momentum about the new pivot is
    conserved. The state is then re-expressed in the new support frame: the new arm 1 is the
    old arm 3 and vice versa, so the masses m1 and m3 (and fv1, fv3 by role) swap.

    Parameters
    ----------
    x : array, shape (6,)
        State just before the grasp.
    params : RobotParameters
        Parameters of the robot in the current labelling.

    Returns
    -------
    x_new : ndarray, shape (6,)
        State just after the grasp, in the new support frame (rad, rad/s).
    params_new : RobotParameters
        Parameters in the new labelling (m1 and m3 swapped).
    energy_loss : float
        Kinetic energy lost in the impact, J (>= 0).
    """
    x = np.asarray(x, dtype=float)
    theta, omega = x[:3], x[3:]
    m_ext, j_ext = eq.impact_matrices(params.physical, theta)
    m_ext = m_ext.reshape(5, 5)
    j_ext = j_ext.reshape(2, 5)
    qdot_minus = np.concatenate([[0.0, 0.0], omega])
    # [[M, -J^T], [J, 0]], filled in place (np.block costs more than the solve here: the
    # joint filter evaluates this ~20 times on the sample after each grasp).
    kkt = np.zeros((7, 7))
    kkt[:5, :5] = m_ext
    kkt[:5, 5:] = -j_ext.T
    kkt[5:, :5] = j_ext
    rhs = np.zeros(7)
    rhs[:5] = m_ext @ qdot_minus
    qdot_plus = np.linalg.solve(kkt, rhs)[:5]
    loss = 0.5 * qdot_minus @ m_ext @ qdot_minus - 0.5 * qdot_plus @ m_ext @ qdot_plus
    w1, w2, w3 = qdot_plus[2:]
    th1, th2, th3 = theta
    new_theta = np.array([th1 + th3 + math.pi, th2 - th3 - math.pi, -th3])
    # Wrapped around the hanging pose for the holding arm (a swing below the line, from about
    # -pi to about 0, never crosses the cut) and around 0 for the relative angles.
    centre = np.array([-0.5 * math.pi, 0.0, 0.0])
    new_theta = (new_theta - centre + math.pi) % (2 * math.pi) - math.pi + centre
    new_omega = np.array([w1 + w3, w2 - w3, -w3])
    # (An estimate's negative friction stays as it is: RobotParameters.with_estimate.)
    new_params = params.with_estimate(m1=params.m3, m3=params.m1)
    return np.concatenate([new_theta, new_omega]), new_params, float(loss)


def arm_pose(
    gripper_xy: ArrayLike,
    params: RobotParameters,
    shoulder_below: bool = True,
    nearest: bool = False,
) -> tuple[float, float]:
    """(theta1, theta3) that put the free gripper at ``gripper_xy`` (support frame, m).

    The two arms form an isosceles triangle with the pivot; ``shoulder_below`` picks the
    pose whose shoulder lies to the right of the pivot-gripper line (below the support line
    for a gripper ahead of the pivot), else the mirror pose. With ``nearest`` a point beyond
    the reach gives the stretched pose towards it (an estimate of l may put a target just
    out of reach).

    Raises
    ------
    ValueError
        If the point is farther than 2 l from the pivot (and not ``nearest``).
    """
    x, y = (float(v) for v in np.asarray(gripper_xy, dtype=float))
    reach = math.hypot(x, y)
    if not (nearest or reach <= 2.0 * params.l * (1.0 + 1e-9)):
        raise ValueError(f"gripper position ({x}, {y}) m is beyond the arms' reach 2 l")
    half = math.acos(min(reach / (2.0 * params.l), 1.0))
    direction = math.atan2(y, x)
    sign = 1.0 if shoulder_below else -1.0
    return direction - sign * half, 2.0 * sign * half


def free_gripper_acceleration(
    theta1: float, theta3: float, params: RobotParameters
) -> tuple[NDArray, NDArray]:
    """The part of the free gripper's acceleration that no torque can change, arms at rest.

    With the arms at rest (theta1, theta3 fixed, omega1 = omega3 = 0) the shoulder can only
    accelerate across arm 1: a_S = s n1, n(phi) = (-sin phi, cos phi). The free arm is a
    passive uniform rod hinged at the shoulder, so its angular acceleration follows from a_S
    and gravity alone, and the gripper's acceleration is

        a = s (n1 - 1.5 cos(phi1 - phi3) n3) - 1.5 g cos(phi3) n3,

    phi1 = theta1, phi3 = theta1 + theta3 the absolute angles. Whatever the motor, the body's
    state, the masses or the joint friction (joint 3's is zero at rest), the acceleration lies
    on this line: the motor moves it along ``direction`` only, and its component across that
    line, ``free``, is fixed by the pose, g and l. A slow grasp leaves the arms nearly at rest,
    so near the line the gripper follows ``free`` across ``direction``: at 2 l (stretched
    arms) ``free`` is 0 and the motor controls the gripper's height; at bent poses it points
    almost straight down at 10-12 m/s^2, and the approach to the line is ballistic.

    Returns
    -------
    direction : ndarray, shape (2,)
        Unit vector along which the torque moves the gripper's acceleration.
    free : ndarray, shape (2,)
        The acceleration's component across ``direction``, m/s^2 (support frame).
    """
    dx, dy, fx, fy = free_acceleration_components(theta1, theta1 + theta3, params.g)
    return np.array([dx, dy]), np.array([fx, fy])


def free_acceleration_components(
    phi1: float, phi3: float, g: float
) -> tuple[float, float, float, float]:
    """:func:`free_gripper_acceleration` in scalars (absolute angles phi1, phi3, rad; g,
    m/s^2): the unit direction (dx, dy) and the free acceleration (fx, fy), m/s^2. The
    controller evaluates it every sample, where numpy's small-array overhead would dominate."""
    n1x, n1y = -math.sin(phi1), math.cos(phi1)
    n3x, n3y = -math.sin(phi3), math.cos(phi3)
    coupling = 1.5 * math.cos(phi1 - phi3)
    dx, dy = n1x - coupling * n3x, n1y - coupling * n3y
    size = math.hypot(dx, dy)
    dx, dy = dx / size, dy / size
    pull = -1.5 * g * math.cos(phi3)
    gx, gy = pull * n3x, pull * n3y
    along = gx * dx + gy * dy
    return dx, dy, gx - along * dx, gy - along * dy
