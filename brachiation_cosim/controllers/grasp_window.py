"""The grasp-window controller: successive linearisation to the grasp, one ProxSuite QP a sample.

Why it is built this way. A controller that tracks a time-indexed swing and plans the grasp at
the apex of the gripper's path, exactly at the line, needs that apex to ~0.01 mm: near the
line the gripper decelerates at ~10 m/s^2, so its speed at the capture height is set by how
far below the apex that height lies, and a few per cent of model error move the apex by more
than the whole speed budget. This controller reduces that sensitivity in four ways, recovers
from a miss, and makes misses likelier than impacts (parts 6 and 7):

1. **The grasp is a window, not an instant.** Each swing ends with an *approach segment* of
   ``approach_samples`` samples on which the gripper is to cross the capture height straight
   up at ``approach_speed`` (0.05 m/s), ``target_offset`` (2 mm) short of the target,
   ``approach_overshoot / approach_speed`` (50 ms) before the planned end.
2. **The approach follows what physics leaves free.** With the arms at rest the motor moves
   the gripper's acceleration along one direction only; its component across it is fixed by
   the pose (:func:`brachiation_cosim.model.free_gripper_acceleration`). The segment's
   reference accelerates the gripper by exactly that (:func:`approach_acceleration`):

    - at 2 l (stretched arms) it is ~0: the torque holds the gripper's vertical
      acceleration near zero and the capture height is crossed at ~0.05 m/s however early
      or late the gripper runs (the torque moves that acceleration by ~1.9 m/s^2 per N m
      there);
    - at bent poses (closer spacings, longer arms) it points down at 9-12 m/s^2: the
      gripper coasts to the line like a thrown ball, and the reference asks for the coast
      that crosses at the approach speed. A reference without it asks for a hover the
      robot cannot do, and the gripper crosses at > 0.4 m/s (measured at 1.8 l and 1.6 l).

    Near the stretched pose the arms can turn while the gripper is slow, so the rest value
    is trusted by a weight that falls to ~0 there (see :func:`approach_acceleration`).

3. **Feedback to the very end.** Every sample solves one Gauss-Newton step (the paper's
   successive linearisation, taken over the whole remaining swing) of the optimal-control
   problem *to the grasp*: the remaining torques are the QP's variables, the nonlinear
   model (RK4, 10 ms) is rolled out from the estimated state under the previous solution
   (shifted by one sample) and linearised along it, and the cost is
   ``torque_weight * sum(u^2)`` plus the approach-segment errors, a guard that keeps the
   gripper below the line before the segment, and the joint bounds (|theta_i| <= pi). The
   horizon shrinks to the planned grasp; if the gripper has not closed by then, it floats
   ``min_horizon`` samples ahead until ``grasp_window`` has passed. A trust region
   (``trust_region``, N m) bounds each sample's change of the plan.
4. **It learns the plant.** :class:`~brachiation_cosim.controllers.estimation.JointEstimator`
   filters the state and the masses, the link length and the joint frictions together,
   from the known start (at rest on the rungs) and every measurement, and through each grasp
   (:meth:`~brachiation_cosim.controllers.estimation.JointEstimator.through_grasp`); each
   sample plans from the filtered state with the current estimate.
   ``campaigns/estimators.toml`` compares it with the windowed
   :class:`~brachiation_cosim.controllers.estimation.ParameterEstimator`
   (``estimator = "window"``) and with no estimate (docs/grasp_window_controller.md).

5. **After a miss it tries again.** If the gripper has not closed ``grasp_window`` (0.05 s)
   after the planned end, it has passed below the line. The controller plans a new swing
   that falls back, swings back and returns to the approach (:class:`_Replan`): its first
   guess is the cheapest of ``retry_guesses`` whose swing back keeps the joints within
   +-pi (the planned swing run backwards from where it stands, then forwards again: the
   rigid-body dynamics are reversible in time; or the robot swinging back under the stop
   law, which also turns back before the start pose at 2 l), and the plan is made over the next
   ``replan_lead`` (0.3 s) in the loop's own thread, ``replan_iterations_per_sample`` (2)
   line-search iterations a sample once its torque is out
   (:meth:`GraspWindowController.after_answer`), while the loop
   applies the guess's first torques. The new swing keeps the gripper
   ``retry_clearance`` below the line until its approach, the hand stays open while it
   swings (:attr:`GraspWindowController.gripper_open`), and the estimator, which has seen a
   whole swing, averages over longer (``retry_process_std``, and so on every later
   transfer). The new swing is pulled towards the state the offline plan grasps in
   (``retry_grasp_weight``), where the next transfer's plan starts, and keeps its joints
   ``retry_joint_margin`` inside +-pi. Up to ``attempts`` (4) in all; if no guess swings
   back within +-pi, the controller stops with the reason, and the hand stays open.
6. **The first attempt aims low where the gripper coasts.** A miss can be tried again, a
   crossing that is too fast cannot: the first attempt of the first transfer aims its apex
   ``identification_depth`` (0.6 mm) below the capture height, scaled by
   :func:`coast_weight` (~1 at bent grasps, ~0.02 at 2 l, where the motor regulates the
   climb), and the estimator learns the plant on it.
7. **It closes only on a crossing slow enough.** A crossing that is too fast is an impact;
   one that the hand lets pass is a miss. While another attempt remains, the hand stays
   open through a crossing that the filtered state and the plan predict faster than
   ``closing_speed`` (0.1 m/s) with ``closing_confidence`` (1) standard deviations of the
   filter to spare (:meth:`GraspWindowController.predicted_crossing`); the gripper passes
   the capture height, falls back, and the next attempt follows. A filtered gripper
   already above the capture height and rising crosses now (the plant's is still below).

The horizontal error on the segment is weighted at ``weight_horizontal`` (1e5 per m^2: 1 cm
costs as much as 3 mm of height): at 2 l the gripper's horizontal position barely depends on
the joints, and a heavier weight pulls the arms into a fight with the swing; at bent poses
it is what puts the gripper within the 1 cm.

The QP has only box constraints (``|u| <= tau_max``, intersected with the trust region) and a
Hessian ``2 (torque_weight + damping) I + 2 J^T W J``, built once per horizon length in
ProxSuite's dense solver, updated and warm-started from the shifted solution.

The swing (``swing_duration`` 0.9 s, the duration of least cost at 2 l, 1.8 l and 1.6 l among
0.7-1.2 s, measured) is planned offline by the same step iterated with a line search from
zero torque. After the grasp the controller's work is done: it damps the body joint
(``stop_damping``) and says so in ``stopped_reason``. If the last attempt misses too, the
transfer has failed: the controller stops trying, damps the body joint and reports
``stopped_reason`` in its planning summary (``metrics.json``), with the attempts made.

Several transfers (``cycles = K``). Each later swing is planned offline, from zero torque,
from the state the model predicts after the grasp before it (:func:`model.grasp_transition`:
the arms swap roles, in the model and in the estimators, and the new pivot lies at the
capture height, ``capture_tolerance`` below the line, so later swings are planned to cross
the line's capture height relative to it). Online, each swing starts with its plan and the
measured post-grasp state, and the first attempt of every transfer but the last is pulled
towards the state its plan grasps in (``handover_weight``): the next plan starts there.
Left free, a grasp could leave the body turning at twice the rate the next plan starts
with, and the body joint passed +pi in the next swing (measured at 1.8 l).

Limits. At 2 l the grasp leaves the shoulder above the line, so the new holding arm starts
beyond -pi and the second transfer fails (keeping the shoulder below made the first grasp
cross at 0.09-0.12 m/s, measured). At bent poses the coast to the line puts the apex within
v^2 / (2 a) of the capture height (0.41 mm at 1.8 l), and the measurement noise of the
campaigns lets no estimator know the gripper's height that well:
:mod:`brachiation_cosim.analysis.capture_limits` bounds the success of one swing at ~77 %
there, whatever the controller, for one swing. A miss (apex below the capture height) is
tried again; a crossing that is too fast is an impact, and ends the transfer: hence the
first attempt's low aim.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import proxsuite
from numpy.typing import NDArray

from .. import model, native, progress
from ..errors import ConfigError
from ..model import RobotParameters
from .base import ControllerStats, Measurement
from .discrete_model import (
    closed_loop_sensitivities,
    gripper_output_map,
    rk4_step,
    rk4_step_with_jacobians,
    rollout_with_feedback,
    stage_sensitivities,
)
from .estimation import ESTIMATED_PARAMETERS, JointEstimator, ParameterEstimator

__all__ = ["PRESETS", "GraspWindowController", "GraspWindowSettings", "gripper_outputs"]



#: The kinds of first guess of a new attempt's swing (:attr:`GraspWindowSettings.retry_guesses`).
RETRY_GUESSES = ("reversed", "passive")


@dataclass(frozen=True)
class GraspWindowSettings:
    """Keys of the ``[grasp_window]`` table (see the module docstring for the design).

    Attributes
    ----------
    sample_time : float
        T, s (the communication step of the co-simulation).
    swing_duration : float
        Planned time from release to grasp, s.
    approach_samples : int
        Samples of the approach segment at the end of each swing (>= 1).
    approach_speed : float
        Upward gripper speed along the approach segment, m/s (> 0, below the success speed).
    approach_overshoot : float
        Height of the segment's end above the capture height, m: the capture height is
        crossed ``approach_overshoot / approach_speed`` before the planned end.
    target_offset : float
        The segment runs this far short of the target, m: at 2 l the target itself is the
        stretched arm, a singular pose that cannot be approached from below.
    capture_tolerance : float
        The FMU's capture height below the line, m (its ``capture_tolerance`` parameter).
    capture_speed : float
        The success speed of a grasp, m/s: arm rates that keep the gripper slower than this
        set how far the approach's free acceleration is trusted near the stretched pose
        (:func:`approach_acceleration`).
    weight_height, weight_horizontal : float
        Weights of the gripper's height and horizontal position errors on the segment, 1/m^2.
    weight_vertical_speed, weight_horizontal_speed : float
        Weights of the gripper's velocity errors on the segment, (s/m)^2.
    guard_margin : float
        For ``guard_samples`` samples before the segment the gripper is kept at least this
        far below the capture height, m (a one-sided penalty with ``weight_height``): a
        gripper that rises to the line early is captured short of the target. (Not from the
        start: the released gripper starts on the line.)
    guard_samples : int
        Samples before the segment that carry the guard.
    torque_weight : float
        Weight of sum(u^2) over the swing, 1/(N m)^2: the energy-like part of the cost.
    power_weight : float
        Extra weight of u^2 per (rad/s)^2 of the body joint's rate, 1/(N m rad/s)^2: makes
        torque cheap where the motor does little work. 1e-2 lowers the motor energy from a
        median of 5.2 J to 3.6 J in the 2 l Monte Carlo (98/100 either way) but with the
        torque one sample late 88/100 succeed instead of 96/100 (measured), so it is off.
    joint_margin : float
        The holding arm's angle is kept within +-(pi - joint_margin) by a one-sided penalty
        (``weight_height`` per rad^2), rad; the start pose lies on -pi, so with 0 only
        excursions beyond it are penalised.
    damping : float
        Levenberg-Marquardt damping of the online step, 1/(N m)^2.
    trust_region : float
        Largest change of any planned torque in one sample, N m. With the damping, it keeps
        the online plan near the offline swing while the estimate of the plant settles: an
        early, noisy estimate otherwise re-plans the swing into another one (at 2 l with
        longer arms, one that overshoots the target and grasps on the other side of the line,
        too fast or off target; see docs/grasp_window_controller.md).
    min_horizon : int
        Samples the horizon keeps after the planned grasp time.
    free_samples, block_samples : int
        Input blocking of the per-sample QP: the first ``free_samples`` torques move one
        by one, the later ones in blocks of ``block_samples`` (1: no blocking). The
        offline plans move every torque.
    estimate_parameters : bool
        Learn the plant's masses, length and friction from the measured motion and plan
        with the estimate (:mod:`brachiation_cosim.controllers.estimation`).
    estimator_window : int
        Samples per prediction window of the estimator.
    estimator_angle_std, estimator_rate_std : float
        Measurement noise the estimator assumes on the angles (rad) and rates (rad/s).
    estimator : {"window", "joint"}
        ``"window"``: :class:`~.estimation.ParameterEstimator` (the parameters from windows of
        ``estimator_window`` samples, planning from the raw measurement); ``"joint"``:
        :class:`~.estimation.JointEstimator` (state and parameters in one filter from the
        known start, planning from the filtered state).
    process_acceleration_std : float
        Process noise of the joint estimator, rad/s^2.
    grasp_window : float
        Time after the planned grasp within which the gripper must close, s; then the
        transfer is given up (see the module docstring).
    plan_iterations : int
        Line-searched Gauss-Newton iterations of each offline plan.
    attempts : int
        Approaches per transfer (>= 1). After a miss (no grasp ``grasp_window`` after the
        planned time) the controller swings back and tries again, up to this many times in
        all; the new swing is planned during ``replan_lead`` (:class:`_Replan`).
    retry_guesses : tuple of str
        The candidate first guesses of a new attempt's swing: of those whose swing back
        keeps every joint within +-pi (in the model's rollout from the state at the miss),
        the one of least cost is planned from (on a tie, the earlier in the list), and if
        none does the controller stops:

        - ``"reversed"``: the swing just flown, played backwards from where it stands, then
          forwards again (rigid-body dynamics are reversible in time; only the friction
          breaks the symmetry);
        - ``"passive"``: the robot swinging back and forth under the stop law (the body joint
          damped by ``stop_damping``) for one swing duration, then the planned swing.

        At 2 l the reversed swing returns onto the start pose, on -pi, and sets the body
        spinning in the model; the passive one turns back before it.
    retry_grasp_weight : float
        A new attempt's swing is pulled towards the state in which the offline plan grasps
        (its angles at this weight per rad^2, its rates at a tenth of it per (rad/s)^2, at
        the same number of samples before the end): the next transfer's offline plan starts
        from there. Without it a grasp on a later attempt left the robot in a state the next
        plans were not made for, and five noise-free transfers at 1.8 l with arms 2 % longer
        spun off on the third (measured; 0 switches it off).
    retry_joint_margin : float
        A new attempt's swing keeps every joint within +-(pi - retry_joint_margin), rad (the
        same one-sided penalty): it starts inside the bounds, and a plan that rides on +-pi
        leaves the plant beyond it by the estimate's error (1e-4 rad beyond, measured at
        1.8 l). The first swing keeps ``joint_margin``: at 2 l it starts on -pi.
    handover_weight : float
        The first attempt of every transfer but the last is pulled the same way towards the
        state in which its offline plan grasps (angles per rad^2, rates at a tenth per
        (rad/s)^2): the grasp hands the robot over to the next plan, which starts from
        there (0 switches it off).
    retry_clearance : float
        A new attempt's swing keeps the gripper this much further below the guard height
        until ``guard_samples`` before its segment, m: it swings back towards the rung it
        left, and must not close on it.
    closing_speed : float
        The fastest crossing the hand may close on, m/s (the grasp's success speed). While
        another attempt remains, the hand stays open through a crossing that the estimate
        predicts faster than this with ``closing_confidence`` standard deviations to spare:
        the gripper then passes the capture height, falls back, and the transfer goes on as
        after a miss, where a closure would have been an impact that ends it.
    closing_confidence : float
        Standard deviations of the predicted squared crossing speed (from the joint
        estimator's covariance) that the closing rule keeps below ``closing_speed**2``;
        a negative value switches the rule off (the hand closes on any crossing).
    closing_lookahead : int
        Samples ahead over which the closing rule looks for the next crossing (>= 1).
    replan_lead : float
        A new attempt's swing starts this long after the miss is declared, s: the loop
        applies the first torques of the plan's guess meanwhile and runs
        ``replan_iterations_per_sample`` iterations of its plan a sample, from the state the
        model predicts at the swing's start.
    replan_iterations_per_sample : int
        Line-search iterations of a new attempt's plan per sample of ``replan_lead`` (from
        its second sample: the first computes the guesses). One iteration of a ~1.6 s swing
        takes ~1 ms. Two a sample leave the plan nearer its optimum when the swing starts.
        On the plants of ``campaigns/robustness.toml``, one / two / three a sample: 2 l
        single transfers 80 / 88 / 91 of 100, five transfers at 1.8 l 87 / 90 / 87. With two
        those samples take ~2.4-2.6 ms, inside the 10 ms budget but over the 2 ms deadline;
        with three they took up to 11 ms with both cores busy.
    retry_process_std : float
        Process noise of the joint estimator from a new attempt on, and on every transfer
        after the first, rad/s^2 (> 0): the estimator has seen a whole swing by then, the
        parameters are known to a fraction of their prior, and a smaller process noise lets
        it average the measurements over longer (the gripper's height error near the grasp
        halves with 0.003, in place of ``process_acceleration_std``).
    identification_depth : float
        The first attempt of the first transfer aims this far below the capture height (m),
        scaled by :func:`coast_weight` at the grasp pose: where the gripper coasts to the
        line (bent grasps, weight ~1) its apex is aimed low, so that the noise more often
        leaves it below the line (a miss, tried again with the plant learnt from the swing)
        than above the apex window (an impact, which ends the transfer); at 2 l, where the
        motor regulates the climb, the weight is ~0.02 and the aim barely moves. Only where
        a second attempt is possible (:meth:`GraspWindowController._can_swing_back`); 0
        switches it off. It costs a swing's time and energy where the first swing misses
        (``campaigns/grasp_window.toml`` measures both).
    stop_damping : float
        Body-joint damping after a failed transfer, N m s/rad.
    qp_eps_abs : float
        ProxSuite's absolute tolerance for every QP (torques in N m; the Hessian's scale is
        set by the approach weights, 1e6 per m^2).
    qp_max_iter : int
        ProxSuite's iteration limit per QP of the online step and the offline plans: these
        box QPs take 5-30 iterations; one that needs more is a poor Gauss-Newton model, and
        its unfinished step still lies inside the trust region (offline, the line search
        rejects it).
    retry_qp_max_iter, retry_qp_max_iter_in : int
        ProxSuite's limits on the outer and inner iterations of each QP of a new attempt's
        swing (:class:`_Replan`): planned in the loop a sample at a time, its QPs must stay
        short. Far from its plan (a gripper that passed the line open) a QP can otherwise run
        to 200 x 40 inner iterations and 0.1-0.9 s; the unfinished step stays inside its
        bounds, and the line search rejects it if it does not lower the cost.
    line_search_factor : float
        Levenberg-Marquardt line search of the plans: the damping is divided by this after
        an accepted step and multiplied by its square after a rejected one (> 1).
    line_search_damping_min, line_search_damping_max : float
        Smallest damping of the line search, and the damping at which it ends, 1/(N m)^2.
    """

    sample_time: float = 0.01
    swing_duration: float = 0.9
    approach_samples: int = 12
    approach_speed: float = 0.05
    approach_overshoot: float = 2.5e-3
    target_offset: float = 2e-3
    capture_tolerance: float = 1e-3
    capture_speed: float = 0.2
    weight_height: float = 1e6
    weight_horizontal: float = 1e5
    weight_vertical_speed: float = 1e3
    weight_horizontal_speed: float = 1e3
    guard_margin: float = 2e-3
    guard_samples: int = 20
    torque_weight: float = 1e-3
    power_weight: float = 0.0
    joint_margin: float = 0.0
    damping: float = 1.0
    trust_region: float = 0.3
    min_horizon: int = 2
    free_samples: int = 10
    block_samples: int = 4
    estimate_parameters: bool = True
    estimator_window: int = 10
    estimator_angle_std: float = 1e-3
    estimator_rate_std: float = 1e-2
    estimator: str = "joint"
    process_acceleration_std: float = 0.05
    grasp_window: float = 0.05
    plan_iterations: int = 100
    attempts: int = 4
    retry_guesses: tuple[str, ...] = ("reversed", "passive")
    retry_grasp_weight: float = 100.0
    retry_clearance: float = 0.05
    retry_joint_margin: float = 0.05
    handover_weight: float = 100.0
    retry_process_std: float = 0.003
    identification_depth: float = 6e-4
    closing_speed: float = 0.1
    closing_confidence: float = 1.0
    closing_lookahead: int = 15
    replan_lead: float = 0.3
    replan_iterations_per_sample: int = 2
    stop_damping: float = 2.0
    qp_eps_abs: float = 1e-8
    qp_max_iter: int = 200
    retry_qp_max_iter: int = 30
    retry_qp_max_iter_in: int = 30
    line_search_factor: float = 3.0
    line_search_damping_min: float = 1e-6
    line_search_damping_max: float = 1e8

    def validate(self) -> None:
        """Raise ConfigError naming the first bad key."""
        positive = (
            "sample_time", "swing_duration", "approach_speed", "capture_tolerance",
            "weight_height", "weight_horizontal", "torque_weight", "trust_region",
            "grasp_window", "capture_speed", "replan_lead", "retry_process_std", "qp_eps_abs",
            "closing_speed",
            "line_search_damping_min",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in (
            "approach_overshoot", "target_offset", "weight_vertical_speed",
            "weight_horizontal_speed", "guard_margin", "power_weight", "joint_margin",
            "damping", "stop_damping", "process_acceleration_std", "retry_clearance",
            "retry_grasp_weight", "retry_joint_margin", "handover_weight",
            "identification_depth",
        ):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if not self.retry_guesses or any(
            g not in RETRY_GUESSES for g in self.retry_guesses
        ):
            raise ConfigError(
                f"retry_guesses: must be a non-empty list of {', '.join(RETRY_GUESSES)}, got "
                f"{list(self.retry_guesses)}"
            )
        if self.estimator not in ("window", "joint"):
            raise ConfigError(f"estimator: must be 'window' or 'joint', got {self.estimator!r}")
        if self.free_samples < 0:
            raise ConfigError(f"free_samples: must be >= 0, got {self.free_samples}")
        if self.guard_samples < 0:
            raise ConfigError(f"guard_samples: must be >= 0, got {self.guard_samples}")
        for name in ("estimator_angle_std", "estimator_rate_std"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name}: must be >= 0, got {getattr(self, name)}")
        for name in (
            "approach_samples", "estimator_window", "min_horizon", "plan_iterations",
            "block_samples", "attempts", "replan_iterations_per_sample", "qp_max_iter",
            "retry_qp_max_iter", "retry_qp_max_iter_in", "closing_lookahead",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if not self.line_search_factor > 1.0:
            raise ConfigError(
                f"line_search_factor: must be > 1, got {self.line_search_factor}"
            )
        if not self.line_search_damping_max > self.line_search_damping_min:
            raise ConfigError(
                "line_search_damping_max: must be above line_search_damping_min, got "
                f"{self.line_search_damping_max}"
            )
        if self.swing_samples <= self.approach_samples:
            raise ConfigError(
                f"swing_duration: {self.swing_duration} s leaves no samples before the "
                f"{self.approach_samples}-sample approach"
            )

    @property
    def swing_samples(self) -> int:
        """Samples from release to the planned grasp."""
        return int(round(self.swing_duration / self.sample_time))

    def build(self, model_params: RobotParameters, run: Any) -> GraspWindowController:
        """The controller for a run with this configuration."""
        return GraspWindowController(
            model_params,
            self,
            target_dx=run.target_distance,
            start_state=np.asarray(run.initial_state, dtype=float),
            actuation_delay=getattr(run, "actuation_delay", "none"),
            transfers=max(int(getattr(run, "cycles", 1)), 1),
        )


PRESETS = {
    "grasp_window": {
        "controller": "grasp_window",
        # four attempts: the swing (0.9 s), its grasp window and three swings back and forth
        "stop_time": 7.5,
        "start_state": "rungs",
        "grip": True,
        "cycles": 1,
        "grasp_window": {},
    },
}


def gripper_outputs(x: NDArray, params: RobotParameters) -> tuple[NDArray, NDArray]:
    """The free gripper's (x, y, vx, vy) in the support frame and their Jacobian in the state.

    Parameters
    ----------
    x : ndarray, shape (6,) or (6, k)
        theta1..3 (rad), omega1..3 (rad/s); a batch of k states as columns.
    params : RobotParameters
        The link length ``l`` is used.

    Returns
    -------
    z : ndarray, shape (4,) or (k, 4)
        Position (m) and velocity (m/s) of the gripper relative to the pivot.
    jacobian : ndarray, shape (4, 6) or (k, 4, 6)
        dz/dx.
    """
    x = np.asarray(x, dtype=float)
    single = x.ndim == 1
    points = np.ascontiguousarray(x.reshape(6, -1))
    # The linearisation of both MPCs (a C kernel): the outputs are its rows times the point
    # plus its offsets.
    jac, offsets = gripper_output_map(points, params)
    z = offsets + np.einsum("kij,jk->ki", jac, points)
    return (z[0], jac[0]) if single else (z, jac)


def approach_acceleration(
    gripper_xy: NDArray, params: RobotParameters, shoulder_below: bool, capture_speed: float
) -> NDArray:
    """The acceleration the gripper cannot escape as it reaches ``gripper_xy``, m/s^2.

    :func:`model.free_gripper_acceleration` gives it for arms at rest, trusted by
    :func:`coast_weight` (the rest value says little near the stretched pose).
    """
    free_x, free_y, weight = _free_and_weight(gripper_xy, params, shoulder_below, capture_speed)
    return np.array([free_x * weight, free_y * weight])


def coast_weight(
    gripper_xy: NDArray, params: RobotParameters, shoulder_below: bool, capture_speed: float
) -> float:
    """How far the gripper coasts to ``gripper_xy``, in [0, 1).

    A gripper slower than ``capture_speed`` leaves the arms at rest only up to rates of
    ``capture_speed / s`` (s the smallest singular value of the arms' Jacobian), whose
    centripetal accelerations, ``l (capture_speed / s)^2``, the torque does not reach either.
    Near the stretched pose s vanishes: the gripper can be slow while the arms turn, and the
    motor regulates its climb. The weight ``|free|^2 / (|free|^2 + centripetal^2)`` of the
    free acceleration ``free`` (:func:`model.free_gripper_acceleration`) says which: ~0.02
    at 2 mm short of 2 l with ``capture_speed`` 0.2 m/s, ~1 at 1.8 l and below, where the
    gripper coasts to the line like a thrown ball.
    """
    return _free_and_weight(gripper_xy, params, shoulder_below, capture_speed)[2]


def _free_and_weight(
    gripper_xy: NDArray, params: RobotParameters, shoulder_below: bool, capture_speed: float
) -> tuple[float, float, float]:
    """The free acceleration at the pose (x, y, m/s^2) and its :func:`coast_weight`."""
    theta1, theta3 = model.arm_pose(gripper_xy, params, shoulder_below, nearest=True)
    _, _, free_x, free_y = model.free_acceleration_components(
        theta1, theta1 + theta3, params.g
    )
    # The arms' Jacobian d(gripper)/d(theta1, theta3) = l [n1 + n3, n3], n(phi) = (-sin, cos),
    # and its smallest singular value in closed form (numpy's SVD of a 2x2 costs more than
    # the rest of this function): |det| over the largest, s_max^2 = (S + sqrt(S^2 - 4 det^2))
    # / 2 with S the sum of its squares, free of cancellation near the stretched pose.
    n1x, n1y = -math.sin(theta1), math.cos(theta1)
    n3x, n3y = -math.sin(theta1 + theta3), math.cos(theta1 + theta3)
    l2 = params.l * params.l
    squares = l2 * ((n1x + n3x) ** 2 + (n1y + n3y) ** 2 + n3x**2 + n3y**2)
    det = l2 * (n1x * n3y - n3x * n1y)
    largest = math.sqrt(0.5 * (squares + math.sqrt(max(squares**2 - 4.0 * det**2, 0.0))))
    smallest = abs(det) / largest if largest > 0.0 else 0.0
    if smallest <= 0.0:
        return free_x, free_y, 0.0
    centripetal = params.l * (capture_speed / smallest) ** 2
    size = free_x * free_x + free_y * free_y
    return free_x, free_y, size / (size + centripetal**2)


@lru_cache(maxsize=1024)
def _block_starts(n: int, free_samples: int, block_samples: int) -> tuple[NDArray, NDArray]:
    """:meth:`_SwingProblem._blocking` (cached over the problems: the horizon shrinks by one
    every sample, so a problem sees each n once, and the swings after the first see the
    same n again). The arrays are read-only."""
    free = min(free_samples, n)
    starts = np.array([*range(free), *range(free, n, block_samples)], dtype=np.intc)
    moves = np.repeat(np.arange(starts.size), np.diff(np.append(starts, n)))
    starts.flags.writeable = False
    moves.flags.writeable = False
    return starts, moves


def blocking_matrix(starts: NDArray, n: int) -> NDArray:
    """The (n, m) 0/1 matrix that maps m block moves to n torques: move c sets the torques
    ``starts[c] .. starts[c + 1] - 1`` (the last one to the end)."""
    starts = np.asarray(starts)
    matrix = np.zeros((n, starts.size))
    ends = np.r_[starts[1:], n]
    for column, (first, last) in enumerate(zip(starts, ends, strict=True)):
        matrix[first:last, column] = 1.0
    return matrix


def _crossing_speed2(
    outputs: NDArray, jacobians: NDArray, height: NDArray, k: int, h: float
) -> tuple[float, NDArray]:
    """The squared speed at which the gripper crosses the capture height in the step after
    sample ``k`` of a rollout ((m/s)^2), from its ``outputs`` and their ``jacobians``
    (:func:`gripper_outputs`) and ``height`` above the capture height (m) per sample; and
    the gradient of its vertical part in the state at sample k. Within the step the
    vertical acceleration is taken as constant, so the crossing speed follows from the
    height still to climb."""
    vy = outputs[k, 3]
    accel = (outputs[k + 1, 3] - vy) / h
    vy2 = max(vy * vy - 2.0 * accel * height[k], 0.0)
    # The horizontal speed where the climb reaches the height (linear within the step).
    climb = math.sqrt(vy2)
    tau = (climb - vy) / accel if abs(accel) > 1e-12 else -height[k] / max(vy, 1e-12)
    share = min(max(tau / h, 0.0), 1.0)
    vx = outputs[k, 2] + share * (outputs[k + 1, 2] - outputs[k, 2])
    # d(vy^2 at the crossing) = 2 vy dvy - 2 accel dy at sample k.
    gradient = 2.0 * vy * jacobians[k, 3] - 2.0 * accel * jacobians[k, 1]
    return vx * vx + vy2, gradient


@native.accelerated(native.rollout_with_jacobians)
def rollout_with_jacobians(
    start: NDArray, torques: NDArray, h: float, params: RobotParameters
) -> tuple[NDArray, NDArray, NDArray]:
    """The RK4 rollout from ``start`` (6,) under ``torques`` (n,), N m, each held over its
    step of ``h`` s, and the Jacobians of its steps: states (6, n + 1), ``a`` (n, 6, 6) =
    d x_{k+1}/d x_k and ``b`` (n, 6, 1) = d x_{k+1}/d u_k (rad, rad/s; N m). Runs as the C
    kernel :func:`brachiation_cosim.native.rollout_with_jacobians` (one pass) when
    available."""
    n = torques.size
    states, _ = rollout_with_feedback(
        start, np.zeros((6, n + 1)), torques, np.zeros((n, 1, 6)), h, math.inf, params
    )
    _, a, b = rk4_step_with_jacobians(states[:, :n], torques, h, params)
    return states, a, b


@native.accelerated(native.swing_step_qp)
def swing_step_qp(
    states: NDArray,
    a_mat: NDArray,
    b_mat: NDArray,
    torques: NDArray,
    params: RobotParameters,
    torque_weights: NDArray,
    damping: float,
    first: int,
    references: NDArray,
    weights: NDArray,
    guard_start: int,
    guard_height: float,
    weight_height: float,
    joint_bound: float,
    starts: NDArray | None,
    trust_region: float,
    tau_max: float,
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """The box QP of one Gauss-Newton step of :class:`_SwingProblem` from its rollout.

    ``minimise 0.5 v' hessian v + gradient' v  s.t.  lower <= v <= upper`` over the moves v
    (the torques' changes: ``du = blocks v``, ``blocks`` the 0/1 matrix of the blocking
    (:func:`blocking_matrix`); ``du = v`` without blocking), the cost
    linearised along the rollout (sensitivities ``S_k = dx_k/du`` from its RK4 Jacobians):
    ``sum_k w_k (u_k + du_k)^2 + damping |du|^2`` plus the approach segment's weighted
    output errors (stages ``first..n``), the guard's heights above ``guard_height`` (stages
    ``guard_start..first-1``) and the joints beyond ``joint_bound`` (stages 1..n), both
    one-sided with ``weight_height``. The box keeps ``|u + du| <= tau_max`` and ``|du| <=
    trust_region`` (a block's move: for every torque of the block). Runs as the C kernel
    :func:`brachiation_cosim.native.swing_step_qp` when available (the same to rounding).

    Parameters
    ----------
    states : ndarray, shape (6, n + 1)
        The rollout from the current state under ``torques`` (rad, rad/s).
    a_mat, b_mat : ndarray, shapes (n, 6, 6), (n, 6, 1)
        The Jacobians of its steps (:func:`rollout_with_jacobians`).
    torques : ndarray, shape (n,)
        N m.
    params : RobotParameters
        The model.
    torque_weights : ndarray, shape (n,)
        Weights of u_k^2, 1/(N m)^2.
    damping : float
        1/(N m)^2.
    first : int
        The segment's first stage (1..n).
    references : ndarray, shape (n + 1 - first, 4)
        The gripper's (x, y, vx, vy) references there, m and m/s.
    weights : ndarray, shape (4,)
        Their weights, 1/m^2 and (s/m)^2.
    guard_start : int
        The guard's first stage (1..first).
    guard_height : float
        m, relative to the pivot.
    weight_height : float
        1/m^2 (the guard), 1/rad^2 (the joint bounds).
    joint_bound : float
        rad.
    starts : ndarray of int, shape (m,), or None
        The input blocking: the first torque of each block (``_SwingProblem._blocking``),
        None for none.
    trust_region, tau_max : float
        N m.

    Returns
    -------
    hessian : ndarray, shape (m, m)
    gradient, lower, upper : ndarray, shape (m,)
    """
    n = torques.size
    # dx_k/du for every stage (the C kernel of the planner, with no feedback).
    sens, _ = closed_loop_sensitivities(a_mat, b_mat, np.zeros((n, 1, 6)))
    weights_u = torque_weights
    limit = tau_max
    lower = np.maximum(-limit - torques, -trust_region)
    upper = np.minimum(limit - torques, trust_region)
    # Moves blocked or not, the QP is built in the space of its variables: each block of
    # least-squares rows is mapped there before its product (cheaper than forming the
    # n x n Hessian and reducing it).
    blocks = None if starts is None else blocking_matrix(starts, n)
    if blocks is not None:
        # The blocks are disjoint, so a diagonal stays diagonal.
        hessian = np.diag(blocks.T @ (2.0 * (weights_u + damping)))
        gradient = blocks.T @ (2.0 * weights_u * torques)
        # A block's move must keep every torque of the block within its bounds.
        lower = np.maximum.reduceat(lower, starts)
        upper = np.minimum.reduceat(upper, starts)
    else:
        hessian = np.diag(2.0 * (weights_u + damping))
        gradient = 2.0 * weights_u * torques

    def variables(rows: NDArray) -> NDArray:
        return rows if blocks is None else rows @ blocks

    # The segment: every output of every stage, stacked into one least-squares block.
    stages = np.arange(first, n + 1)
    z, jac = gripper_outputs(states[:, stages], params)
    rows = variables(np.matmul(jac, sens[stages]).reshape(-1, n))
    error = (z - references).ravel()
    weights = np.tile(weights, stages.size)
    hessian += 2.0 * rows.T @ (weights[:, None] * rows)
    gradient += 2.0 * rows.T @ (weights * error)
    # The guard before it: the heights above the guard height only (one-sided).
    guard = np.arange(guard_start, first)
    if guard.size:
        l = params.l  # noqa: E741 - the paper's name
        x = states[:, guard]
        excess = l * (np.sin(x[0]) + np.sin(x[0] + x[2])) - guard_height
        above = guard[excess > 0.0]
        if above.size:
            _, jg = gripper_outputs(states[:, above], params)
            rows = variables(np.matmul(jg[:, 1:2, :], sens[above])[:, 0, :])
            hessian += 2.0 * weight_height * rows.T @ rows
            gradient += 2.0 * weight_height * rows.T @ excess[excess > 0.0]
    # The joint bounds (eq. 23) on every stage, one-sided: the start pose lies on the
    # holding arm's.
    beyond = np.maximum(np.abs(states[:3, 1:]) - joint_bound, 0.0)
    joints, stages_b = np.nonzero(beyond > 0.0)
    if joints.size:
        signs = np.sign(states[joints, stages_b + 1])
        rows = variables(signs[:, None] * sens[stages_b + 1, joints, :])
        hessian += 2.0 * weight_height * rows.T @ rows
        gradient += 2.0 * weight_height * rows.T @ beyond[joints, stages_b]
    return hessian, gradient, lower, upper


#: Relative weights of the angles (per rad^2) and rates (per (rad/s)^2) in a new attempt's
#: pull towards the offline plan's grasp state (``retry_grasp_weight``).
_GRASP_STATE_SCALE = np.array([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])


class _SwingProblem:
    """The optimal-control problem of one swing, and its Gauss-Newton step (one QP)."""

    def __init__(
        self,
        settings: GraspWindowSettings,
        params: RobotParameters,
        target_x: float,
        pivot_height: float = 0.0,
        guard_from_start: bool = False,
        grasp_state: tuple[int, NDArray] | None = None,
    ):
        self.settings = settings
        # A swing that starts below the line (a new attempt) is kept below it throughout; the
        # first swing starts with the released gripper on the line.
        self.guard_from_start = guard_from_start
        # (samples before the end, state): the state the swing is to grasp in.
        self.grasp_state = grasp_state
        weight = settings.retry_grasp_weight if guard_from_start else settings.handover_weight
        self._grasp_weights = weight * _GRASP_STATE_SCALE
        self.params = params
        s = settings
        # Heights are relative to the pivot. It lies on the line at the start; after a grasp
        # it is where the gripper was captured, capture_tolerance below the line.
        self.capture_height = -s.capture_tolerance - pivot_height
        self.target = np.array([target_x - s.target_offset, 0.0, 0.0, s.approach_speed])
        self.weights = np.array([
            s.weight_horizontal, s.weight_height, s.weight_horizontal_speed,
            s.weight_vertical_speed,
        ])
        self.guard_height = self.capture_height - s.guard_margin
        self.joint_bound = math.pi - (s.retry_joint_margin if guard_from_start else s.joint_margin)
        self._qps: dict[int, Any] = {}

    def _blocking(self, n: int) -> tuple[NDArray, NDArray]:
        """The first torque of each of the m block moves of n torques (the first
        ``free_samples`` one each, the rest in blocks of ``block_samples``, the last one
        shorter), and the move of each torque: shapes (m,) and (n,), int."""
        return _block_starts(n, self.settings.free_samples, self.settings.block_samples)

    def _clearance_stages(self, first: int) -> NDArray:
        """The stages of a new attempt's swing that keep ``retry_clearance``: from 1 to
        ``guard_samples`` before the segment (none for a first swing)."""
        if not self.guard_from_start or self.settings.retry_clearance <= 0.0:
            return np.arange(0)
        return np.arange(1, max(first - self.settings.guard_samples, 1))

    def _clearance_excess(self, states: NDArray, stages: NDArray) -> NDArray:
        """How far the gripper rises above the clearance height at ``stages``, m (0 below)."""
        heights = model.gripper_position(states[:3, stages], self.params)[1]
        depth = self.guard_height - self.settings.retry_clearance
        return np.maximum(heights - depth, 0.0)

    def _guard_start(self, first: int) -> int:
        """The guard's first stage, before the segment's ``first``."""
        if self.guard_from_start:
            return 1
        return max(first - self.settings.guard_samples, 1)

    def _joint_excess(self, theta: NDArray, bound: float | None = None) -> NDArray:
        """How far each joint is beyond +-bound (default :attr:`joint_bound`), rad (0
        inside), shape (3, k)."""
        bound = self.joint_bound if bound is None else bound
        return np.maximum(np.abs(theta) - bound, 0.0)

    def _torque_weights(self, states: NDArray, n: int) -> NDArray:
        """Per-sample weights of u^2: ``torque_weight`` plus ``power_weight`` times the body
        joint's rate squared along the rollout (the motor's power (u omega2)^2, its rate
        held fixed in the Gauss-Newton step)."""
        s = self.settings
        rate = states[4, :n]
        return s.torque_weight + s.power_weight * rate * rate

    def _references(self, n: int, stages: NDArray, states: NDArray) -> NDArray:
        """The segment's references at ``stages`` of a horizon of n samples, shape (k, 4).

        The gripper crosses the capture height at ``approach_speed`` straight up,
        ``approach_overshoot / approach_speed`` before the end, and follows the acceleration
        that no torque can change at the grasp pose (:func:`approach_acceleration`; the pose
        on the side of the line where the rollout ends with its shoulder).
        """
        s = self.settings
        lead = s.approach_overshoot / s.approach_speed
        crossing = np.array([self.target[0], self.capture_height])
        free = approach_acceleration(
            crossing, self.params, math.sin(states[0, -1]) < 0.0, s.capture_speed
        )
        # Column times row: np.outer's products, without its conversions (this runs every
        # sample, on arrays of a dozen elements).
        tau = ((stages - n) * s.sample_time + lead)[:, None]
        speed = np.array([0.0, s.approach_speed])
        refs = np.empty((stages.size, 4))
        refs[:, :2] = crossing + tau * speed + 0.5 * (tau * tau * free)
        refs[:, 2:] = speed + tau * free
        return refs

    def rollout(self, x0: NDArray, torques: NDArray) -> NDArray:
        n = torques.size
        states, _ = rollout_with_feedback(
            x0, np.zeros((6, n + 1)), torques, np.zeros((n, 1, 6)),
            self.settings.sample_time, math.inf, self.params,
        )
        return states

    def cost(self, x0: NDArray, torques: NDArray) -> float:
        states = self.rollout(x0, torques)
        total = float(self._torque_weights(states, torques.size) @ torques**2)
        n = torques.size
        first = max(n - self.settings.approach_samples, 1)
        stages = np.arange(first, n + 1)
        z, _ = gripper_outputs(states[:, stages], self.params)
        total += float(np.sum(self.weights * (z - self._references(n, stages, states)) ** 2))
        guard = self._guard_start(first)
        heights = model.gripper_position(states[:3, guard:first], self.params)[1]
        excess = np.maximum(heights - self.guard_height, 0.0)
        total += self.settings.weight_height * float(excess @ excess)
        clear = self._clearance_excess(states, self._clearance_stages(first))
        total += self.settings.weight_height * float(clear @ clear)
        stage = self._grasp_stage(n)
        if stage is not None:
            error = states[:, stage] - self.grasp_state[1]
            total += float(error @ (self._grasp_weights * error))
        beyond = self._joint_excess(states[:3, 1:])
        return total + self.settings.weight_height * float(np.sum(beyond**2))

    def step(
        self,
        x0: NDArray,
        torques: NDArray,
        damping: float,
        trust_region: float,
        blocked: bool = False,
    ) -> NDArray:
        """One Gauss-Newton step from ``torques``: the new torques (the QP's solution).

        ``blocked``: the step moves the torques beyond the first ``free_samples`` in blocks
        of ``block_samples`` (input blocking: a QP of ~40 variables instead of 100).
        """
        s = self.settings
        n = torques.size
        states, a, b = rollout_with_jacobians(x0, torques, s.sample_time, self.params)
        first = max(n - s.approach_samples, 1)
        start = self._guard_start(first)  # the first stage that carries a cost
        stages = np.arange(first, n + 1)
        starts, moves = self._blocking(n) if blocked else (None, None)
        hessian, gradient, lower, upper = swing_step_qp(
            states, a, b, torques, self.params, self._torque_weights(states, n),
            damping, first, self._references(n, stages, states), self.weights, start,
            self.guard_height, s.weight_height, self.joint_bound, starts,
            trust_region, self.params.tau_max,
        )
        self._add_attempt_rows(hessian, gradient, states, a, b, first, starts)
        m = gradient.size
        qp = self._qps.get(m)
        if qp is None:
            qp = proxsuite.proxqp.dense.QP(m, 0, 0, True)
            qp.settings.eps_abs = s.qp_eps_abs
            qp.settings.max_iter = s.retry_qp_max_iter if self.guard_from_start else s.qp_max_iter
            if self.guard_from_start:
                qp.settings.max_iter_in = s.retry_qp_max_iter_in
            qp.settings.verbose = False
            qp.init(hessian, gradient, None, None, None, None, None, lower, upper)
            self._qps[m] = qp
        else:
            qp.update(H=hessian, g=gradient, l_box=lower, u_box=upper)
        qp.solve()
        change = np.asarray(qp.results.x, dtype=float)
        if moves is not None:
            change = change[moves]  # blocks @ change: each torque takes its block's move
        limit = self.params.tau_max
        return np.clip(torques + change, -limit, limit)

    def _grasp_stage(self, n: int) -> int | None:
        """The stage of a horizon of n torques that the pull to the planned grasp acts on
        (:attr:`GraspWindowSettings.retry_grasp_weight`), or None: none is set, or that stage
        has passed (after the planned end the horizon floats shorter than the grasp's lead)."""
        if self.grasp_state is None or n - self.grasp_state[0] < 1:
            return None
        return n - self.grasp_state[0]

    def _add_attempt_rows(
        self, hessian: NDArray, gradient: NDArray, states: NDArray, a: NDArray, b: NDArray,
        first: int, starts: NDArray | None,
    ) -> None:
        """Add the terms of this attempt's own to the QP, in place, in the Gauss-Newton form
        of the guard of :func:`swing_step_qp`: a new attempt's clearance (one-sided rows), and
        the pull to the planned grasp (a new attempt's, or a first attempt's hand-over to the
        next transfer). Both need the stages' sensitivities, computed once."""
        stages = self._clearance_stages(first)
        excess = self._clearance_excess(states, stages) if stages.size else np.zeros(0)
        above = stages[excess > 0.0]
        grasp = self._grasp_stage(a.shape[0])
        if not above.size and grasp is None:
            return
        n = a.shape[0]
        # The sensitivities of those stages only (a backward product each; all n + 1 of them
        # cost ~0.2 ms at a new attempt's ~160 samples).
        sens = stage_sensitivities(a, b, np.r_[above, [] if grasp is None else [grasp]]
                                   .astype(np.intc))
        blocks = None if starts is None else blocking_matrix(starts, n)
        if above.size:
            _, jac = gripper_outputs(states[:, above], self.params)
            rows = np.matmul(jac[:, 1:2, :], sens[:above.size])[:, 0, :]
            if blocks is not None:
                rows = rows @ blocks
            weight = self.settings.weight_height
            hessian += 2.0 * weight * rows.T @ rows
            gradient += 2.0 * weight * rows.T @ excess[excess > 0.0]
        if grasp is not None:
            rows = sens[-1] if blocks is None else sens[-1] @ blocks
            weights = self._grasp_weights
            hessian += 2.0 * rows.T @ (weights[:, None] * rows)
            gradient += 2.0 * rows.T @ (weights * (states[:, grasp] - self.grasp_state[1]))

    def plan(
        self, x0: NDArray, torques: NDArray, iterations: int, damping: float = 1.0
    ) -> tuple[NDArray, float]:
        """Line-searched Gauss-Newton iterations (Levenberg-Marquardt on the damping)."""
        search = _LineSearch(self, x0, torques, damping)
        for _ in range(iterations):
            if not search.iterate():
                break
        return search.torques, search.best


class _LineSearch:
    """Levenberg-Marquardt on the damping of :meth:`_SwingProblem.step`, one iteration at a
    time: a step is kept if it lowers the cost (the damping then falls), else the damping
    rises (``line_search_factor``); it ends when the damping exceeds
    ``line_search_damping_max``."""

    def __init__(
        self, problem: _SwingProblem, x0: NDArray, torques: NDArray, damping: float = 1.0,
        blocked: bool = False,
    ) -> None:
        self.problem, self.x0, self.blocked = problem, x0, blocked
        self.torques = np.array(torques, dtype=float)
        self.best = problem.cost(x0, self.torques)
        self.damping = damping

    def iterate(self) -> bool:
        """One iteration; False once the search has ended."""
        s = self.problem.settings
        if self.damping > s.line_search_damping_max:
            return False
        candidate = self.problem.step(
            self.x0, self.torques, self.damping, math.inf, blocked=self.blocked
        )
        value = self.problem.cost(self.x0, candidate)
        if value < self.best:
            self.torques, self.best = candidate, value
            self.damping = max(self.damping / s.line_search_factor, s.line_search_damping_min)
        else:
            self.damping *= s.line_search_factor**2
        return self.damping <= s.line_search_damping_max


def _swings_back(problem: _SwingProblem, states: NDArray, back: int) -> bool:
    """Whether the first ``back`` samples of a rollout of a swing-back guess (its reversed
    part) keep every joint within +-pi: a swing back, not a spin. The forward part after it
    is only a guess that the plan corrects; played from a state it does not fit it may turn
    the arms over near its end (measured at 1.6 l), which the plan removes."""
    return not np.any(problem._joint_excess(states[:3, : back + 1], math.pi) > 0.0)


class _Replan:
    """A new attempt's swing, planned over the samples before it starts.

    Each sample of the lead applies the guess's next torque (:meth:`torque`) and, once that
    torque is out, runs ``replan_iterations_per_sample`` iterations of the line search
    (:meth:`iterate`, :class:`_LineSearch`) from the guess, from the state the model predicts
    at the swing's start under those torques: the plan is ready when the swing starts (an
    SQP spread over the lead, in the loop's own thread).
    """

    def __init__(
        self, problem: _SwingProblem, start: NDArray, guess: NDArray, lead_torques: NDArray,
        start_time: float,
    ) -> None:
        self.problem = problem
        self.start_time = start_time
        self.lead_torques = list(lead_torques)
        self.iterations = 0
        # The online step's input blocking: a third of the variables, and a QP that stays
        # well conditioned when the swing is far from the guess.
        self._search = _LineSearch(problem, start, guess, blocked=True)

    def torque(self) -> float:
        """The guess's torque to apply now, N m."""
        return float(self.lead_torques.pop(0))

    def iterate(self, iterations: int) -> None:
        """Up to ``iterations`` iterations of the plan."""
        for _ in range(iterations):
            if not self._search.iterate():
                break
            self.iterations += 1

    @property
    def torques(self) -> NDArray:
        """The plan so far, N m per sample from the swing's start."""
        return self._search.torques


class GraspWindowController:
    """Shrinking-horizon successive-linearisation MPC to the grasp (see the module docstring).

    Parameters
    ----------
    params : RobotParameters
        The controller's (nominal) model.
    settings : GraspWindowSettings
        Tuning.
    target_dx : float
        Spacing of the grasps, m; must be 2 l of the model (see the module docstring).
    start_state : ndarray, shape (6,)
        The state at t = 0, for the offline plan.
    actuation_delay : {"none", "one-sample", "measured"}
        With "one-sample" the torque computed now is applied at the next sample: the
        controller plans from the state the model predicts there under the pending torque.
        With "measured" it is applied when the controller has computed it: the controller
        times itself, plans from the state the model predicts when its previous sample's
        computing time has passed (under the torque still on the motor), and its filter
        models each step as the two torques it was: the previous one until the actuator
        reported the new one on the motor (:attr:`Measurement.previous_actuation`, else the
        controller's own time), then the new one.
    """

    def __init__(
        self,
        params: RobotParameters | None = None,
        settings: GraspWindowSettings | None = None,
        *,
        target_dx: float | None = None,
        start_state: NDArray | None = None,
        actuation_delay: str = "none",
        transfers: int = 1,
    ) -> None:
        self.params = RobotParameters() if params is None else params
        self.transfers = int(transfers)
        self.settings = GraspWindowSettings() if settings is None else settings
        self.settings.validate()
        self.sample_time = self.settings.sample_time
        self.target_dx = 2.0 * self.params.l if target_dx is None else float(target_dx)
        if not 0.0 < self.target_dx <= 2.0 * self.params.l:
            raise ConfigError(
                f"target_dx: must lie in (0, 2 l = {2.0 * self.params.l:g} m], got "
                f"{self.target_dx:g}"
            )
        self.delayed = actuation_delay == "one-sample"
        self.timed = actuation_delay == "measured"
        start = model.PAPER_START_STATE if start_state is None else start_state
        self.start_state = np.asarray(start, dtype=float)
        self.stats = ControllerStats()
        self._estimator: ParameterEstimator | None = None
        started = time.perf_counter()
        self._plans = self._plan_swings()
        self._plan = self._plans[0]
        self.planning_time_s = time.perf_counter() - started
        self.reset(Measurement(time=0.0, state=self.start_state))

    def _plan_swings(self) -> list[dict[str, Any]]:
        """The offline plans of every transfer: each later swing from the state the model
        predicts after the grasp of the one before (:func:`model.grasp_transition`, the
        arms' roles swapped), planned from zero torque like the first (warm-started with the
        previous swing's torques, the planner ended in a violent swing of 20-30 N m that
        missed the line, measured at 1.8 l)."""
        plans = []
        params, start = self.params, self.start_state
        with progress.bar(self.transfers, "planning the swings", "swing") as swings:
            for index in range(self.transfers):
                problem = _SwingProblem(
                    self.settings, params, self.target_dx, self._pivot(index)
                )
                torques, cost = problem.plan(
                    start, np.zeros(self.settings.swing_samples), self.settings.plan_iterations
                )
                states = problem.rollout(start, torques)
                grasp = self._capture_sample(states, problem.capture_height)
                first, depth = torques, 0.0
                can_retry = self._can_swing_back(problem, states[:, -1], torques, torques)
                # Only the first transfer identifies (the later ones start with the plant
                # learnt), and only where a second attempt is possible; its swing is aimed
                # lower where the gripper coasts to the line (at 2 l the motor regulates its
                # climb: the weight is ~0.02 there).
                if index == 0 and can_retry and self.settings.identification_depth > 0.0:
                    depth = self.settings.identification_depth * coast_weight(
                        np.array([problem.target[0], problem.capture_height]), params,
                        math.sin(states[0, -1]) < 0.0, self.settings.capture_speed,
                    )
                    # The first attempt identifies: the same swing, aimed below the line.
                    first, _ = _SwingProblem(
                        self.settings, params, self.target_dx, self._pivot(index) + depth
                    ).plan(start, np.zeros(self.settings.swing_samples),
                           self.settings.plan_iterations)
                plans.append({"torques": torques, "cost": cost, "grasp_sample": grasp,
                              "start": start, "params": params, "first": first,
                              "first_depth": depth, "can_retry": can_retry,
                              # Where the next transfer's plan starts from.
                              "grasp_state": (torques.size - grasp, states[:, grasp])})
                start, params, _ = model.grasp_transition(states[:, grasp], params)
                swings.update()
        return plans

    def _retry_guess(
        self, kind: str, start: NDArray, flown: NDArray, swing: NDArray, elapsed: int,
        params: RobotParameters,
    ) -> tuple[NDArray, int]:
        """A first guess of a new attempt's swing (``kind``, one of
        :attr:`GraspWindowSettings.retry_guesses`) from ``start``, ``elapsed`` samples after
        the end of the swing ``flown``, then ``swing`` (the swing to the grasp); and the
        number of samples of its swing back."""
        if kind == "reversed":
            elapsed = min(max(elapsed, 0), flown.size - 1)
            return np.concatenate([flown[::-1][elapsed:], swing]), flown.size - elapsed
        # "passive": the stop law (:meth:`_damp`) for one swing duration.
        back = swing.size
        gains = np.zeros((back, 1, 6))
        gains[:, 0, 4] = -self.settings.stop_damping
        _, applied = rollout_with_feedback(
            start, np.zeros((6, back + 1)), np.zeros(back), gains, self.sample_time,
            params.tau_max, params,
        )
        return np.concatenate([applied, swing]), back

    def _swing_back(
        self, problem: _SwingProblem, start: NDArray, flown: NDArray, swing: NDArray,
        elapsed: int, pending: float | None = None,
    ) -> tuple[NDArray, NDArray, str] | None:
        """The guess of :attr:`GraspWindowSettings.retry_guesses` of least cost (``problem``'s)
        among those whose swing back keeps every joint within +-pi in the model's rollout
        from ``start`` (``pending``: the torque already on its way under a one-sample delay,
        each then acting one step late), as (guess, rollout, kind); None if none does: a swing
        back, not a spin (a plan from a guess that spins turns the robot at up to 5 m/s and
        600 J, measured). After the first transfer the robot starts moving, and the
        reversed swing returns it there with the start's rates reversed, which the forward
        part does not fit, and the passive guess can be the cheaper."""
        best, best_cost = None, math.inf
        for kind in self.settings.retry_guesses:
            guess, back = self._retry_guess(kind, start, flown, swing, elapsed, problem.params)
            acting = guess if pending is None else np.r_[pending, guess[:-1]]
            states = problem.rollout(start, acting)
            if _swings_back(problem, states, back):
                cost = problem.cost(start, acting)
                if cost < best_cost:
                    best, best_cost = (guess, states, kind), cost
        return best

    def _can_swing_back(
        self, problem: _SwingProblem, end: NDArray, flown: NDArray, swing: NDArray
    ) -> bool:
        """Whether a second attempt is possible after the planned swing ``flown`` ending in
        ``end`` (:meth:`_swing_back` from there)."""
        elapsed = int(round(self.settings.grasp_window / self.sample_time))
        return self._swing_back(problem, end, flown, swing, elapsed) is not None

    def _handover(self, transfer: int) -> tuple[int, NDArray] | None:
        """The pull of the first attempt of ``transfer`` (0-based) towards the state its
        offline plan grasps in, where the next transfer's plan starts: only where another
        transfer follows (:attr:`GraspWindowSettings.handover_weight`)."""
        if self.settings.handover_weight <= 0.0 or transfer + 1 >= self.transfers:
            return None
        return self._plans[transfer]["grasp_state"]

    def _pivot(self, transfer: int) -> float:
        """Height of the pivot above the line in ``transfer`` (0-based), m: on the line for
        the first, at the capture height for every later one."""
        return 0.0 if transfer == 0 else -self.settings.capture_tolerance

    @property
    def offline_torques(self) -> NDArray:
        """The offline plan of the first swing, N m per sample (a copy)."""
        return self._plan["torques"].copy()

    @property
    def offline_grasp_sample(self) -> int:
        """The sample at which the offline plan's gripper reaches the capture height."""
        return int(self._plan["grasp_sample"])

    def _capture_sample(self, states: NDArray, capture_height: float) -> int:
        """The first sample of the planned swing at or above ``capture_height`` (relative to
        the pivot, m), else the end.

        As in the FMU, the capture is armed once the gripper has been two capture tolerances
        below the line (the released gripper starts on it).
        """
        heights = model.gripper_position(states[:3], self.params)[1] - capture_height
        tolerance = self.settings.capture_tolerance
        armed = np.flatnonzero(heights <= -tolerance)
        if armed.size:
            above = np.flatnonzero(heights[armed[0]:] >= 0.0)
            if above.size:
                return int(armed[0] + above[0])
        return states.shape[1] - 1

    def reset(self, measurement: Measurement) -> None:
        s = self.settings
        self._estimator: ParameterEstimator | JointEstimator | None = None
        if s.estimate_parameters and s.estimator == "joint":
            self._estimator = JointEstimator(
                self.params, s.sample_time, s.estimator_angle_std, s.estimator_rate_std,
                s.process_acceleration_std, record_every=s.estimator_window,
            )
            # The run leaves from the configured start, at rest on the rungs.
            self._estimator.start(self.start_state)
        elif s.estimate_parameters:
            self._estimator = ParameterEstimator(
                self.params, s.sample_time, s.estimator_window, s.estimator_angle_std,
                s.estimator_rate_std,
            )
        # The torques on the motor over the last step: (torque, held torque, held time s),
        # the held one first for that long (JointEstimator.update).
        self._last_step = (0.0, 0.0, 0.0)
        self._grasps = measurement.grasp_count
        self._planned_end = measurement.time + s.swing_duration
        self._attempt = 1
        self._replan: _Replan | None = None
        self.attempts_made: list[int] = []
        self.gripper_open = False
        self._iterations_due = 0
        self.replan_iterations: list[int] = []
        self.retry_guesses_used: list[str] = []  # the first guess of each new attempt
        self._problem = _SwingProblem(
            s, self.params, self.target_dx, self._plan["first_depth"],
            grasp_state=self._handover(0),
        )
        # The torque of the first step under a one-sample delay was never computed (the
        # master applies zero): the plan the controller keeps starts with the next step.
        self._torques = self._plan["first"][1 if self.delayed else 0:].copy()
        self._pending = 0.0
        self._latency_s = 0.0  # the previous sample's computing time (measured delay)
        self._tic = 0.0  # when this sample's computing started (perf_counter, s)
        self.stopped_reason: str | None = None
        self._first = True

    def compute(self, measurement: Measurement) -> float:
        tic = self._tic = time.perf_counter()
        x = np.asarray(measurement.state, dtype=float)
        if self.timed and measurement.previous_actuation is not None:
            # The actuator's time for the last step (the filter's update and the step through
            # a grasp use it): this controller's own is a few microseconds short, ~1e-4 rad/s
            # when the torque changes by 5 N m (measured).
            torque, held, _ = self._last_step
            self._last_step = (torque, held, min(measurement.previous_actuation,
                                                 self.sample_time))
        if measurement.grasp_count != self._grasps and self.stopped_reason is None:
            self._grasps = measurement.grasp_count
            if self._grasps >= self.transfers:
                self.stopped_reason = (
                    f"transfer {self._grasps} of {self.transfers} grasped by "
                    f"{measurement.time:.3f} s; the controller now only damps the body joint"
                )
            else:
                self._next_swing(measurement, x)
        joint = isinstance(self._estimator, JointEstimator)
        if self.stopped_reason is not None:
            u = self._damp(x)
        else:
            x_plan = x
            if joint:
                # The first sample is the start itself; later ones are predicted and
                # corrected by the measurement.
                if not self._first:
                    self._estimator.update(x, *self._last_step)
                    self._problem.params = self._estimator.parameters()
                x_plan = self._estimator.state
            u = self._mpc_sample(measurement, x_plan)
        self._first = False
        applied = self._pending if self.delayed else u
        held = self._pending
        if self.timed:
            # The motor keeps the previous torque until this one is written, the window
            # estimator sees their mean over the step.
            share = min(time.perf_counter() - tic, self.sample_time) / self.sample_time
            applied = share * self._pending + (1.0 - share) * u
        if self.delayed or self.timed:
            self._pending = u
        if (
            not joint
            and self._estimator is not None
            and self.stopped_reason is None
            and self._estimator.observe(x, applied)
        ):
            self._problem.params = self._estimator.parameters()
        # The hand stays open while it swings and closes guard_samples before the approach
        # segment, so it cannot close on the line anywhere but near the target (on a swing
        # back towards the rung it left, for one).
        # Once stopped (every transfer grasped, or one given up) it has nothing to close on.
        closing = (self.settings.guard_samples + self.settings.approach_samples) * self.sample_time
        self.gripper_open = self.stopped_reason is not None or (
            self._replan is not None
            or measurement.time + self.sample_time < self._planned_end - closing - 1e-9
            or (joint and self._too_fast_to_close(held, u))
        )
        elapsed = time.perf_counter() - tic
        self.stats.solve_times_s.append(elapsed)
        if self.timed:
            # The torque is written as this returns: the previous one stays on the motor until
            # then (the next measurement reports the actuator's own time).
            self._latency_s = min(elapsed, self.sample_time)
            self._last_step = (u, held, self._latency_s)
        else:
            self._last_step = (held if self.delayed else u, 0.0, 0.0)
        return u

    def _next_swing(self, measurement: Measurement, x: NDArray) -> None:
        """After a grasp: the arms' roles swap; follow the next offline swing from here."""
        plan = self._plans[min(self._grasps, len(self._plans) - 1)]
        self.attempts_made.append(self._attempt)
        self._planned_end = measurement.time + self.settings.swing_duration
        self._attempt = 1
        self._replan = None  # a grasp while a new attempt was being planned
        self._torques = plan["first"][1 if self.delayed else 0:].copy()
        current = self._problem.params
        swapped = current.with_values(m1=current.m3, m3=current.m1, fv1=current.fv3,
                                      fv3=current.fv1)
        self._problem = _SwingProblem(
            self.settings, swapped, self.target_dx,
            self._pivot(self._grasps) + plan["first_depth"],
            grasp_state=self._handover(self._grasps),
        )
        if isinstance(self._estimator, JointEstimator):
            # Through the grasp from what the filter knew, then this first measurement in
            # the new frame (not a restart from it).
            torque, held, held_time = self._last_step
            share = held_time / self.sample_time
            # Through the grasp under the mean torque over its step.
            self._estimator.through_grasp(x, share * held + (1.0 - share) * torque)
            # It has seen at least one whole swing: the plant is learnt.
            self._estimator.set_process_noise(self.settings.retry_process_std)
        elif self._estimator is not None:
            self._estimator.swap_arms()
        self._first = isinstance(self._estimator, JointEstimator)

    def _mpc_sample(self, measurement: Measurement, x: NDArray) -> float:
        s = self.settings
        if self._replan is not None:
            # The guess's torques until the new attempt's swing starts (the state it is
            # planned from is predicted under them), replan_iterations_per_sample
            # iterations of its plan a sample.
            if measurement.time < self._replan.start_time - 0.5 * self.sample_time:
                self._iterations_due = s.replan_iterations_per_sample
                return self._replan.torque()
            self._adopt_replan()
        late = measurement.time - self._planned_end
        if late > s.grasp_window:
            if self._attempt < s.attempts:
                if self._start_replan(measurement, x):
                    # Its guesses' rollouts fill this sample: the iterations start with the
                    # next one.
                    self._iterations_due = 0
                    return self._replan.torque()
                why = "; no swing back keeps the joints within +-pi"
            else:
                why = ""
            self.stopped_reason = (
                f"transfer {self._grasps + 1}: no grasp within {s.grasp_window:g} s of the "
                f"planned time in {self._attempt} attempt(s) (the last planned for "
                f"{self._planned_end:.3f} s){why}; stopped"
            )
            return self._damp(x)
        if self.delayed:
            # The pending torque acts over the coming step: plan from where it leads.
            x = self._problem.rollout(x, np.array([self._pending]))[:, 1]
        elif self.timed and self._latency_s > 0.0:
            # The torque on the motor acts until this sample's answer is ready, expected as
            # late as the previous one's: plan from there.
            x = rk4_step(x, self._pending, self._latency_s, self._problem.params)
        self._torques = self._problem.step(
            x, self._torques, s.damping, s.trust_region, blocked=s.block_samples > 1
        )
        u = float(self._torques[0])
        rest = self._torques[1:]
        if rest.size < s.min_horizon:
            rest = np.append(rest, np.full(s.min_horizon - rest.size, rest[-1] if rest.size
                                           else u))
        self._torques = rest
        return u

    def _start_replan(self, measurement: Measurement, x: NDArray) -> bool:
        """A miss: start planning the next attempt's swing (:class:`_Replan`); False if
        there is none to try within the joint bounds.

        The gripper has fallen back from the line near the target. The first guess swings
        back and returns (:attr:`GraspWindowSettings.retry_guesses`, the first that keeps the
        joints within +-pi), and the planner only corrects it; from zero torque it found no
        swing back (measured at 1.8 l). For ``replan_lead`` the loop applies the guess's
        first torques; the plan starts from the state the model (the current estimate)
        predicts after them.
        """
        s = self.settings
        lead = max(int(round(s.replan_lead / self.sample_time)), 1)
        plan = self._plans[min(self._grasps, len(self._plans) - 1)]
        flown = plan["first"] if self._attempt == 1 else plan["torques"]
        elapsed = int(round((measurement.time - self._planned_end) / self.sample_time))
        found = plan["can_retry"] and self._swing_back(
            self._problem, x, flown, plan["torques"], elapsed,
            self._pending if self.delayed else None,
        )
        if not found:
            # No swing back at this spacing, or none from here keeps the joints within
            # +-pi (the robot spinning on after a miss).
            return False
        guess, states, kind = found
        self.retry_guesses_used.append(kind)
        if isinstance(self._estimator, JointEstimator):
            self._estimator.set_process_noise(s.retry_process_std)
        start = states[:, lead]
        # Pulled to the offline plan's grasp, where the next transfer's offline plan starts.
        problem = _SwingProblem(
            s, self._problem.params, self.target_dx, self._pivot(self._grasps),
            guard_from_start=True,
            grasp_state=plan["grasp_state"] if s.retry_grasp_weight > 0.0 else None,
        )
        self._replan = _Replan(
            problem, start, guess[lead:], guess[:lead],
            start_time=measurement.time + lead * self.sample_time,
        )
        return True

    def after_answer(self) -> None:
        """The plan's iterations of this sample, once its torque is out (the loop's master
        calls this after applying the torque)."""
        if self._iterations_due and self._replan is not None:
            self._replan.iterate(self._iterations_due)
        self._iterations_due = 0

    def _adopt_replan(self) -> None:
        """The new attempt's swing starts now: track its plan."""
        replan = self._replan
        torques = replan.torques
        self.replan_iterations.append(replan.iterations)
        self._attempt += 1
        replan.problem.params = self._problem.params  # the estimate has moved on meanwhile
        self._problem = replan.problem
        self._torques = torques[1 if self.delayed else 0:].copy()
        self._planned_end = replan.start_time + torques.size * self.sample_time
        self._replan = None

    def predicted_crossing(self, held: float, computed: float) -> tuple[float, float] | None:
        """The next upward crossing of the capture height that the joint estimator's state
        and the plan predict within ``closing_lookahead`` samples: its squared speed
        ((m/s)^2) and that value's standard deviation; None if the plan crosses in none.

        The rollout starts from the filtered state under ``computed`` (N m), the torques
        before it on the motor first: ``held`` (the previous one) for the computing time so
        far when it is applied as it is computed, or over the coming step when it acts one
        sample late; then the planned torques. A filtered gripper already above the capture
        height and rising crosses now: the hand has not closed, so the plant's is still
        below (the filter's error in the height is ~0.3 mm, the climb's last ~3 samples).
        The speed is that of
        :func:`_crossing_speed2`; its deviation is that of the filter's state covariance
        carried to the crossing by the rollout's Jacobians. The parameters are taken as
        known: by the crossing the filter has seen a swing, and with their covariance
        carried too (forward differences) the deviation was the same to two digits
        (measured at 1.8 l), at four times the cost of the rule.
        """
        s = self.settings
        estimator = self._estimator
        params = self._problem.params
        count = s.closing_lookahead
        ahead = [held, computed] if self.delayed else [computed]
        torques = np.r_[ahead, self._torques][:count]
        if torques.size < count:
            torques = np.r_[torques, np.full(count - torques.size, torques[-1])]
        start, transition = estimator.state, np.eye(6)
        if self.timed:
            # Until it is written (the rollout's samples then lag the loop's by as much).
            computing = min(time.perf_counter() - self._tic, self.sample_time)
            start, a_held, _ = rk4_step_with_jacobians(
                start[:, None], np.array([held]), computing, params
            )
            start, transition = start[:, 0], a_held[0]
        states, a, _ = rollout_with_jacobians(start, torques, self.sample_time, params)
        z, jac = gripper_outputs(states, params)
        level = -s.capture_tolerance - self._pivot(self._grasps)  # the capture height, m
        height = z[:, 1] - level
        crossing = np.flatnonzero((height[:-1] < 0.0) & (height[1:] >= 0.0))
        if height[0] >= 0.0 and z[0, 3] > 0.0:
            # The filter has the gripper above the capture height and rising, but the hand
            # has not closed: the plant's gripper is still below, and crosses now.
            k = 0
        elif crossing.size:
            k = int(crossing[0])
        else:
            return None
        speed2, gradient = _crossing_speed2(z, jac, height, k, self.sample_time)
        for step in range(k):
            transition = a[step] @ transition
        covariance = transition @ estimator.covariance[:6, :6] @ transition.T
        return speed2, float(math.sqrt(max(gradient @ covariance @ gradient, 0.0)))

    def _too_fast_to_close(self, held: float, computed: float) -> bool:
        """The closing rule (:attr:`GraspWindowSettings.closing_speed`): True while another
        attempt remains and the next crossing is predicted too fast to close on."""
        s = self.settings
        plan = self._plans[min(self._grasps, len(self._plans) - 1)]
        if s.closing_confidence < 0.0 or self._attempt >= s.attempts or not plan["can_retry"]:
            return False
        crossing = self.predicted_crossing(held, computed)
        if crossing is None:
            return False
        speed2, deviation = crossing
        return speed2 + s.closing_confidence * deviation > s.closing_speed**2

    def _damp(self, x: NDArray) -> float:
        """The torque once the controller has stopped: damping of the body joint, N m."""
        limit = self.params.tau_max
        return float(np.clip(-self.settings.stop_damping * x[4], -limit, limit))

    def planning_summary(self) -> dict[str, Any]:
        """What metrics.json reports about the offline plans and a stop."""
        return {
            "planning_time_s": self.planning_time_s,
            "offline_swing": {
                "cost": self._plan["cost"], "grasp_sample": self._plan["grasp_sample"]
            },
            "stopped_reason": self.stopped_reason,
            "attempts": [*self.attempts_made, self._attempt],
            "replan_iterations": self.replan_iterations,
            "retry_guesses": self.retry_guesses_used,
            "estimate": None if self._estimator is None else {
                "parameters": dict(zip(
                    ESTIMATED_PARAMETERS,
                    [getattr(self._estimator.parameters(), n) for n in ESTIMATED_PARAMETERS],
                    strict=True,
                )),
                "std": self._estimator.standard_deviations(),
                "updates": self._estimator.updates,
                "nominal": dict(zip(
                    ESTIMATED_PARAMETERS,
                    [getattr(self.params, name) for name in ESTIMATED_PARAMETERS],
                    strict=True,
                )),
                "history": self._estimator.history,
            },
        }
