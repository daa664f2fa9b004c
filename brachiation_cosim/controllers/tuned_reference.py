"""What the ``tuned`` controller's MPC tracks and predicts with.

:class:`SwingReference` is a planned swing at sample resolution with what the tracking MPC
needs along it: the swing continued past its planned end, the tracking LQR's cost-to-go and
gain (the MPC's terminal weight and its fallback law) and the gripper's position and
velocity. :func:`swing_reference` builds it from a :class:`.swing_planner.SwingPlan`.
:func:`prediction_model` (second order in T) and :func:`rk4_prediction_model` (the planner's
RK4 step, linearised exactly) are the MPC's two prediction models, by the name
``GaitSettings.prediction`` gives them in :data:`PREDICTION_MODEL_FUNCTIONS`. Design and
measurements: docs/tuned_controller.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .. import model, native
from ..model import RobotParameters
from .discrete_model import lqr_recursion, rk4_step_with_jacobians, rollout_with_feedback
from .swing_planner import SwingPlan
from .tuned_gaits import TunedSettings

__all__ = [
    "CONTINUATION_S",
    "PREDICTION_MODEL_FUNCTIONS",
    "SwingReference",
    "prediction_model",
    "rk4_prediction_model",
    "swing_reference",
]

#: Length of the reference's continuation past the planned grasp, beyond the MPC horizon, s:
#: covers a grasp that comes late by up to this much.
CONTINUATION_S = 0.3


@dataclass(frozen=True)
class SwingReference:
    """A planned swing with what the tracking MPC needs along it (sample resolution).

    The planned swing ends at the grasp, but the MPC looks ``horizon`` samples ahead and the
    gripper may reach the line a little late. The reference is therefore continued past the
    plan's end by a rollout of the model with the last planned torque held (dynamically
    consistent, so the MPC is not pulled towards an unreachable held state; the gripper goes
    on rising through the line there).

    Attributes
    ----------
    plan : SwingPlan
        The planned swing (n samples).
    states : ndarray, shape (6, n + extra + 1)
        Reference states: the plan, then its continuation (rad, rad/s).
    torques : ndarray, shape (n + extra,)
        Reference torques, N m.
    lqr_cost : ndarray, shape (n + extra + 1, 6, 6)
        Riccati cost-to-go P_k of the tracking LQR along the reference.
    lqr_gain : ndarray, shape (n + extra, 1, 6)
        Its gain K_k (u = u_ref + K (x - x_ref)), the QP-failure fallback.
    params : RobotParameters
        The model (labelling) the swing was planned with.
    gripper : ndarray, shape (4, n + extra + 1)
        Reference gripper position and velocity (m, m/s) along the states.
    """

    plan: SwingPlan
    states: NDArray
    torques: NDArray
    lqr_cost: NDArray
    lqr_gain: NDArray
    params: RobotParameters
    gripper: NDArray

    @property
    def length(self) -> int:
        """Samples of the reference (plan and continuation)."""
        return int(self.torques.size)

    def state_at(self, index: NDArray) -> NDArray:
        """Reference states at sample indices (held at the last beyond the end), (6, len)."""
        return self.states[:, np.minimum(index, self.length)]

    def torque_at(self, index: NDArray) -> NDArray:
        """Reference torques at sample indices (held at the last beyond the end), N m."""
        return self.torques[np.minimum(index, self.length - 1)]


def swing_reference(
    plan: SwingPlan, params: RobotParameters, settings: TunedSettings
) -> SwingReference:
    """The reference along a planned swing: continued, with its tracking LQR.

    The continuation covers the MPC horizon plus ``CONTINUATION_S``; the LQR's weights are the
    MPC's (``q_angle``, ``q_rate``, ``r_torque``), its terminal weight its stage weight.
    ``params`` is the model in the swing's labelling.
    """
    extra = settings.horizon + int(round(CONTINUATION_S / plan.sample_time))
    tail_torque = float(plan.torques[-1])
    # The last torque held, open loop (no feedback, no bound).
    tail, tail_torques = rollout_with_feedback(
        plan.final_state, np.zeros((6, extra + 1)), np.full(extra, tail_torque),
        np.zeros((extra, 1, 6)), plan.sample_time, math.inf, params,
    )
    states = np.concatenate([plan.states, tail[:, 1:]], axis=1)
    torques = np.concatenate([plan.torques, tail_torques])
    _, a_mat, b_mat = rk4_step_with_jacobians(states[:, :-1], torques, plan.sample_time, params)
    q = np.diag([settings.q_angle] * 3 + [settings.q_rate] * 3)
    r = settings.r_torque
    gain, cost = lqr_recursion(a_mat, b_mat, q, r, q)
    gripper = np.concatenate(
        [model.gripper_position(states[:3], params), model.gripper_velocity(states, params)]
    )
    return SwingReference(
        plan=plan, states=states, torques=torques, lqr_cost=cost, lqr_gain=gain, params=params,
        gripper=gripper,
    )


@native.accelerated(native.prediction_model)
def prediction_model(
    x_bar: NDArray, u_bar: NDArray, params: RobotParameters, T: float
) -> tuple[NDArray, NDArray, NDArray]:
    """The MPC's prediction model along a trajectory, discretised to second order.

    With ``f, f_x, f_u`` of :func:`brachiation_cosim.model.linearize` at each point
    (x_bar (6, N): rad, rad/s; u_bar (N,): N m), ``a = I + T f_x + T^2/2 f_x^2``, ``b = (T +
    T^2/2 f_x) f_u`` and ``c`` such that ``a x_bar + b u_bar + c = x_bar + T f + T^2/2 f_x
    f``: shapes (N, 6, 6), (N, 6, 1), (N, 6). T is the sample time, s. Runs as the C kernel
    :func:`brachiation_cosim.native.prediction_model` when available.
    """
    f, f_x, f_u = model.linearize(x_bar, u_bar, params)
    half = 0.5 * T * T
    a = np.eye(6) + T * f_x + half * (f_x @ f_x)
    b = T * f_u + half * (f_x @ f_u)
    x_next = x_bar.T + T * f + half * (f_x @ f[..., None])[..., 0]
    c = x_next - (a @ x_bar.T[..., None])[..., 0] - (b @ u_bar[:, None, None])[..., 0]
    return a, b, c


def rk4_prediction_model(
    x_bar: NDArray, u_bar: NDArray, params: RobotParameters, T: float
) -> tuple[NDArray, NDArray, NDArray]:
    """The MPC's prediction model along a trajectory: the RK4 step linearised exactly.

    The planner's own discretisation (:func:`.discrete_model.rk4_step_with_jacobians`, one
    classical RK4 step of T per sample, torque held): ``a = d x_next / d x``, ``b = d x_next
    / d u`` at each point (x_bar (6, N): rad, rad/s; u_bar (N,): N m) and ``c`` such that ``a
    x_bar + b u_bar + c = RK4(x_bar, u_bar)``: shapes (N, 6, 6), (N, 6, 1), (N, 6). T is the
    sample time, s. Why (``TunedSettings.prediction``): with the second-order Taylor model
    (:func:`prediction_model`) the bent gait's swings end with the gripper off the planned
    height by a steady offset over the last samples (the one-step error of a fast swing,
    which the MPC cannot undo once it is in the grasp window), and this model removes it
    (docs/tuned_controller.md, "The MPC predicts with the planner's RK4 step").
    """
    x_next, a, b = rk4_step_with_jacobians(x_bar, u_bar, T, params)
    c = x_next.T - (a @ x_bar.T[..., None])[..., 0] - b[..., 0] * u_bar[:, None]
    return a, b, c


#: The MPC's prediction models by the name ``GaitSettings.prediction`` gives them:
#: ``(x_bar, u_bar, params, T) -> (a, b, c)``.
PREDICTION_MODEL_FUNCTIONS: dict[
    str, Callable[[NDArray, NDArray, RobotParameters, float], tuple[NDArray, NDArray, NDArray]]
] = {"taylor2": prediction_model, "rk4": rk4_prediction_model}
