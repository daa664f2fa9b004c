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
   reference accelerates the gripper by exactly that
   (:func:`~.grasp_window_problem.approach_acceleration`):

    - at 2 l (stretched arms) it is ~0: the torque holds the gripper's vertical
      acceleration near zero and the capture height is crossed at ~0.05 m/s however early
      or late the gripper runs (the torque moves that acceleration by ~1.9 m/s^2 per N m
      there);
    - at bent poses (closer spacings, longer arms) it points down at 9-12 m/s^2: the
      gripper coasts to the line like a thrown ball, and the reference asks for the coast
      that crosses at the approach speed. A reference without it asks for a hover the
      robot cannot do (docs/grasp_window_controller.md, part 2).

    Near the stretched pose the arms can turn while the gripper is slow, so the rest value
    is trusted by a weight that falls to ~0 there (see :func:`coast_weight`).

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
   law, which also turns back before the start pose at 2 l), and the plan is made over the
   next ``replan_lead`` (0.3 s) beside the loop, in a planner process that has the lead's real
   time for it (:mod:`.replan_worker`, ``replan_worker = "process"``), or in the loop's
   own thread (``"loop"``), ``replan_iterations_per_sample`` (2) line-search iterations a
   sample once its torque is out (:meth:`GraspWindowController.after_answer`): the same
   iterations either way, while the loop applies the guess's first torques. The new swing
   keeps the gripper ``retry_clearance`` below the line until its approach, the hand stays
   open while it swings (:attr:`GraspWindowController.gripper_open`), and the estimator,
   which has seen a whole swing, averages over longer (``retry_process_std``, and so on every later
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
ProxSuite's dense solver and updated in place. Its variables are the change from the shifted
solution (where the step is linearised), and ProxSuite starts each solve from its default
guess, the QP's unconstrained minimiser: 2.1 iterations per QP, against 3.1 warm-started from
the previous result or from zero change (measured over the 350 QPs of a noisy 1.8 l run).

The swing (``swing_duration`` 0.9 s, the duration of least planned cost at 2 l, 1.8 l and
1.6 l; docs/grasp_window_controller.md, part 3) is planned offline by the same step iterated
with a line search from zero torque (:class:`~.grasp_window_problem._LineSearch`). After the
grasp the controller's work is done: it damps the body joint (``stop_damping``) and says so
in ``stopped_reason``. If the last attempt misses too, the transfer has failed: the
controller stops trying, damps the body joint and reports ``stopped_reason`` in its planning
summary (``metrics.json``), with the attempts made.

Several transfers (``cycles = K``). Each later swing is planned offline, from zero torque,
from the state the model predicts after the grasp before it (:func:`model.grasp_transition`:
the arms swap roles, in the model and in the estimators, and the new pivot lies at the
capture height, ``capture_tolerance`` below the line, so later swings are planned to cross
the line's capture height relative to it). Online, each swing starts with its plan and the
measured post-grasp state, and the first attempt of every transfer but the last is pulled
towards the state its plan grasps in (``handover_weight``): the next plan starts there,
and a grasp left free can leave the body turning faster than that plan allows for
(docs/grasp_window_controller.md, "Several transfers").

Limits. At 2 l the grasp leaves the shoulder above the line, so the new holding arm starts
beyond -pi and the second transfer fails (keeping the shoulder below makes the first grasp
too fast; docs/grasp_window_controller.md, "What it does not do, and why"). At bent poses
the coast to the line puts the apex within v^2 / (2 a) of the capture height (0.41 mm at
1.8 l), and the measurement noise of the campaigns lets no estimator know the gripper's
height that well:
:mod:`brachiation_cosim.analysis.capture_limits` bounds the success of one swing at ~77 %
there, whatever the controller, for one swing. A miss (apex below the capture height) is
tried again; a crossing that is too fast is an impact, and ends the transfer: hence the
first attempt's low aim.

Layout. This module holds the controller: :class:`GraspWindowController` and a new
attempt's swing in planning (:class:`_Replan`). :mod:`.grasp_window_problem` holds the
per-sample problem (:class:`~.grasp_window_problem._SwingProblem`), its Gauss-Newton step
and the line search, and :mod:`.grasp_window_settings` the ``[grasp_window]`` keys
(:class:`GraspWindowSettings`) and the preset (:data:`PRESETS`). This module re-exports
those two, :func:`gripper_outputs`, and the problem's two functions with C kernels
(``rollout_with_jacobians``, ``swing_step_qp``), under the names other code uses.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .. import model, progress
from ..errors import ConfigError
from ..model import RobotParameters
from .base import ControllerStats, Measurement
from .discrete_model import rk4_step, rk4_step_with_jacobians, rollout_with_feedback
from .estimation import ESTIMATED_PARAMETERS, JointEstimator, ParameterEstimator
from .grasp_window_problem import (
    QPPool,
    _crossing_speed2,
    _LineSearch,
    _SwingProblem,
    coast_weight,
    gripper_outputs,
    rollout_with_jacobians,
)
from .grasp_window_problem import swing_step_qp as swing_step_qp  # re-exported for native/
from .grasp_window_settings import PRESETS, GraspWindowSettings
from .replan_worker import PlanJob, PlannerProcess, shared_planner

if TYPE_CHECKING:
    from ..config import RunConfig

__all__ = ["PRESETS", "GraspWindowController", "GraspWindowSettings", "gripper_outputs"]


def _swings_back(problem: _SwingProblem, states: NDArray, back: int) -> bool:
    """Whether the first ``back`` samples of a rollout of a swing-back guess (its reversed
    part) keep every joint within +-pi: a swing back, not a spin. The forward part after it
    is only a guess that the plan corrects: played from a state it does not fit, it may turn
    the arms over near its end, which the plan removes, so a check over it would refuse
    second attempts that grasp (docs/grasp_window_controller.md, part 5)."""
    return not np.any(problem._joint_excess(states[:3, : back + 1], math.pi) > 0.0)


class _Replan:
    """A new attempt's swing, planned over the samples before it starts.

    Each sample of the lead applies the guess's next torque (:meth:`torque`). The plan is a
    line search (:class:`_LineSearch`) from the guess, from the state the model predicts at
    the swing's start under those torques, of up to ``replan_iterations_per_sample``
    iterations for each sample of the lead after the first:

    - in the loop (``replan_worker = "loop"``): once each sample's torque is out
      (:meth:`iterate`), an SQP spread over the lead in the loop's own thread;
    - in a planner process (``"process"``, :mod:`.replan_worker`): the same iterations beside
      the loop, which takes the plan when the swing starts (:meth:`finish`); the planner has
      the lead's real time for it, and a plan it has not finished by then is its best so far.
    """

    def __init__(
        self, problem: _SwingProblem, start: NDArray, guess: NDArray, lead_torques: NDArray,
        start_time: float, iterations: int, planner: PlannerProcess | None = None,
    ) -> None:
        self.problem = problem
        self.start_time = start_time
        self.lead_torques = list(lead_torques)
        self.iterations = 0
        self._budget = iterations
        self._guess = guess
        self._planner = planner
        self._collected: NDArray | None = None  # a planner process's plan, once taken
        if planner is not None:
            planner.submit(PlanJob(problem, start, guess, iterations))
            self._search = None
        else:
            # The online step's input blocking: a third of the variables, and a QP that
            # stays well conditioned when the swing is far from the guess.
            self._search = _LineSearch(problem, start, guess, blocked=True)

    def torque(self) -> float:
        """The guess's torque to apply now, N m."""
        return float(self.lead_torques.pop(0))

    def iterate(self, iterations: int) -> None:
        """Up to ``iterations`` iterations of the plan in the loop (none in a planner
        process: it iterates by itself)."""
        if self._search is None:
            return
        for _ in range(min(iterations, self._budget - self.iterations)):
            if not self._search.iterate():
                break
            self.iterations += 1

    def wait(self, lead_s: float) -> float:
        """Take a planner process's plan: once it is done, or once it has had ``lead_s`` of
        real time (its best so far, the guess if none); the time waited, s (0 in the loop)."""
        if self._planner is None or self._collected is not None:
            return 0.0
        tic = time.perf_counter()
        torques, self.iterations, _ = self._planner.collect(lead_s)
        self._collected = self._guess if torques is None else torques
        return time.perf_counter() - tic

    def finish(self, lead_s: float) -> NDArray:
        """The plan, N m per sample from the swing's start (a planner process's is taken
        now if :meth:`wait` has not taken it)."""
        if self._search is not None:
            return self._search.torques
        self.wait(lead_s)
        return self._collected

    def cancel(self) -> None:
        """The plan is not needed (a grasp came first)."""
        if self._planner is not None:
            self._planner.cancel()
        self.problem.release()


class GraspWindowController:
    """Shrinking-horizon successive-linearisation MPC to the grasp (see the module docstring).

    Parameters
    ----------
    params : RobotParameters
        The controller's (nominal) model.
    settings : GraspWindowSettings
        Tuning.
    target_dx : float
        Spacing of the grasps, m, in (0, 2 l] of the model (see the module docstring).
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

    @classmethod
    def from_settings(
        cls, settings: GraspWindowSettings, model_params: RobotParameters, run: RunConfig
    ) -> GraspWindowController:
        """The controller of a run with these ``[grasp_window]`` settings."""
        return cls(model_params, settings, **cls._run_keywords(run))

    @staticmethod
    def _run_keywords(run: RunConfig) -> dict[str, Any]:
        """The constructor's keywords that a run's configuration fixes."""
        return {
            "target_dx": run.target_distance,
            "start_state": np.asarray(run.initial_state, dtype=float),
            "actuation_delay": getattr(run, "actuation_delay", "none"),
            "transfers": max(int(getattr(run, "cycles", 1)), 1),
        }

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
        arms' roles swapped), planned from zero torque like the first, because a warm start
        from the previous swing's torques leads the planner to a violent swing that misses
        the line (docs/grasp_window_controller.md, "Several transfers")."""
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
        back, not a spin (a plan from a guess that spins turns the robot over;
        docs/grasp_window_controller.md, part 5). After the first transfer the robot starts
        moving, and the reversed swing returns it there with the start's rates reversed,
        which the forward part does not fit, and the passive guess can be the cheaper."""
        best, best_cost = None, math.inf
        for kind in self.settings.retry_guesses:
            guess, back = self._retry_guess(kind, start, flown, swing, elapsed, problem.params)
            acting = guess if pending is None else np.r_[pending, guess[:-1]]
            states = problem.rollout(start, acting)
            if _swings_back(problem, states, back):
                cost = problem.cost(start, acting, states)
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
        self.replan_waits_s: list[float] = []  # catch_up's waits for a planner process
        self.retry_guesses_used: list[str] = []  # the first guess of each new attempt
        self._qp_pool = QPPool()
        # A new attempt's plan in a process beside the loop (started now, not in a lead).
        self._planner = shared_planner() if s.replan_worker == "process" else None
        self._problem = _SwingProblem(
            s, self.params, self.target_dx, self._plan["first_depth"],
            grasp_state=self._handover(0), pool=self._qp_pool,
        )
        # The torque of the first step under a one-sample delay is never computed (the
        # master applies zero): the plan the controller keeps starts with the next step.
        self._torques = self._plan["first"][1 if self.delayed else 0:].copy()
        self._pending = 0.0
        self._latency_s = 0.0  # the previous sample's computing time (measured delay)
        self._tic = 0.0  # when this sample's computing started (perf_counter, s)
        self.stopped_reason: str | None = None
        self._first = True

    def catch_up(self, measurement: Measurement) -> None:
        """Before the sample at which a new attempt's swing starts: take the plan of a
        planner process (:meth:`_Replan.wait`), which has had the lead's real time for it
        (a real loop sleeps between samples; the co-simulation does not)."""
        replan = self._replan
        if self._planner is not None and replan is not None and self._starts_now(
            replan, measurement
        ):
            self.replan_waits_s.append(replan.wait(self.settings.replan_lead))

    def _starts_now(self, replan: _Replan, measurement: Measurement) -> bool:
        """Whether the swing of ``replan`` starts at this sample."""
        return measurement.time >= replan.start_time - 0.5 * self.sample_time

    def compute(self, measurement: Measurement) -> float:
        tic = self._tic = time.perf_counter()
        x = np.asarray(measurement.state, dtype=float)
        if self.timed and measurement.previous_actuation is not None:
            # The actuator's time for the last step (the filter's update and the step through
            # a grasp use it), because the controller's own timing falls a few microseconds
            # short of it (docs/grasp_window_controller.md, part 3, "Delay").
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
        if self._replan is not None:  # a grasp while a new attempt was being planned
            self._replan.cancel()
            self._replan = None
        self._torques = plan["first"][1 if self.delayed else 0:].copy()
        current = self._problem.params
        swapped = current.with_values(m1=current.m3, m3=current.m1, fv1=current.fv3,
                                      fv3=current.fv1)
        self._problem.release()
        self._problem = _SwingProblem(
            self.settings, swapped, self.target_dx,
            self._pivot(self._grasps) + plan["first_depth"],
            grasp_state=self._handover(self._grasps), pool=self._qp_pool,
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
            if not self._starts_now(self._replan, measurement):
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
        joints within +-pi), and the planner only corrects it, because from zero torque it
        finds no swing back (docs/grasp_window_controller.md, part 5). For ``replan_lead``
        the loop applies the guess's first torques; the plan starts from the state the model
        (the current estimate) predicts after them.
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
            pool=self._qp_pool,
        )
        self._replan = _Replan(
            problem, start, guess[lead:], guess[:lead],
            start_time=measurement.time + lead * self.sample_time,
            # the iterations the lead's samples after this one run in the loop
            iterations=s.replan_iterations_per_sample * (lead - 1), planner=self._planner,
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
        torques = replan.finish(self.settings.replan_lead)
        self.replan_iterations.append(replan.iterations)
        self._attempt += 1
        replan.problem.params = self._problem.params  # the estimate has moved on meanwhile
        self._problem.release()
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
        The speed is that of :func:`~.grasp_window_problem._crossing_speed2`; its deviation
        is that of the filter's state covariance carried to the crossing by the rollout's
        Jacobians. The parameters are taken as known, because by the crossing the filter has
        seen a swing and their covariance adds little to the deviation at several times the
        rule's cost (docs/grasp_window_controller.md, part 7).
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
            "replan_worker": self.settings.replan_worker,
            "replan_waits_s": self.replan_waits_s,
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
