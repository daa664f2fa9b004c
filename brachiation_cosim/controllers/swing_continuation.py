"""The ``tuned`` controller's swing continuations: the swings the planner finds step by step.

The module holds the continuations, each step planned by :func:`.swing_planner.plan_swing`
warm-started from the last converged plan (:func:`continue_plan`): in the terminal body
angle for the first swing (:func:`plan_first_swing`), in the whole terminal condition from
the body-PD seed for a bent grasp pose (:func:`plan_terminal_continuation`,
:func:`plan_bent_swing`), in the start state (:func:`continue_start`) and in the
terminal-rate weight (:func:`_settle`), with their steps (the ``*_STEP*`` constants,
``APPROACH_CONTINUATION``, ``SETTLE_WEIGHTS``). They exist because the planner started
directly on these problems fails more often (docs/tuned_controller.md, Design notes, gives
the steps and the measurements). The swings of several transfers: :mod:`.gait`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike

from ..model import RobotParameters
from .swing_planner import (
    SwingPlan,
    SwingProblem,
    _body_hold_rollout,
    _terminal_rows,
    is_bent,
    plan_swing,
)

__all__ = [
    "plan_first_swing",
    "plan_terminal_continuation",
    "plan_bent_swing",
    "continue_start",
    "continue_plan",
]


#: Step of the continuation in the terminal body angle for the first swing, rad: the SQP
#: converges reliably from the body-PD seed only for a body angle near the one the free
#: terminal gives (about 0 at the start pose), and then in steps of this size (larger steps
#: fail; docs/tuned_controller.md, Design notes).
CONTINUATION_STEP_RAD = 0.1


def plan_first_swing(problem: SwingProblem, params: RobotParameters) -> SwingPlan:
    """The swing from the start pose, by continuation in the terminal body angle.

    First with the body angle free; then the terminal body angle is moved from where that
    swing ends to ``problem.terminal_body_angle`` in steps of ``CONTINUATION_STEP_RAD``, each
    plan warm-started from the previous one. For a bent grasp pose (target_dx < 2 l) the
    swing is found by :func:`plan_terminal_continuation` instead.
    """

    started = time.perf_counter()
    if is_bent(problem.target_dx, params) and problem.terminal_state is None:
        # The route of the stretched start (2 l) does not find the swings between closer
        # rungs; the terminal continuation does (docs/tuned_controller.md).
        return plan_bent_swing(problem, params)
    plan = plan_swing(replace(problem, terminal_body_angle=None), params)
    if problem.terminal_body_angle is None or problem.terminal_state is not None:
        return plan
    reached = float(plan.final_state[0] + plan.final_state[1])
    goal = problem.terminal_body_angle
    steps = max(1, int(math.ceil(abs(goal - reached) / CONTINUATION_STEP_RAD)))
    iterations = plan.iterations
    for value in np.linspace(reached, goal, steps + 1)[1:]:
        plan = plan_swing(
            replace(problem, terminal_body_angle=float(value)), params, plan.states, plan.torques
        )
        iterations += plan.iterations
    plan = _settle(problem, params, plan)
    plan.iterations += iterations
    plan.solve_time_s = time.perf_counter() - started
    return plan


#: Terminal continuation (:func:`plan_terminal_continuation`): first step and bounds of the
#: fraction of the way from the seed's own terminal values to the problem's; a step that
#: fails is halved (the steps it takes: docs/tuned_controller.md, Design notes).
TERMINAL_CONTINUATION_FIRST_STEP = 0.1
TERMINAL_CONTINUATION_MAX_STEP = 0.3
TERMINAL_CONTINUATION_MIN_STEP = 0.002
#: Fractions of ``approach_weight`` switched on one after the other at the end of the
#: terminal continuation.
APPROACH_CONTINUATION = (1e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0)


def plan_terminal_continuation(
    problem: SwingProblem,
    params: RobotParameters,
    absolute_guess: bool = False,
    update_shift_at_stalls: bool = False,
) -> SwingPlan:
    """A swing found by continuation in its terminal condition, from the body-PD seed.

    The seed (:func:`_body_hold_rollout`) is a physical swing that ends somewhere near the
    grasp; its own terminal values make a problem it solves. The offset of the terminal
    values (``SwingProblem.terminal_offset``) is then walked from there to zero with an
    adaptive step (``TERMINAL_CONTINUATION_*``), each plan warm-started from the last
    converged one. The slow-approach term is off during the walk (it pulls a plan that ends
    elsewhere away from its own terminal values) and switched on at its end, then the
    terminal rates are settled (:func:`_settle`). With ``problem.carry_shift`` every step
    warm-starts the terminal shift too; ``update_shift_at_stalls``: see :func:`plan_swing`.

    This is how the swings between two rungs closer than 2 l are found (from
    :func:`brachiation_cosim.model.rungs_start_state`): planned directly, or by the
    body-angle continuation of :func:`plan_first_swing`, they stall far from the grasp
    (docs/tuned_controller.md). Returns the last plan; ``converged`` says whether it solves
    ``problem``.
    """

    started = time.perf_counter()
    n = int(round(problem.duration_s / problem.sample_time_s))
    states, torques = _body_hold_rollout(problem, n, params, absolute_guess)
    rows, target = _terminal_rows(replace(problem, terminal_offset=None), params)
    offset = rows @ states[:, -1] - target
    walking = replace(problem, approach_weight=0.0)
    plan = plan_swing(
        replace(walking, terminal_offset=tuple(offset)), params, states, torques,
        update_shift_at_stalls=update_shift_at_stalls,
    )
    iterations = plan.iterations
    reached = 0.0
    if plan.converged:
        plan, reached, walked = continue_plan(
            plan,
            lambda lam: replace(walking, terminal_offset=tuple((1.0 - lam) * offset)),
            params,
            TERMINAL_CONTINUATION_FIRST_STEP,
            TERMINAL_CONTINUATION_MAX_STEP,
            TERMINAL_CONTINUATION_MIN_STEP,
            carry_shift=problem.carry_shift,
            update_shift_at_stalls=update_shift_at_stalls,
        )
        iterations += walked
    if reached < 1.0:
        plan.converged = False
    else:
        # The approach weight by continuation too (switched on at once, the planner can fail:
        # docs/tuned_controller.md, Design notes); a plan keeps the largest weight that
        # converged.
        approached = walking
        for fraction in APPROACH_CONTINUATION:
            trial_problem = replace(problem, approach_weight=fraction * problem.approach_weight)
            trial = plan_swing(
                trial_problem, params, plan.states, plan.torques,
                initial_shift=plan.terminal_shift if problem.carry_shift else None,
                update_shift_at_stalls=update_shift_at_stalls,
            )
            iterations += trial.iterations
            if not trial.converged:
                break
            plan, approached = trial, trial_problem
        plan = _settle(
            approached, params, plan, problem.carry_shift, update_shift_at_stalls
        )
    plan.iterations = iterations
    plan.solve_time_s = time.perf_counter() - started
    return plan


def plan_bent_swing(problem: SwingProblem, params: RobotParameters) -> SwingPlan:
    """A swing of the bent gait: :func:`plan_terminal_continuation` from the absolute body-PD
    seed; with ``problem.carry_shift``, if that fails, again with shift updates at stalls.

    Why the shift is carried: started from a zero shift, every continuation step rebuilds it
    through the penalty's residual, which lies above ``swing_planner.SHIFT_UPDATE_LEVEL``
    right after a step, so the slow-approach continuation stops at a small fraction of its
    weight and the tracking MPC leaves the plan near the grasp. Why stall updates only as a
    second try: each way fails for swings the other finds. The numbers:
    docs/tuned_controller.md, "The multiplier travels with the continuation".
    """
    plan = plan_terminal_continuation(problem, params, absolute_guess=True)
    if plan.converged or not problem.carry_shift:
        return plan
    retry = plan_terminal_continuation(
        problem, params, absolute_guess=True, update_shift_at_stalls=True
    )
    retry.iterations += plan.iterations
    retry.solve_time_s += plan.solve_time_s
    return retry


#: Continuation of the terminal-rate weight after a swing is found (weights, s^2/rad^2):
#: the grasp is planned nearly at rest, which keeps the impact loss small and makes the
#: post-grasp state (the next swing's start) a slow one. Started directly with a large
#: weight the planner fails more often, so the weight grows step by step, each step
#: warm-started. The stretched 2 l swing, whose arms pass the grasp pose scissoring, does
#: not converge at 100 and keeps 10 (docs/tuned_controller.md, Design notes).
SETTLE_WEIGHTS = (10.0, 100.0)


def _settle(
    problem: SwingProblem,
    params: RobotParameters,
    plan: SwingPlan,
    carry_shift: bool = False,
    update_shift_at_stalls: bool = False,
) -> SwingPlan:
    """Re-plan with growing terminal-rate weights, each warm-started; keep converged plans.

    ``carry_shift``: warm-start the terminal shift too; ``update_shift_at_stalls``: see
    :func:`plan_swing` (both for the bent gait, :func:`plan_terminal_continuation`).
    """

    if problem.terminal_state is not None:
        return plan
    iterations = plan.iterations
    for weight in SETTLE_WEIGHTS:
        if weight <= problem.terminal_rate_weight:
            continue
        trial = plan_swing(
            replace(problem, terminal_rate_weight=weight), params, plan.states, plan.torques,
            initial_shift=plan.terminal_shift if carry_shift else None,
            update_shift_at_stalls=update_shift_at_stalls,
        )
        iterations += trial.iterations
        if not trial.converged:
            break
        plan = trial
    plan.iterations = iterations
    return plan


#: Start-state continuation (:func:`continue_start`): first step and its bounds (fractions of
#: the way from the old start to the new one). The planner converges from a warm start only
#: for small moves of the start (docs/tuned_controller.md, Cycles), so the step grows by 1.5
#: after a converged plan, halves after a failed one, and the walk gives up below the
#: smallest step.
START_CONTINUATION_FIRST_STEP = 0.1
START_CONTINUATION_MAX_STEP = 0.25
START_CONTINUATION_MIN_STEP = 0.005


def continue_start(
    problem: SwingProblem,
    params: RobotParameters,
    plan: SwingPlan,
    new_start: ArrayLike,
) -> tuple[SwingPlan, float]:
    """Move a converged plan's start state to ``new_start`` by continuation.

    The planner converges from a warm start only when the start moves a little (planned
    directly from the post-grasp state, the swing does not converge; docs/tuned_controller.md,
    Cycles). The start is walked along ``s(lam) = (1 - lam) s_old + lam s_new`` with an
    adaptive step (``START_CONTINUATION_*``), each plan warm-started from the last converged
    one, with the problem's terminal condition (free rates).

    Returns
    -------
    plan : SwingPlan
        The last converged plan (from ``new_start`` if the walk arrived).
    reached : float
        How far the walk got, 0..1 (1: the plan starts at ``new_start``).
    """

    old = np.asarray(plan.states[:, 0], dtype=float)
    new = np.asarray(new_start, dtype=float)
    first_step = 1.0 if np.max(np.abs(new - old)) < 0.3 else START_CONTINUATION_FIRST_STEP
    plan, reached, _ = continue_plan(
        plan,
        lambda lam: replace(
            problem, start_state=tuple(float(v) for v in (1.0 - lam) * old + lam * new)
        ),
        params,
        first_step,
        START_CONTINUATION_MAX_STEP,
        START_CONTINUATION_MIN_STEP,
    )
    return plan, reached


def continue_plan(
    plan: SwingPlan,
    problem_at: Callable[[float], SwingProblem],
    params: RobotParameters,
    first_step: float,
    max_step: float,
    min_step: float,
    carry_shift: bool = False,
    update_shift_at_stalls: bool = False,
) -> tuple[SwingPlan, float, int]:
    """Continuation in a parameter ``lam`` from 0 (solved by ``plan``) to 1.

    Each trial plans ``problem_at(lam)`` warm-started from the last converged plan (its
    states and torques; with ``carry_shift`` its terminal shift too;
    ``update_shift_at_stalls``: see :func:`plan_swing`); the step grows by 1.5 (up to
    ``max_step``) after a converged trial and halves after a failed one; the walk gives up
    below ``min_step``. Returns the last converged plan, the ``lam`` it solves and the SQP
    iterations spent.
    """
    reached, step, iterations = 0.0, first_step, 0
    while reached < 1.0 and step >= min_step:
        trial_lam = min(1.0, reached + step)
        trial = plan_swing(
            problem_at(trial_lam), params, plan.states, plan.torques,
            initial_shift=plan.terminal_shift if carry_shift else None,
            update_shift_at_stalls=update_shift_at_stalls,
        )
        iterations += trial.iterations
        if trial.converged:
            plan, reached = trial, trial_lam
            step = min(1.5 * step, max_step)
        else:
            step *= 0.5
    return plan, reached, iterations
