"""The ``grasp_window`` controller's configuration: the ``[grasp_window]`` keys and the preset.

:class:`GraspWindowSettings` is the flat, validated table of the ``[grasp_window]`` TOML keys
(:meth:`GraspWindowSettings.validate` names the first bad one), :data:`RETRY_GUESSES` the kinds
of first guess a new attempt's swing may start from, and :data:`PRESETS` the ``grasp_window``
preset. The design behind the keys is in :mod:`.grasp_window` and
docs/grasp_window_controller.md; the problem they set up is :mod:`.grasp_window_problem`.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError

__all__ = ["PRESETS", "RETRY_GUESSES", "GraspWindowSettings"]


#: The kinds of first guess of a new attempt's swing (:attr:`GraspWindowSettings.retry_guesses`).
RETRY_GUESSES = ("reversed", "passive")


@dataclass(frozen=True)
class GraspWindowSettings:
    """Keys of the ``[grasp_window]`` table (see :mod:`.grasp_window` for the design).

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
        (:func:`~.grasp_window_problem.approach_acceleration`).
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
        torque cheap where the motor does little work. It is off: the energy it saves costs
        grasps when the torque acts one sample late (docs/grasp_window_controller.md,
        "Design notes").
    joint_margin : float
        The holding arm's angle is kept within +-(pi - joint_margin) by a one-sided penalty
        (``weight_height`` per rad^2), rad; the start pose lies on -pi, so with 0 only
        excursions beyond it are penalised.
    damping : float
        Levenberg-Marquardt damping of the online step, 1/(N m)^2.
    trust_region : float
        Largest change of any planned torque in one sample, N m. With the damping, it keeps
        the online plan near the offline swing while the estimate of the plant settles, so
        that an early, noisy estimate does not re-plan the swing into another one
        (docs/grasp_window_controller.md, part 3).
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
        transfer is given up (see :mod:`.grasp_window`).
    plan_iterations : int
        Line-searched Gauss-Newton iterations of each offline plan.
    attempts : int
        Approaches per transfer (>= 1). After a miss (no grasp ``grasp_window`` after the
        planned time) the controller swings back and tries again, up to this many times in
        all; the new swing is planned during ``replan_lead``
        (:class:`~.grasp_window._Replan`).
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
        from there, and the pull keeps a grasp on a later attempt in the state the next plans
        are made for (docs/grasp_window_controller.md, part 5; 0 switches it off).
    retry_joint_margin : float
        A new attempt's swing keeps every joint within +-(pi - retry_joint_margin), rad (the
        same one-sided penalty): it starts inside the bounds, and a plan that rides on +-pi
        leaves the plant beyond it by the estimate's error (docs/grasp_window_controller.md,
        part 5). The first swing keeps ``joint_margin``: at 2 l it starts on -pi.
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
        applies the first torques of the plan's guess meanwhile, and the plan is made from
        the state the model predicts at the swing's start (see ``replan_worker``). A planner
        process has this much real time for it.
    replan_iterations_per_sample : int
        Line-search iterations of a new attempt's plan per sample of ``replan_lead`` (from
        its second sample: the first computes the guesses), wherever the plan runs. Two a
        sample bring the plan near its optimum by the time the swing starts, and keep those
        samples inside the 10 ms budget in the loop (docs/grasp_window_controller.md,
        part 5).
    replan_worker : {"loop", "process"}
        Where a new attempt's plan runs: ``"loop"``, in the loop's own thread, its
        iterations spread over the lead's samples (deterministic); ``"process"``, the same
        iterations in a planner process beside the loop (:mod:`.replan_worker`), which has
        the lead's real time for them: the loop's samples stay light, and a planner slower
        than the lead leaves its best plan so far instead of delaying a sample.
    replan_iteration_delay_s : float
        With ``replan_worker = "process"``: a delay the planner adds to each iteration, s,
        to make it slow on purpose (tests of the deadline with a slow planner); 0 otherwise.
    retry_process_std : float
        Process noise of the joint estimator from a new attempt on, and on every transfer
        after the first, rad/s^2 (> 0): the estimator has seen a whole swing by then, the
        parameters are known to a fraction of their prior, and a smaller process noise lets
        it average the measurements over longer, which narrows the error of the gripper's
        height near the grasp (docs/grasp_window_controller.md, part 5).
    identification_depth : float
        The first attempt of the first transfer aims this far below the capture height (m),
        scaled by :func:`~.grasp_window_problem.coast_weight` at the grasp pose: where the
        gripper coasts to the line (bent grasps, weight ~1) its apex is aimed low, so that
        the noise more often leaves it below the line (a miss, tried again with the plant
        learnt from the swing) than above the apex window (an impact, which ends the
        transfer); at 2 l, where the motor regulates the climb, the weight is ~0.02 and the
        aim barely moves. Only where a second attempt is possible
        (:meth:`~.grasp_window.GraspWindowController._can_swing_back`); 0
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
        swing (:class:`~.grasp_window._Replan`): planned a few iterations a sample, its
        QPs stay short even far from its plan, as after a gripper passed the line open
        (docs/grasp_window_controller.md, part 5). The unfinished step stays inside its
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
    replan_worker: str = "process"
    replan_iteration_delay_s: float = 0.0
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
            "identification_depth", "replan_iteration_delay_s",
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
        if self.replan_worker not in ("loop", "process"):
            raise ConfigError(
                f"replan_worker: must be 'loop' or 'process', got {self.replan_worker!r}"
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
