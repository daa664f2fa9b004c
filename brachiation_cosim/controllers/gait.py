"""The ``tuned`` controller's gait: the swings of several consecutive transfers.

Each swing starts from the predicted post-grasp state of the one before, in the relabelled
frame (:func:`brachiation_cosim.model.grasp_transition`), and ends in the same grasp pose.
The stretched gait (target_dx = 2 l) walks each swing over from the previous one by
continuation in the start state (:func:`.swing_continuation.continue_start`) until two successive
starts agree (a periodic gait); the bent gait (target_dx < 2 l) plans every swing afresh
(:func:`.swing_continuation.plan_bent_swing`) from the state the sampled loop sees after the
capture (:func:`sampled_post_grasp_state`), and walks a swing it does not find over from
the gait between closer rungs. Design and measurements: docs/tuned_controller.md.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from .. import model
from ..model import RobotParameters
from .discrete_model import rk4_step, unwrap_to
from .swing_continuation import (
    TERMINAL_CONTINUATION_FIRST_STEP,
    TERMINAL_CONTINUATION_MAX_STEP,
    TERMINAL_CONTINUATION_MIN_STEP,
    continue_plan,
    continue_start,
    plan_bent_swing,
    plan_first_swing,
)
from .swing_planner import SwingPlan, SwingProblem, is_bent, plan_swing

__all__ = ["PERIODIC_TOLERANCE", "plan_cycles", "sampled_post_grasp_state"]

#: Two successive post-grasp states closer than this (rad, rad/s, largest component) are
#: taken as the fixed point of the stretched gait: its list of swings ends there, and every
#: later swing repeats the last plan. With the defaults swings 4 and 5 are the first two to
#: start within it of each other, so the list has five swings (the distances between the
#: starts: docs/tuned_controller.md, Cycles).
PERIODIC_TOLERANCE = 1e-2


#: Bisection of the capture instant inside a sample (:func:`sampled_post_grasp_state`): 40
#: halvings of the 10 ms sample locate it to 1e-14 s, far below what the state depends on.
CAPTURE_BISECTIONS = 40


def sampled_post_grasp_state(
    plan: SwingPlan, params: RobotParameters, capture_height: float
) -> tuple[NDArray, RobotParameters] | None:
    """The state the controller measures at the first sample after the planned capture.

    The plant closes the gripper when it rises through ``capture_height`` (m, in the plan's
    support frame), inside a sample period; the controller sees the post-grasp state at the
    next sample, after the rest of that period has run in the new support frame under the
    torque it held. Located here on the plan: the sample ``k`` at whose end the gripper is
    first above the capture height, the instant inside it by bisection on the RK4 sub-step
    (``CAPTURE_BISECTIONS``), the impact (:func:`brachiation_cosim.model.grasp_transition`),
    then RK4 over the rest of the period with ``torques[k]`` held.

    Returns the state at sample ``k + 1`` in the new frame and the relabelled parameters;
    None if the planned gripper never rises through the capture height.
    """
    heights = model.gripper_position(plan.states[:3], params)[1] - capture_height
    rising = np.flatnonzero((heights[:-1] < 0.0) & (heights[1:] >= 0.0))
    if rising.size == 0:
        return None
    k = int(rising[0])
    x_k, u_k, h = plan.states[:, k], float(plan.torques[k]), plan.sample_time
    low, high = 0.0, h
    for _ in range(CAPTURE_BISECTIONS):
        mid = 0.5 * (low + high)
        y = model.gripper_position(rk4_step(x_k, u_k, mid, params)[:3], params)[1]
        low, high = (mid, high) if y < capture_height else (low, mid)
    post, labelled, _loss = model.grasp_transition(rk4_step(x_k, u_k, high, params), params)
    return rk4_step(post, u_k, h - high, labelled), labelled


#: Bent gait: a swing that :func:`.swing_continuation.plan_bent_swing` does not find is walked
#: over from the same swing of the gait between rungs closer by this step (a fraction of l),
#: itself planned with this fallback up to ``SPACING_FALLBACK_DEPTH`` steps deep (so up to
#: 0.2 l closer; see :func:`_bent_swing_from_closer_spacing`).
SPACING_FALLBACK_STEP = 0.05
SPACING_FALLBACK_DEPTH = 4


def _bent_swing_from_closer_spacing(
    first: SwingProblem,
    index: int,
    problem: SwingProblem,
    labelled: RobotParameters,
    params: RobotParameters,
    later_end_height: float,
    capture_tolerance: float,
    cycles: int,
    depth: int,
    closer_gait: list[list[SwingPlan]],
) -> SwingPlan | None:
    """Swing ``index`` of a bent gait (``problem``), by continuation from a closer spacing.

    The gait of ``cycles`` swings between rungs ``SPACING_FALLBACK_STEP * l`` closer is
    planned from its two-rung start (:func:`brachiation_cosim.model.rungs_start_state`), with
    this fallback ``depth - 1`` steps deep (once: kept in ``closer_gait`` for the later
    swings); if its swing ``index`` is found, it is walked
    (:func:`.swing_continuation.continue_plan`) to ``problem`` in the spacing and the start state
    together, keeping the source plan's approach and rate weights. Why: the second swing's
    terminal walk from the body-PD seed stalls at some spacings, while one step closer that
    swing is found and a short walk from it reaches the wanted one (docs/tuned_controller.md,
    "Swings that are not found are walked over from a closer spacing"). Returns None if the
    closer gait or the walk fails.
    ``first`` is the gait's first problem, ``labelled`` the model in swing ``index``'s
    labelling.
    """
    started = time.perf_counter()
    closer_dx = problem.target_dx - SPACING_FALLBACK_STEP * params.l
    if closer_dx <= 0.0:
        return None
    if not closer_gait:
        closer_start = tuple(float(v) for v in model.rungs_start_state(closer_dx, params))
        closer_gait.append(plan_cycles(
            replace(first, target_dx=closer_dx, start_state=closer_start), params, cycles,
            later_end_height, capture_tolerance, spacing_fallback=depth - 1,
        ))
    gait = closer_gait[0]
    if len(gait) <= index or not gait[index].converged:
        return None
    source = gait[index]
    start_from = np.asarray(source.problem.start_state, dtype=float)
    start_to = unwrap_to(problem.start_state, start_from)

    def at(lam: float) -> SwingProblem:
        return replace(
            source.problem,
            start_state=tuple(float(v) for v in (1.0 - lam) * start_from + lam * start_to),
            target_dx=(1.0 - lam) * closer_dx + lam * problem.target_dx,
        )

    plan, reached, iterations = continue_plan(
        source, at, labelled, TERMINAL_CONTINUATION_FIRST_STEP, TERMINAL_CONTINUATION_MAX_STEP,
        TERMINAL_CONTINUATION_MIN_STEP, carry_shift=problem.carry_shift,
    )
    if reached < 1.0:
        return None
    plan.iterations = iterations
    plan.solve_time_s = time.perf_counter() - started
    return plan


def plan_cycles(
    problem: SwingProblem,
    params: RobotParameters,
    cycles: int,
    later_end_height: float = 0.0,
    capture_tolerance: float = 1e-3,
    spacing_fallback: int = SPACING_FALLBACK_DEPTH,
) -> list[SwingPlan]:
    """The swings of ``cycles`` consecutive transfers, each from the previous one's grasp.

    Swing 1 starts at ``problem.start_state`` (:func:`.swing_continuation.plan_first_swing`).
    Swing i + 1 starts from :func:`brachiation_cosim.model.grasp_transition` of swing i's
    final state (in the relabelled frame, m1 and m3 swapped) and ends in the same grasp pose
    (joint angles, body angle and upward gripper speed; the rates are free). It is found by
    continuation in the start state (:func:`.swing_continuation.continue_start`) from swing i
    (the bent gait's swings, target_dx < 2 l: each afresh by
    :func:`.swing_continuation.plan_bent_swing`). The stretched gait's post-grasp states converge
    to a fixed point, a periodic gait: once two successive starts agree within
    ``PERIODIC_TOLERANCE`` the list stops early (where, with the defaults: there), and
    swing k > len uses the last plan. The bent gait has period two and is planned to
    ``cycles`` swings. A bent swing that is not found is walked over from a closer spacing
    (:func:`_bent_swing_from_closer_spacing`, ``spacing_fallback`` steps deep; 0: not). If a
    swing is not found, the list ends with a plan that is not converged (``converged``
    False).

    The plant captures the gripper when it rises through ``-capture_tolerance`` in the world,
    and the new pivot holds there, so the first swing's capture height is below its line and
    every later one's is the support line itself; the swings after the first therefore end
    ``later_end_height`` (m) above their line (see
    :attr:`.swing_planner.SwingProblem.terminal_height`; planned to end on the line, the later
    grasps come late or not at all: docs/tuned_controller.md, "Capture height after the first
    grasp").

    Where the grasp is predicted: in the stretched gait (target_dx = 2 l) at the planned end
    (see the comment below); in the bent gait at the sampled capture
    (:func:`sampled_post_grasp_state`, capture heights ``-capture_tolerance`` in the first
    swing's frame and 0 in the later ones'). The bent gait ends with the body swinging fast
    and the gripper decelerating sharply, so the few milliseconds between the capture and
    the planned end move the closed loop's next start beyond what a quick re-plan absorbs
    (docs/tuned_controller.md, "The next swing starts where the sampled loop will see it").
    """

    first = problem
    bent = is_bent(problem.target_dx, params)
    plans = [plan_first_swing(problem, params)]
    labelled = params
    closer_gait: list[list[SwingPlan]] = []  # planned once, when first needed
    if bent and spacing_fallback > 0 and not plans[0].converged:
        walked = _bent_swing_from_closer_spacing(
            first, 0, first, params, params, later_end_height, capture_tolerance, cycles,
            spacing_fallback, closer_gait,
        )
        plans[0] = plans[0] if walked is None else walked
    problem = replace(problem, terminal_height=later_end_height)
    for _ in range(1, cycles):
        # The stretched gait's grasp is predicted at the planned end: the closed loop
        # grasps within a sample or two of it, and from the post-grasp state at the planned
        # gripper's earlier crossing of the capture height the start continuation fails
        # (docs/tuned_controller.md, Cycles).
        sampled = None
        if bent:
            capture_height = -capture_tolerance if len(plans) == 1 else 0.0
            sampled = sampled_post_grasp_state(plans[-1], labelled, capture_height)
        if sampled is None:
            post, labelled, _loss = model.grasp_transition(plans[-1].final_state, labelled)
        else:
            post, labelled = sampled
        post = unwrap_to(post, plans[-1].states[:, 0])
        previous_start = plans[-1].states[:, 0]
        following = replace(problem, start_state=tuple(float(v) for v in post))
        if bent:
            # The bent gait: its post-grasp body swings, far from the rest it started in, so
            # a walk in the start state stalls; planned afresh by terminal continuation, the
            # swings are found (docs/tuned_controller.md, Design notes).
            plan = plan_bent_swing(following, labelled)
            if spacing_fallback > 0 and not plan.converged:
                walked = _bent_swing_from_closer_spacing(
                    first, len(plans), following, labelled, params, later_end_height,
                    capture_tolerance, cycles, spacing_fallback, closer_gait,
                )
                plan = plan if walked is None else walked
            plans.append(plan)
            if not plan.converged:
                break
            continue
        plan, reached = continue_start(problem, labelled, plans[-1], post)
        if reached < 1.0:
            plan = plan_swing(following, labelled, plan.states, plan.torques)
            plans.append(plan)
            if not plan.converged:
                break
            continue
        plans.append(plan)
        if np.max(np.abs(post - previous_start)) < PERIODIC_TOLERANCE and len(plans) > 2:
            break
    return plans
