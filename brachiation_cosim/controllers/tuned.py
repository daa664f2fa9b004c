"""The ``tuned`` controller: a planned swing, tracked by a long-horizon time-varying LMPC.

Why not the paper's LMPC: with N = 2 and T = 10 ms it sees 20 ms ahead, far less than the
~1 s swing, and it cannot plan the passive arm's motion; with friction the swing falls short.
This controller keeps the paper's successive-linearisation idea at two time scales:

1. **Offline** (at construction), :mod:`.swing_planner` and :mod:`.swing_continuation`
   find the swings by sequential linearisation (ProxQP subproblems): the first from the
   start pose and, for runs of several transfers, each next one from the predicted
   post-grasp state (:mod:`.gait`, :func:`.gait.plan_cycles`, at most
   ``MAX_OFFLINE_SWINGS``). The grasp pose is fixed in
   joint space (regular even at the stretched pose of target_dx = 2 l), with a slow upward
   gripper approach (``terminal_speed``, ``approach_samples``) so that the FMU's capture
   fires at the end of the swing with a small impact speed.
2. **Online**, every sample, a time-varying linear MPC over ``horizon`` samples tracks the
   planned swing (:class:`.tuned_reference.SwingReference`). It is re-linearised each sample
   along its own previous prediction, shifted by one sample (the paper's successive
   linearisation, along the horizon instead of at one point), with the gait's prediction
   model (:func:`.tuned_reference.prediction_model` or
   :func:`.tuned_reference.rk4_prediction_model`, one batched call per sample). The cost
   weights the state error to the reference with Q and the torque error with R; the last
   stage is weighted by the time-varying LQR cost-to-go ``P`` of the reference (Riccati
   recursion, computed once), so the finite horizon behaves like the infinite one. The QP is
   the condensed LTV-MPC of :mod:`.lmpc_core` on ProxSuite (built once, updated and
   warm-started every sample), with ``|u| <= tau_max`` and ``|theta_i| <= pi``.

What differs between the stretched gait (target_dx = 2 l) and the bent gait (target_dx < 2 l,
from ``start_state = "rungs"``), and between the first and the later swings of a run, is a
:class:`.tuned_gaits.GaitSettings`, chosen once at construction
(:meth:`.tuned_gaits.TunedSettings.gait`): the swings' end heights, the gripper weights and
capture guard of their grasp windows, the prediction model, the period of the gait and the
fallback chains of the planning and the re-planning.

After a grasp (``grasp_count`` increases) the controller re-plans the next swing from the
measured post-grasp state (the gait's ``replan_attempts``, in order), warm-started from the
nearest stored or earlier re-planned swing, and restarts its clock at that sample. If a QP
fails, the fallback is the time-varying LQR law ``u = u_ref + K (x - x_ref)`` of the same
reference, clipped to tau_max (counted in ``stats.qp_failures``/``stats.fallbacks``).
Measured angles are taken in the 2 pi-representation nearest the reference (the FMU wraps
them at a grasp).

The controller's settings, preset and gaits are in :mod:`.tuned_gaits`, the reference and
the prediction models in :mod:`.tuned_reference`; this module re-exports their public names.
What the controller achieves, and the measurements behind its choices:
docs/tuned_controller.md.

The per-sample prediction model, output map and QP assembly, and the planner's rollouts, RK4
Jacobians, Riccati recursions and sensitivities, run as compiled C kernels when a compiler is
available (:mod:`brachiation_cosim.native`; the same results to rounding, numpy otherwise).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .. import model, progress
from ..errors import ConfigError
from ..model import RobotParameters
from .base import ControllerStats, Measurement
from .discrete_model import gripper_output_map, rk4_step, unwrap_to
from .gait import plan_cycles
from .lmpc_core import LinearTimeVaryingMPC
from .swing_continuation import continue_start, plan_bent_swing
from .swing_planner import SwingPlan, SwingProblem, is_bent, plan_swing
from .tuned_gaits import (
    BENT_MARGIN_FALLBACK,
    BENT_REPLAN_ACCEPT_DEFECT,
    PRESETS,
    REPLAN_ACCEPT_DEFECT,
    GaitSettings,
    ReplanAttempt,
    SwingSettings,
    TunedSettings,
    swing_problem,
    tuned_settings,
)

if TYPE_CHECKING:
    from ..config import RunConfig

from .tuned_reference import (
    PREDICTION_MODEL_FUNCTIONS,
    SwingReference,
    prediction_model,
    rk4_prediction_model,
    swing_reference,
)

__all__ = [
    "BENT_MARGIN_FALLBACK",
    "BENT_REPLAN_ACCEPT_DEFECT",
    "MAX_OFFLINE_SWINGS",
    "PRESETS",
    "REPLAN_ACCEPT_DEFECT",
    "GaitSettings",
    "ReplanAttempt",
    "SwingReference",
    "SwingSettings",
    "TunedController",
    "TunedSettings",
    "prediction_model",
    "rk4_prediction_model",
    "swing_problem",
    "tuned_settings",
]

#: Swings planned offline at construction, at most. The stretched gait's list ends earlier,
#: once it is periodic (:data:`.gait.PERIODIC_TOLERANCE` says when), and later transfers
#: repeat its last swing; the bent gait's list is planned to this length, and later
#: transfers alternate between its last two (``GaitSettings.period``).
MAX_OFFLINE_SWINGS = 6
#: ProxQP inner-iteration limit per outer iteration: ProxQP's ``max_iter`` bounds its outer
#: iterations only, and on a nearly infeasible QP the inner loop (default 1500 per outer
#: step) runs for seconds; bounded, a bad sample costs a few ms and falls back
#: (docs/tuned_controller.md, Design).
MAX_INNER_ITERATIONS = 50
#: Re-planned swings kept as warm starts for later grasps.
REPLAN_MEMORY = 3
#: Index of the gripper's height among the MPC's outputs (6 states, then gripper x, y, vx, vy).
GRIPPER_HEIGHT_OUTPUT = 7


@lru_cache(maxsize=16)
def _gait(
    params: RobotParameters,
    settings: TunedSettings,
    target_dx: float,
    start: tuple[float, ...],
    cycles: int,
) -> tuple[SwingReference, ...]:
    """Plan (once per parameter set) the swings of ``cycles`` transfers, with their LQRs.

    A gait not found in full is planned again with each of ``settings.fallbacks`` in turn
    (the bent gait's end margin raised by ``BENT_MARGIN_FALLBACK``) until one finds it in
    full, and the list that gets furthest is kept (the first of equals).
    """
    bent = is_bent(target_dx, params)

    def plan(candidate: TunedSettings) -> list[SwingPlan]:
        return plan_cycles(
            swing_problem(candidate, target_dx, start, bent=bent), params, cycles,
            candidate.gait(bent).later.end_height,
            capture_tolerance=candidate.capture_tolerance,
        )

    def found(plans_: list[SwingPlan]) -> int:
        return sum(1 for _ in itertools.takewhile(lambda p: p.converged, plans_))

    plans = plan(settings)
    for fallback in settings.fallbacks(bent):
        if found(plans) >= cycles:
            break
        retry = plan(fallback)
        if found(retry) > found(plans):
            plans = retry
    references = []
    labelled = params
    for plan_ in plans:
        references.append(swing_reference(plan_, labelled, settings))
        labelled = labelled.with_values(m1=labelled.m3, m3=labelled.m1)
    return tuple(references)


@dataclass(frozen=True)
class _Replan:
    """What the attempts of one re-plan at a grasp share (:meth:`TunedController._replan`)."""

    stored: SwingReference  # the offline swing the re-plan replaces
    seed: SwingReference  # the swing it is warm-started from
    problem: SwingProblem  # the seed's problem from the measured start, the quick budget
    start: NDArray  # the measured post-grasp state, in the stored swing's representation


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
        construction); the swing of every transfer is re-planned at its grasp from the
        stored swing it follows (``GaitSettings.period``).
    actuation_delay : str
        ``"one-sample"``: the torque computed at one sample acts from the next one on;
        ``"none"``: at once.
    """

    @classmethod
    def from_settings(
        cls, settings: TunedSettings, model_params: RobotParameters, run: RunConfig
    ) -> TunedController:
        """The controller of a run with these ``[tuned]`` settings."""
        if settings.plan_torque_limit > model_params.tau_max:
            raise ConfigError(
                f"plan_torque_limit: {settings.plan_torque_limit} exceeds tau_max "
                f"{model_params.tau_max}"
            )
        return cls(
            model_params,
            settings,
            target_dx=run.target_distance,
            start_state=np.asarray(run.initial_state, dtype=float),
            cycles=max(1, run.cycles),
            actuation_delay=getattr(run, "actuation_delay", "none"),
        )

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
        #: the gait's settings (stretched or bent), chosen once
        self.gait: GaitSettings = self.settings.gait(self.bent)
        self._prediction_model = PREDICTION_MODEL_FUNCTIONS[self.gait.prediction]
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

        # The gripper-height rows of the capture guard (N more rows, inactive outside the
        # guarded grasp windows). Kept in one QP rather than a second solver for the guarded
        # windows: that one, initialised in the window, reports infeasible samples
        # (docs/tuned_controller.md, Design notes).
        guard_rows = (GRIPPER_HEIGHT_OUTPUT,) if self.gait.guarded else ()
        self._mpc = LinearTimeVaryingMPC(
            6, 1, 10, n, u_min=-tau, u_max=tau,
            x_min=[-math.pi] * 3 + [-np.inf] * 3, x_max=[math.pi] * 3 + [np.inf] * 3,
            max_iter=self.settings.max_iter, bounded_outputs=guard_rows,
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
        self._y_max = np.empty((n, 1))
        #: plans made at the grasps (for the report)
        self.replans: list[SwingPlan] = []
        self._replanned: list[tuple[int, SwingReference]] = []  # (stored swing, re-plan)
        self._grasps = 0
        self._reset_swing(self.swings[0], 0.0)

    # -- bookkeeping ---------------------------------------------------------------------
    def _reset_swing(self, reference: SwingReference, start_time: float) -> None:
        """Start tracking ``reference`` at ``start_time``, s, as the swing after
        ``self._grasps`` grasps (its :class:`.tuned_gaits.SwingSettings`)."""
        self._reference = reference
        self._swing: SwingSettings = self.gait.swing(self._grasps)
        # Gripper weights in the grasp window: position, velocity (x and y each).
        self._q_gripper = np.diag(
            [self._swing.q_gripper_position] * 2 + [self.settings.q_gripper_velocity] * 2
        )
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
        periodic gait whose post-grasp states repeat), with the seed's own problem (the bent
        gait's swings are found with approach and rate weights of their own, and
        warm-started from such a plan the default problem does not converge:
        docs/tuned_controller.md, Design notes). The gait's ``replan_attempts`` are tried in
        order; the first swing accepted is tracked (and kept as a seed), and if none is,
        the stored swing. This sample's computation includes the planning time (see the
        benchmark).
        """
        index = self._swing_index(self._grasps)
        stored = self.swings[index]
        if self.settings.replan_iterations == 0:
            return stored
        start = unwrap_to(measurement.state, stored.plan.states[:, 0])
        candidates = [stored] + [
            ref for origin, ref in self._replanned
            if ref.params == stored.params
            and (origin == index or self.gait.seeds_across_swings)
        ]
        seed = min(
            candidates,
            key=lambda ref: float(np.max(np.abs(
                unwrap_to(start, ref.plan.states[:, 0]) - ref.plan.states[:, 0]
            ))),
        )
        replan = _Replan(
            stored=stored, seed=seed, start=start,
            problem=replace(
                seed.plan.problem, start_state=tuple(float(v) for v in start),
                max_iterations=self.settings.replan_iterations,
            ),
        )
        previous: SwingPlan | None = None
        for attempt in self.gait.replan_attempts:
            if attempt.tried_below is not None and not (
                previous is not None and previous.max_defect < attempt.tried_below
            ):
                continue
            plan, arrived = self._REPLAN_ATTEMPTS[attempt.kind](self, replan, previous)
            self.replans.append(plan)
            if arrived and _accepted(attempt, plan):
                return self._remember(
                    index, swing_reference(plan, stored.params, self.settings)
                )
            previous = plan
        return stored

    def _quick_replan(
        self, replan: _Replan, previous: SwingPlan | None
    ) -> tuple[SwingPlan, bool]:
        """``"quick"``: the seed's torques replayed with its LQR feedback from the measured
        start, then up to ``replan_iterations`` SQP iterations from its terminal shift."""
        seed = replan.seed.plan
        plan = plan_swing(
            replan.problem, replan.stored.params, seed.states, seed.torques,
            warm_start_feedback=True, initial_shift=seed.terminal_shift,
        )
        return plan, True

    def _refined_replan(
        self, replan: _Replan, previous: SwingPlan | None
    ) -> tuple[SwingPlan, bool]:
        """``"refine"``: the previous attempt iterated on with the full budget."""
        assert previous is not None  # ReplanAttempt.tried_below: never the first attempt
        plan = plan_swing(
            replace(replan.problem, max_iterations=SwingProblem.max_iterations),
            replan.stored.params, previous.states, previous.torques,
            initial_shift=previous.terminal_shift,
        )
        return plan, True

    def _fresh_replan(
        self, replan: _Replan, previous: SwingPlan | None
    ) -> tuple[SwingPlan, bool]:
        """``"fresh"``: planned afresh from the measured start, as the bent gait's offline
        swings are, ending as high as the stored swing (which may be a fallback margin's)."""
        problem = replace(
            swing_problem(
                self.settings, self.target_dx, tuple(replan.start), first=False, bent=self.bent
            ),
            terminal_height=replan.stored.plan.problem.terminal_height,
        )
        return plan_bent_swing(problem, replan.stored.params), True

    def _walked_replan(
        self, replan: _Replan, previous: SwingPlan | None
    ) -> tuple[SwingPlan, bool]:
        """``"walk"``: the seed's start walked over to the measured one (full budget); it
        arrives when the walk reaches the measured start."""
        walked, reached = continue_start(
            replace(replan.problem, max_iterations=SwingProblem.max_iterations),
            replan.stored.params, replan.seed.plan, replan.start,
        )
        return walked, reached >= 1.0

    #: The re-plan attempts by ``ReplanAttempt.kind``: (plan, whether it starts at the
    #: measured state).
    _REPLAN_ATTEMPTS: dict[
        str,
        Callable[[TunedController, _Replan, SwingPlan | None], tuple[SwingPlan, bool]],
    ] = {
        "quick": _quick_replan,
        "refine": _refined_replan,
        "fresh": _fresh_replan,
        "walk": _walked_replan,
    }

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

        Beyond the planned list the swings repeat its last ``GaitSettings.period`` ones in
        turn: the stretched gait its last swing (it is periodic), the bent gait its last two
        (its swings alternate between ending with the body swinging fast and slowly:
        docs/tuned_controller.md, "A gait of period two").
        """
        last = len(self.swings) - 1
        if grasps <= last:
            return grasps
        period = min(self.gait.period, last + 1)
        return last - period + 1 + (grasps - last - 1) % period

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
        swing = self._swing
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
        guarded = near and swing.capture_guard > 0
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
                r_out[:, GRIPPER_HEIGHT_OUTPUT] -= swing.reference_drop
        else:
            c_out[:, 6:] = 0.0
            d_out[:, 6:] = 0.0
            r_out[:, 6:] = 0.0
        q = self._q_out
        q[:first_near, 6:, 6:] = 0.0
        q[first_near:, 6:, 6:] = self._q_gripper
        last = min(stages[-1], ref.length)
        q[-1, :6, :6] = self._q + settings.terminal_scale * ref.lqr_cost[last]
        y_max = None
        if guarded:
            # Support frame of a later swing: the capture height is the line, y = 0, at the
            # near stages up to the planned end (stage index + 1 + k <= planned).
            guard_end = max(planned - index, first_near)
            y_max = self._y_max
            y_max.fill(np.inf)
            y_max[first_near:guard_end, 0] = -swing.capture_guard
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


def _accepted(attempt: ReplanAttempt, plan: SwingPlan) -> bool:
    """Whether a re-plan attempt's swing is used (``ReplanAttempt.accept_defect``)."""
    if attempt.accept_defect is None:
        return bool(plan.converged)
    return bool(plan.max_defect < attempt.accept_defect)
