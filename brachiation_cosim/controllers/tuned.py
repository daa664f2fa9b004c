"""The ``tuned`` controller: a planned swing, tracked by a long-horizon time-varying LMPC.

Why not the paper's LMPC: with N = 2 and T = 10 ms it sees 20 ms ahead, far less than the
~1 s swing, and it cannot plan the passive arm's motion; with friction the swing falls short.
This controller keeps the paper's successive-linearisation idea at two time scales:

1. **Offline** (at construction), :mod:`.swing_planner` finds the swings by sequential
   linearisation (ProxQP subproblems): the first from the start pose and, for runs of
   several transfers, each next one from the predicted post-grasp state (:mod:`.gait`:
   by continuation in the start state until the gait is periodic, or each bent swing
   afresh; :func:`.gait.plan_cycles`, ``MAX_OFFLINE_SWINGS``). The
   grasp pose is fixed in joint space (regular even at the stretched pose of
   target_dx = 2 l), with the body at ``terminal_body_angle`` so that after relabelling the
   body is away from the joint limits, and with a slow upward gripper approach
   (``terminal_speed``, ``approach_samples``) so the FMU's capture fires at the end of the
   swing with a small impact speed.
2. **Online**, every sample, a time-varying linear MPC over ``horizon`` samples tracks the
   planned swing. It is re-linearised each sample along its own previous prediction, shifted
   by one sample (the paper's successive linearisation, along the horizon instead of at one
   point): for the stretched gait with a second-order discretisation ``A = I + T f_x +
   T^2/2 f_x^2``, ``B = (T + T^2/2 f_x) f_u`` and the affine term from ``x + T f + T^2/2 f_x
   f`` (one batched :func:`brachiation_cosim.model.linearize` call per sample), for the bent
   gait with the planner's RK4 step linearised exactly (``prediction``,
   :func:`rk4_prediction_model`). The cost weights the state
   error to the reference with Q and the torque error with R; the last stage is weighted by
   the time-varying LQR cost-to-go ``P`` of the reference (Riccati recursion, computed once),
   so the finite horizon behaves like the infinite one. The QP is the condensed LTV-MPC of
   :mod:`.lmpc_core` on ProxSuite (built once, updated and warm-started every sample), with
   ``|u| <= tau_max`` and ``|theta_i| <= pi``.

After a grasp (``grasp_count`` increases) the controller re-plans the next swing from the
measured post-grasp state, warm-started from the nearest stored or earlier re-planned swing
(replayed with its LQR feedback) with a small iteration budget (``replan_iterations``), and
restarts its clock at that sample. If a QP fails, the fallback is
the time-varying LQR law ``u = u_ref + K (x - x_ref)`` of the same reference, clipped to
tau_max (counted in ``stats.qp_failures``/``stats.fallbacks``). Measured angles are taken in
the 2 pi-representation nearest the reference (the FMU wraps them at a grasp).

Spacings below 2 l (the bent gait, from ``start_state = "rungs"``): every swing is planned
afresh by terminal continuation from the sampled post-grasp state of the one before
(:func:`.gait.sampled_post_grasp_state`) and tracked with the RK4 prediction model
(``prediction``); a gait not found in full is planned again with the end margin raised
(``BENT_MARGIN_FALLBACK``). What the controller achieves, and the measurements behind its
choices: docs/tuned_controller.md.

The per-sample prediction model, output map and QP assembly, and the planner's rollouts, RK4
Jacobians, Riccati recursions and sensitivities, run as compiled C kernels when a compiler is
available (:mod:`brachiation_cosim.native`; the same results to rounding, numpy otherwise).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from .. import model, native, progress
from ..errors import ConfigError
from ..model import RobotParameters
from .base import ControllerStats, Measurement
from .discrete_model import (
    gripper_output_map,
    lqr_recursion,
    rk4_step,
    rk4_step_with_jacobians,
    rollout_with_feedback,
    unwrap_to,
)
from .gait import plan_cycles
from .lmpc_core import LinearTimeVaryingMPC
from .swing_planner import (
    SwingPlan,
    SwingProblem,
    continue_start,
    is_bent,
    plan_bent_swing,
    plan_swing,
)

__all__ = ["PRESETS", "TunedController", "TunedSettings", "SwingReference"]

#: Swings planned offline at construction, at most: the first, then each from the predicted
#: post-grasp state of the previous one by continuation in the start state, until the
#: post-grasp states reach their fixed point (a periodic gait; with the defaults swings 4
#: and 5 start alike, so five are planned: docs/tuned_controller.md, Cycles); later
#: transfers repeat the last plan (the bent gait, planned to the end of the list: the last
#: two alternately, see TunedController._swing_index).
MAX_OFFLINE_SWINGS = 6
#: ProxQP inner-iteration limit per outer iteration (see TunedController.__init__).
MAX_INNER_ITERATIONS = 50
#: A re-planned swing is used when its terminal residual (rad, rad/s) is below this: the
#: tracking MPC absorbs residuals of this size (the gripper error it implies is ~l times it).
REPLAN_ACCEPT_DEFECT = 5e-3
#: The same for the bent gait, whose grasp timing is sensitive: a re-plan accepted a little
#: above the planner's tolerance ends off in height and moves the next capture by a sample
#: (docs/tuned_controller.md, "Re-plans start from the seed's own problem"). Bent re-plans
#: must meet the planner's tolerance; one that gets within ``BENT_REFINE_DEFECT`` is first
#: iterated on (full budget).
BENT_REPLAN_ACCEPT_DEFECT = SwingProblem.tolerance
BENT_REFINE_DEFECT = 5e-2
#: Re-planned swings kept as warm starts for later grasps.
REPLAN_MEMORY = 3
#: Index of the gripper's height among the MPC's outputs (6 states, then gripper x, y, vx, vy).
GRIPPER_HEIGHT_OUTPUT = 7
#: Bent gait: a gait not found in full with ``bent_end_margin`` is planned again with the
#: margin raised by this much, m (see ``_gait``): some gaits are found only with the larger
#: margin (docs/tuned_controller.md, "A 0.2 mm end margin").
BENT_MARGIN_FALLBACK = 1e-4
#: Values of ``TunedSettings.prediction``.
PREDICTION_MODELS = ("auto", "rk4", "taylor2")
#: Length of the reference's continuation past the planned grasp, beyond the MPC horizon, s:
#: covers a grasp that comes late by up to this much.
CONTINUATION_S = 0.3


@dataclass(frozen=True)
class TunedSettings:
    """Keys of the ``[tuned]`` table.

    Attributes
    ----------
    sample_time : float
        T, s.
    horizon : int
        MPC prediction horizon, samples (>= 2).
    swing_duration : float
        Planned duration of every swing, s (release to grasp; <= 3 s).
    terminal_speed : float
        Planned upward gripper speed at the grasp, m/s (0 < v < 0.1).
    terminal_body_angle : float
        Absolute body angle planned at the grasp, rad (-pi/2: hanging straight down).
    plan_torque_limit : float
        Torque bound of the planned swing, N m (below tau_max: room for feedback).
    q_angle, q_rate : float
        MPC/LQR weights of the angle (1/rad^2) and rate (s^2/rad^2) errors.
    r_torque : float
        Weight of the torque error, 1/(N m)^2, > 0.
    terminal_scale : float
        Multiplier of the Riccati cost-to-go used as the MPC's terminal weight (>= 0).
    prediction : str
        The MPC's prediction model: ``"rk4"`` (:func:`rk4_prediction_model`, the planner's RK4
        step linearised exactly), ``"taylor2"`` (:func:`prediction_model`, second order in T)
        or ``"auto"``: rk4 for the bent gait, whose grasp speed depends on the gripper's apex
        following the plan closely (see :func:`rk4_prediction_model`), taylor2 for the
        stretched one, whose grasp settings are tuned with it (docs/tuned_controller.md,
        "The MPC predicts with the planner's RK4 step").
    max_iter : int
        ProxSuite iteration limit.
    replan_iterations : int
        SQP iteration budget of the re-planning at a grasp (0: use the precomputed swing).
    approach_samples, approach_weight : int, float
        Slow final approach of the planned swing (see :class:`.swing_planner.SwingProblem`).
    grasp_window : int
        Samples before the planned grasp from which the gripper's position and velocity are
        weighted as outputs of the MPC (and on past the planned end).
    q_gripper_position, q_gripper_velocity : float
        Their weights, 1/m^2 and s^2/m^2.
    later_q_gripper_position : float
        Weight of the gripper position in the grasp window of the second and later swings,
        1/m^2 (the first swing uses ``q_gripper_position``; see ``later_capture_guard``).
    later_capture_guard : float
        From the second swing on, the gripper's sampled height is kept this far below the
        capture height (the support line) at every stage of the grasp window up to the
        planned end, and its height reference is lowered by ``later_end_height`` so that it
        reaches the line at the planned end, m (0: neither). The arms reach the stretched pose
        only at the planned end; a capture before it leaves the new holding arm above the
        line (theta1 < -pi after the relabelling). With the tight ``later_q_gripper_position``
        and no guard the capture comes as planned, before that pose (docs/tuned_controller.md,
        "The grasp window of the later swings"). Stretched gait (target_dx = 2 l) only.
    later_end_height : float
        End height of the second and later swings above their support line, m. The FMU
        closes the gripper when it rises through ``-capture_tolerance`` (1 mm) in the world
        frame and the new pivot holds there, so from the second swing on the capture height
        is the support line itself, and a swing planned to end on it is captured late or not
        at all. The MPC lowers its gripper-height reference by this much, so that it reaches
        the line at the planned end (see ``later_capture_guard``). The margins compared:
        docs/tuned_controller.md, "Capture height after the first grasp". Stretched gait
        only.
    capture_tolerance : float
        The plant's capture tolerance as the controller assumes it, m (the FMU parameter
        ``capture_tolerance``): the first swing's capture height lies this far below its line.
        Used by the bent gait.
    bent_end_margin : float
        Bent gait (target_dx < 2 l, a regular grasp pose): every swing ends this far above its
        capture height, m, and the gripper position is weighted with
        ``later_q_gripper_position`` in every swing (no guard, no lowered reference). At a
        regular pose the arms must stop at the grasp, so the gripper decelerates hard and its
        speed at the capture is set by how far before its end it is captured: a larger margin
        closes faster, a margin too small risks an apex below the capture height (a miss).
        The margins compared: docs/tuned_controller.md, "A 0.2 mm end margin".
    bent_body_angle : float
        Bent gait: the absolute body angle planned at every grasp, rad (in place of
        ``terminal_body_angle``). Straight down (the default) matches the two-rung start
        (``start_state = "rungs"``, the body hanging), so that each swing starts nearly where
        the one before did (with -0.6 the post-grasp body swings fast and the next swing is
        not found: docs/tuned_controller.md, "Spacings below 2 l").
    bent_carry_shift : bool
        Bent gait: the planner's continuations carry the augmented-Lagrangian shift from step
        to step (:attr:`.swing_planner.SwingProblem.carry_shift`, see
        :func:`.swing_planner.plan_bent_swing`; docs/tuned_controller.md, "The multiplier
        travels with the continuation").
    """

    sample_time: float = 0.01
    horizon: int = 30
    swing_duration: float = 1.0
    terminal_speed: float = 0.04
    terminal_body_angle: float = -0.6
    plan_torque_limit: float = 20.0
    q_angle: float = 100.0
    q_rate: float = 0.1
    r_torque: float = 0.01
    terminal_scale: float = 1.0
    prediction: str = "auto"
    max_iter: int = 60
    replan_iterations: int = 10
    approach_samples: int = 10
    approach_weight: float = 1e3
    grasp_window: int = 20
    q_gripper_position: float = 1e4
    q_gripper_velocity: float = 1e2
    later_end_height: float = 4e-4
    later_q_gripper_position: float = 1e6
    later_capture_guard: float = 1e-4
    capture_tolerance: float = 1e-3
    bent_end_margin: float = 2e-4
    bent_body_angle: float = -math.pi / 2
    bent_carry_shift: bool = True

    def validate(self) -> None:
        """Raise ConfigError naming the first bad key."""
        if not self.sample_time > 0:
            raise ConfigError(f"sample_time: must be > 0, got {self.sample_time}")
        if self.horizon < 2:
            raise ConfigError(f"horizon: must be >= 2, got {self.horizon}")
        if not 10 * self.sample_time <= self.swing_duration <= 3.0:
            raise ConfigError(
                f"swing_duration: must be in [10 T, 3 s], got {self.swing_duration}"
            )
        if not 0 < self.terminal_speed < 0.1:
            raise ConfigError(f"terminal_speed: must be in (0, 0.1) m/s, got {self.terminal_speed}")
        if not -math.pi < self.terminal_body_angle < math.pi:
            raise ConfigError("terminal_body_angle: must be in (-pi, pi)")
        if not self.plan_torque_limit > 0:
            raise ConfigError(f"plan_torque_limit: must be > 0, got {self.plan_torque_limit}")
        for name in ("q_angle", "q_rate", "terminal_scale"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if not self.r_torque > 0:
            raise ConfigError(f"r_torque: must be > 0, got {self.r_torque}")
        if self.prediction not in PREDICTION_MODELS:
            raise ConfigError(
                f"prediction: must be one of {', '.join(PREDICTION_MODELS)}, got "
                f"{self.prediction!r}"
            )
        if self.max_iter < 1:
            raise ConfigError(f"max_iter: must be >= 1, got {self.max_iter}")
        if self.approach_samples < 0:
            raise ConfigError(f"approach_samples: must be >= 0, got {self.approach_samples}")
        if self.approach_weight < 0:
            raise ConfigError(f"approach_weight: must be >= 0, got {self.approach_weight}")
        for name in ("grasp_window", "q_gripper_position", "q_gripper_velocity"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if not self.later_q_gripper_position >= 0:
            raise ConfigError(
                f"later_q_gripper_position: must be >= 0, got {self.later_q_gripper_position}"
            )
        if not 0 <= self.later_capture_guard < 0.01:
            raise ConfigError(
                f"later_capture_guard: must be in [0, 0.01) m, got {self.later_capture_guard}"
            )
        if not 0 <= self.later_end_height < 0.01:
            raise ConfigError(
                f"later_end_height: must be in [0, 0.01) m, got {self.later_end_height}"
            )
        if not 0 < self.capture_tolerance < 0.01:
            raise ConfigError(
                f"capture_tolerance: must be in (0, 0.01) m, got {self.capture_tolerance}"
            )
        if not 0 <= self.bent_end_margin < self.capture_tolerance:
            raise ConfigError(
                f"bent_end_margin: must be in [0, capture_tolerance) m, got {self.bent_end_margin}"
            )
        if not -math.pi < self.bent_body_angle < math.pi:
            raise ConfigError("bent_body_angle: must be in (-pi, pi)")
        if self.replan_iterations < 0:
            raise ConfigError(f"replan_iterations: must be >= 0, got {self.replan_iterations}")

    def build(self, model_params: RobotParameters, run) -> TunedController:  # noqa: ANN001
        """The controller for a run (``run`` is a :class:`brachiation_cosim.config.RunConfig`)."""
        if self.plan_torque_limit > model_params.tau_max:
            raise ConfigError(
                f"plan_torque_limit: {self.plan_torque_limit} exceeds tau_max "
                f"{model_params.tau_max}"
            )
        return TunedController(
            model_params,
            self,
            target_dx=run.target_distance,
            start_state=np.asarray(run.initial_state, dtype=float),
            cycles=max(1, run.cycles),
            actuation_delay=getattr(run, "actuation_delay", "none"),
        )


#: The ``tuned`` preset (merged into config.available_presets()).
PRESETS = {
    "tuned": {
        "controller": "tuned",
        "stop_time": 3.0,
        # At the default spacing 2 l the two-rung pose is the paper's start pose.
        "start_state": "rungs",
        "grip": True,
        "cycles": 1,
        "tuned": {},
    },
}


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
        Reference states: the plan, then its continuation.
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


def _reference(plan: SwingPlan, params: RobotParameters, settings: TunedSettings) -> SwingReference:
    """Continue a planned swing and run the tracking LQR's Riccati recursion along it."""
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


def end_height(settings: TunedSettings, first: bool, bent: bool) -> float:
    """Planned end height of a swing above its support line, m.

    The capture height is ``-capture_tolerance`` in the first swing's frame and the line in
    the later ones'. Stretched gait: the first swing ends on the line, the later ones
    ``later_end_height`` above it; bent gait: every swing ``bent_end_margin`` above its
    capture height (see :class:`TunedSettings`).
    """
    if bent:
        return settings.bent_end_margin - (settings.capture_tolerance if first else 0.0)
    return 0.0 if first else settings.later_end_height


def swing_problem(
    settings: TunedSettings,
    target_dx: float,
    start: tuple[float, ...],
    first: bool = True,
    bent: bool = False,
) -> SwingProblem:
    """The planning problem of a swing with these settings, from ``start``.

    ``first``: the first swing of the run (its capture height is below the line); ``bent``:
    the grasp pose is bent (see :func:`end_height`).
    """
    return SwingProblem(
        start_state=start,
        target_dx=target_dx,
        duration_s=settings.swing_duration,
        sample_time_s=settings.sample_time,
        torque_limit=settings.plan_torque_limit,
        terminal_speed=settings.terminal_speed,
        terminal_body_angle=settings.bent_body_angle if bent else settings.terminal_body_angle,
        approach_samples=settings.approach_samples,
        approach_weight=settings.approach_weight,
        terminal_height=end_height(settings, first, bent),
        carry_shift=settings.bent_carry_shift,
    )


@lru_cache(maxsize=16)
def _gait(
    params: RobotParameters,
    settings: TunedSettings,
    target_dx: float,
    start: tuple[float, ...],
    cycles: int,
) -> tuple[SwingReference, ...]:
    """Plan (once per parameter set) the swings of ``cycles`` transfers, with their LQRs.

    A bent gait not found in full is planned again with ``bent_end_margin`` raised by
    ``BENT_MARGIN_FALLBACK``, and the list that gets further is kept.
    """
    bent = is_bent(target_dx, params)

    def plan(settings_: TunedSettings) -> list[SwingPlan]:
        return plan_cycles(
            swing_problem(settings_, target_dx, start, bent=bent), params, cycles,
            end_height(settings_, False, bent),
            capture_tolerance=settings_.capture_tolerance,
        )

    def found(plans_: list[SwingPlan]) -> int:
        return sum(1 for _ in itertools.takewhile(lambda p: p.converged, plans_))

    plans = plan(settings)
    raised = settings.bent_end_margin + BENT_MARGIN_FALLBACK
    if bent and found(plans) < cycles and raised < settings.capture_tolerance:
        retry = plan(replace(settings, bent_end_margin=raised))
        if found(retry) > found(plans):
            plans = retry
    references = []
    labelled = params
    for plan in plans:
        references.append(_reference(plan, labelled, settings))
        labelled = labelled.with_values(m1=labelled.m3, m3=labelled.m1)
    return tuple(references)


class TunedController:
    """Swing planned offline, tracked by a long-horizon LTV-MPC (see the module docstring).

    Parameters
    ----------
    params : RobotParameters
        The controller's model (nominal parameters; tau_max is the torque bound).
    settings : TunedSettings
        Configuration (defaults: the ``tuned`` preset).
    target_dx : float
        Spacing of the grasps along the line, m, in (0, 2 l] (the spacings where it succeeds:
        docs/tuned_controller.md).
    start_state : array, shape (6,)
        The nominal state at the release (the first swing is planned from it; default: the
        two-rung pose of the spacing, :func:`brachiation_cosim.model.rungs_start_state`).
    cycles : int
        Transfers of the run: up to ``MAX_OFFLINE_SWINGS`` swings are planned offline (at
        construction); later swings are re-planned at their grasp from the last one.
    """

    def __init__(
        self,
        params: RobotParameters | None = None,
        settings: TunedSettings | None = None,
        *,
        target_dx: float | None = None,
        start_state: NDArray | None = None,
        cycles: int = 1,
        actuation_delay: str = "none",
    ) -> None:
        self.params = RobotParameters() if params is None else params
        # With the torque one sample late, each sample plans from the next one: the state
        # the model predicts under the torque already on its way, one stage further along
        # the swing (the first step's torque, never computed, is zero).
        self._lead = 1 if actuation_delay == "one-sample" else 0
        self._pending = 0.0
        self.settings = TunedSettings() if settings is None else settings
        self.settings.validate()
        self.target_dx = 2.0 * self.params.l if target_dx is None else float(target_dx)
        if not 0 < self.target_dx <= 2.0 * self.params.l:
            raise ConfigError(f"target_dx: must be in (0, 2 l], got {self.target_dx}")
        self.bent = is_bent(self.target_dx, self.params)
        rk4 = self.settings.prediction == "rk4" or (
            self.settings.prediction == "auto" and self.bent
        )
        self._prediction_model = rk4_prediction_model if rk4 else prediction_model
        start = (
            model.rungs_start_state(self.target_dx, self.params) if start_state is None
            else np.asarray(start_state)
        )
        started = time.perf_counter()
        # Runs of several transfers all plan the whole list (it ends early at the periodic
        # gait), so they share one cached plan whatever their number of cycles.
        self.swings = _gait(
            self.params, self.settings, self.target_dx, tuple(float(v) for v in start),
            1 if int(cycles) <= 1 else MAX_OFFLINE_SWINGS,
        )
        #: wall time of the (possibly cached) planning, s
        self.planning_time_s = time.perf_counter() - started
        progress.note(
            f"planning the swings: {len(self.swings)} swing{'s' * (len(self.swings) != 1)}, "
            f"{self.planning_time_s:.2f} s"
        )
        self.sample_time = self.settings.sample_time
        self.stats = ControllerStats()
        n = self.settings.horizon
        tau = self.params.tau_max

        # The gripper-height rows of ``later_capture_guard`` (N more rows, inactive outside
        # the grasp windows of later swings). Kept in one QP rather than a second solver for
        # the guarded windows: that one, initialised in the window, reports infeasible
        # samples (docs/tuned_controller.md, Design notes).
        guard_rows = (
            (GRIPPER_HEIGHT_OUTPUT,) if self.settings.later_capture_guard and not self.bent
            else ()
        )
        self._mpc = LinearTimeVaryingMPC(
            6, 1, 10, n, u_min=-tau, u_max=tau,
            x_min=[-math.pi] * 3 + [-np.inf] * 3, x_max=[math.pi] * 3 + [np.inf] * 3,
            max_iter=self.settings.max_iter, bounded_outputs=guard_rows,
            # ProxQP's max_iter bounds its outer iterations only; on a nearly infeasible QP
            # the inner loop (default 1500 per outer step) can run for seconds
            # (docs/tuned_controller.md, Design). Bound it so a bad sample costs at most a few
            # ms and falls back.
            max_iter_in=MAX_INNER_ITERATIONS,
        )
        self._q = np.diag([self.settings.q_angle] * 3 + [self.settings.q_rate] * 3)
        self._r = np.full((n, 1, 1), self.settings.r_torque)  # per stage: no broadcast per call
        # Per-sample buffers of compute. Output map: state rows fixed, gripper rows filled
        # near the grasp. Output weights: the state block Q, plus the cost-to-go on the last
        # stage and diagonal gripper blocks near the grasp (written by compute).
        self._stage_offsets = np.arange(1, n + 1)
        self._shifted_stages = np.r_[1 : n + 1, n]  # a prediction shifted, its last repeated
        self._c_out = np.zeros((n, 10, 6))
        self._c_out[:, :6] = np.eye(6)
        self._d_out = np.zeros((n, 10))
        self._r_out = np.zeros((n, 10))
        self._q_out = np.zeros((n, 10, 10))
        self._q_out[:, :6, :6] = self._q
        # Gripper weights near the grasp (position, velocity): the first swing's and the
        # tight ones of later swings and the bent gait.
        velocity = [self.settings.q_gripper_velocity] * 2
        self._q_gripper = np.diag([self.settings.q_gripper_position] * 2 + velocity)
        self._q_gripper_tight = np.diag([self.settings.later_q_gripper_position] * 2 + velocity)
        self._y_max = np.empty((n, 1))
        #: plans made at the grasps (for the report)
        self.replans: list[SwingPlan] = []
        self._replanned: list[tuple[int, SwingReference]] = []  # (stored swing, re-plan)
        self._reset_swing(self.swings[0], 0.0)
        self._grasps = 0

    # -- bookkeeping ---------------------------------------------------------------------
    def _reset_swing(self, reference: SwingReference, start_time: float) -> None:
        self._reference = reference
        self._swing_start = start_time
        idx = np.arange(self.settings.horizon + 1) + self._lead
        self._x_bar = reference.state_at(idx)  # linearisation points x_bar_0..x_bar_N
        self._u_bar = reference.torque_at(idx[:-1])
        self._mpc.reset_warm_start()

    def reset(self, measurement: Measurement) -> None:
        """Start (or restart) the first swing at this measurement (forgets earlier re-plans)."""
        self.stats = ControllerStats()
        self.replans = []
        self._replanned = []
        self._grasps = measurement.grasp_count
        self._pending = 0.0
        self._reset_swing(self._swing_for(measurement.grasp_count), measurement.time)

    def _replan(self, measurement: Measurement) -> SwingReference:
        """The next swing, re-planned from the measured post-grasp state.

        The grasp rarely happens exactly at the planned instant, so the post-grasp state
        differs from the start of the precomputed swing. The planner is warm-started from the
        plan whose start lies nearest the measured one (the precomputed swing, or a swing
        re-planned at an earlier grasp in the same labelling: the closed loop settles into a
        periodic gait whose post-grasp states repeat), its torques replayed with its LQR
        feedback from the measured state, with a small iteration budget
        (``replan_iterations``) and the offline tolerance (a looser one lets the later swings
        drift: docs/tuned_controller.md, Design notes). This sample's computation includes the
        planning time (see the benchmark).
        """
        index = self._swing_index(self._grasps)
        stored = self.swings[index]
        if self.settings.replan_iterations == 0:
            return stored
        start = unwrap_to(measurement.state, stored.plan.states[:, 0])
        # A re-plan takes its seed's problem (below). The bent gait's swings are each planned
        # afresh, for problems of their own (approach and rate weights differ), so there only
        # re-plans of the same stored swing are seeds; the stretched gait's later swings
        # share one problem.
        candidates = [stored] + [
            ref for origin, ref in self._replanned
            if ref.params == stored.params and (origin == index or not self.bent)
        ]
        seed = min(
            candidates,
            key=lambda ref: float(np.max(np.abs(
                unwrap_to(start, ref.plan.states[:, 0]) - ref.plan.states[:, 0]
            ))),
        )
        # The seed's own problem, from the measured start: the bent gait's swings are found
        # with a reduced approach weight and a settled terminal-rate weight
        # (plan_terminal_continuation), and warm-started from such a plan the default problem
        # does not converge (docs/tuned_controller.md, Design notes).
        problem = replace(
            seed.plan.problem, start_state=tuple(float(v) for v in start),
            max_iterations=self.settings.replan_iterations,
        )
        plan = plan_swing(
            problem, stored.params, seed.plan.states, seed.plan.torques,
            warm_start_feedback=True, initial_shift=seed.plan.terminal_shift,
        )
        self.replans.append(plan)
        accept = BENT_REPLAN_ACCEPT_DEFECT if self.bent else REPLAN_ACCEPT_DEFECT
        if self.bent and accept <= plan.max_defect < BENT_REFINE_DEFECT:
            plan = plan_swing(
                replace(problem, max_iterations=SwingProblem.max_iterations), stored.params,
                plan.states, plan.torques, initial_shift=plan.terminal_shift,
            )
            self.replans.append(plan)
        if plan.max_defect < accept:
            return self._remember(index, _reference(plan, stored.params, self.settings))
        # The quick re-plan did not converge (the swing is chaotic, and tracking the stored
        # swing from a start off it misses). Slower, and converged where a quick re-plan does
        # not (docs/tuned_controller.md, Design notes): the bent gait's swing planned afresh
        # from the measured start, as its offline swings are (a walk of the start stalls
        # there); the stretched gait's seed walked over to the measured start (continuation,
        # full iteration budget).
        if self.bent:
            # (ending as high as the stored swing: see BENT_MARGIN_FALLBACK)
            fresh_problem = replace(
                swing_problem(self.settings, self.target_dx, tuple(start), first=False,
                              bent=True),
                terminal_height=stored.plan.problem.terminal_height,
            )
            fresh = plan_bent_swing(fresh_problem, stored.params)
            self.replans.append(fresh)
            if fresh.converged:
                return self._remember(index, _reference(fresh, stored.params, self.settings))
            return stored
        walked, reached = continue_start(
            replace(problem, max_iterations=SwingProblem.max_iterations),
            stored.params, seed.plan, start,
        )
        self.replans.append(walked)
        if reached >= 1.0 and walked.converged:
            return self._remember(index, _reference(walked, stored.params, self.settings))
        return stored

    def _remember(self, origin: int, reference: SwingReference) -> SwingReference:
        """Keep the last few re-planned swings as warm starts for the next grasps."""
        self._replanned = (self._replanned + [(origin, reference)])[-REPLAN_MEMORY:]
        return reference

    def planning_summary(self) -> dict:
        """What the planner did: the offline swings and the re-plans at the grasps.

        Returns a JSON-ready dict: ``offline_swings`` and ``replans`` (each with
        ``converged``, ``terminal_residual`` (rad, rad/s), ``iterations`` and
        ``solve_time_s``) and ``planning_time_s`` (wall time of the construction, s).
        """

        def describe(plan: SwingPlan) -> dict:
            return {
                "converged": bool(plan.converged),
                "terminal_residual": float(plan.max_defect),
                "iterations": int(plan.iterations),
                "solve_time_s": float(plan.solve_time_s),
            }

        return {
            "offline_swings": [describe(swing.plan) for swing in self.swings],
            "replans": [describe(plan) for plan in self.replans],
            "planning_time_s": float(self.planning_time_s),
        }

    def _swing_index(self, grasps: int) -> int:
        """Which offline swing serves the swing after ``grasps`` grasps.

        Beyond the planned list the stretched gait repeats its last swing (it is periodic);
        the bent gait alternates between its last two (its swings alternate between ending
        with the body swinging fast and slowly, a period of two: docs/tuned_controller.md,
        "A gait of period two").
        """
        last = len(self.swings) - 1
        if grasps <= last:
            return grasps
        if self.bent and last >= 1:
            return last - 1 + (grasps - last - 1) % 2
        return last

    def _swing_for(self, grasps: int) -> SwingReference:
        return self.swings[self._swing_index(grasps)]

    # -- the control law -----------------------------------------------------------------
    def _fallback(self, x: NDArray, index: int) -> float:
        ref = self._reference
        k = min(index, ref.length - 1)
        u = ref.torque_at(np.array([k]))[0] + float(ref.lqr_gain[k, 0] @ (x - ref.state_at(
            np.array([k]))[:, 0]))
        return float(np.clip(u, -self.params.tau_max, self.params.tau_max))

    def compute(self, measurement: Measurement) -> float:
        """Torque for the next sample period, N m (finite, within +-tau_max)."""
        tic = time.perf_counter()
        if measurement.grasp_count > self._grasps:
            self._grasps = measurement.grasp_count
            self._reset_swing(self._replan(measurement), measurement.time)
        ref = self._reference
        params = ref.params
        settings = self.settings
        n = settings.horizon
        T = self.sample_time
        tau = self.params.tau_max
        index = int(round((measurement.time - self._swing_start) / T)) + self._lead
        # Continuous angles: the representation nearest the reference (see unwrap_to).
        x = unwrap_to(measurement.state, ref.states[:, min(index, ref.length)])
        if self._lead:
            x = rk4_step(x, self._pending, T, params)
        stages = index + self._stage_offsets

        # Successive linearisation along the shifted previous prediction (one batch call).
        a, b, c = self._prediction_model(self._x_bar[:, :n], self._u_bar, params, T)

        # Outputs: the state, and the gripper's position and velocity linearised at the
        # prediction (rows weighted only near the grasp, where they decide success; elsewhere
        # they stay zero and are not computed). The stages from first_near on are near.
        planned = ref.plan.torques.size
        first_near = min(max(planned - settings.grasp_window - (index + 1), 0), n)
        near = first_near < n
        later = self._grasps > 0  # the second or a later swing of the run
        tight = later or self.bent
        guarded = later and not self.bent and settings.later_capture_guard > 0 and near
        c_out = self._c_out
        d_out = self._d_out
        r_out = self._r_out
        r_out[:, :6] = ref.state_at(stages).T
        if near:
            rows, offsets = gripper_output_map(self._x_bar[:, 1 : n + 1], params)
            c_out[:, 6:] = rows
            d_out[:, 6:] = offsets
            r_out[:, 6:] = ref.gripper[:, np.minimum(stages, ref.length)].T
            if guarded:
                r_out[:, GRIPPER_HEIGHT_OUTPUT] -= settings.later_end_height
        else:
            c_out[:, 6:] = 0.0
            d_out[:, 6:] = 0.0
            r_out[:, 6:] = 0.0
        q = self._q_out
        q[:first_near, 6:, 6:] = 0.0
        q[first_near:, 6:, 6:] = self._q_gripper_tight if tight else self._q_gripper
        last = min(stages[-1], ref.length)
        q[-1, :6, :6] = self._q + settings.terminal_scale * ref.lqr_cost[last]
        y_max = None
        if guarded:
            # Support frame of a later swing: the capture height is the line, y = 0, at the
            # near stages up to the planned end (stage index + 1 + k <= planned).
            guard_end = max(planned - index, first_near)
            y_max = self._y_max
            y_max.fill(np.inf)
            y_max[first_near:guard_end, 0] = -settings.later_capture_guard
        solution = self._mpc.solve(
            x, a, b, c, c_out, d_out, r_out, q, self._r,
            u_ref=ref.torque_at(stages - 1)[:, None], y_max=y_max,
        )
        if solution.solved:
            u_seq = solution.u[:, 0]
            u = min(max(float(u_seq[0]), -tau), tau)
            # Next linearisation points: this prediction, shifted by one sample.
            self._x_bar = solution.x[self._shifted_stages].T
            self._u_bar = np.concatenate([u_seq[1:], ref.torque_at(stages[-1:])])
        else:
            self.stats.qp_failures += 1
            self.stats.fallbacks += 1
            u = self._fallback(x, index)
            shifted = index + 1 + np.arange(n + 1)
            self._x_bar = ref.state_at(shifted)
            self._u_bar = ref.torque_at(shifted[:-1])
        self._pending = u
        self.stats.solve_times_s.append(time.perf_counter() - tic)
        return u


def tuned_settings(**changes: float) -> TunedSettings:
    """The default settings with some keys changed (validated)."""
    settings = replace(TunedSettings(), **changes)
    settings.validate()
    return settings
