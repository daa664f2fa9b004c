"""A new attempt's plan beside the loop: the planner process (controllers/replan_worker.py).

The plan it makes is the loop's own, its time is the lead's, a slow planner truncates the plan
instead of delaying a sample, and its failures reach the loop as errors.
"""

from __future__ import annotations

import pickle
import time

import numpy as np
import pytest

from brachiation_cosim import model
from brachiation_cosim.config import resolve_config
from brachiation_cosim.controllers.grasp_window import GraspWindowSettings
from brachiation_cosim.controllers.grasp_window_problem import _LineSearch, _SwingProblem
from brachiation_cosim.controllers.replan_worker import (
    PlanJob,
    PlannerProcess,
    plan,
    shared_planner,
)
from brachiation_cosim.errors import ConfigError
from brachiation_cosim.run import execute

#: A random plant of the Monte Carlo at 1.8 l whose first swing misses and whose second
#: attempt grasps (tests/test_grasp_window.py), with its noise seed.
_MISS_THEN_GRASP = {
    "target_dx": 0.9, "noise_std": 1e-3, "noise_rate_std": 1e-2, "seed": 1573832104,
    "stop_time": 3.5,
    "plant": {"fv1": 0.0165, "fv2": 0.0165, "fv3": 0.0165, "l": 0.5045, "m1": 1.038,
              "m2": 1.985, "m3": 0.975},
}


def _run(**grasp_window):
    config = resolve_config(dict(_MISS_THEN_GRASP, grasp_window=grasp_window),
                            preset="grasp_window")
    return execute(config)[1]


def _job(iterations: int, delay: float = 0.0, start=None) -> PlanJob:
    """A new attempt's plan at 1.8 l: from the swing's end, the swing run backwards and
    then forwards again (the "reversed" guess)."""
    settings = GraspWindowSettings(replan_iteration_delay_s=delay)
    params = model.RobotParameters()
    target = 0.9
    first = _SwingProblem(settings, params, target)
    x0 = model.rungs_start_state(target, params)
    swing, _ = first.plan(x0, np.zeros(settings.swing_samples), 30)
    end = first.rollout(x0, swing)[:, -1]
    guess = np.concatenate([swing[::-1], swing])
    problem = _SwingProblem(settings, params, target, guard_from_start=True)
    return PlanJob(problem, end if start is None else start, guess, iterations)


def test_the_planner_process_plans_what_the_loop_plans():
    in_loop = _run(replan_worker="loop")
    beside = _run(replan_worker="process")
    for metrics in (in_loop, beside):
        assert metrics["success"] and metrics["planning"]["attempts"] == [2]
    # The same iterations of the same line search: 2 a sample over the lead's 29 samples.
    assert beside["planning"]["replan_iterations"] == in_loop["planning"]["replan_iterations"]
    assert beside["planning"]["replan_iterations"][0] == 58
    assert beside["planning"]["replan_worker"] == "process"
    (grasp_loop,), (grasp_process,) = in_loop["grasps"], beside["grasps"]
    # Equal to rounding (the QPs are ProxSuite's to 1e-8): the grasp is the same grasp.
    assert grasp_process["gripper_speed_m_s"] == pytest.approx(
        grasp_loop["gripper_speed_m_s"], abs=1e-6)
    assert grasp_process["time_s"] == pytest.approx(grasp_loop["time_s"], abs=1e-9)
    # The loop waited for the planner only in the loop's mode of planning beside it.
    assert in_loop["planning"]["replan_waits_s"] == []
    assert len(beside["planning"]["replan_waits_s"]) == 1


def test_a_slow_planner_leaves_its_best_plan_and_delays_no_sample():
    # Each iteration takes 0.12 s more: within the lead (0.3 s) at most 2 of the 58 are done.
    # A sample that waited for the planner would take >= 0.12 s; every sample is far below.
    metrics = _run(replan_worker="process", replan_iteration_delay_s=0.12)
    planning = metrics["planning"]
    assert planning["replan_iterations"][0] <= 2
    assert planning["attempts"][0] >= 2  # the new attempt flew, on the truncated plan
    assert metrics["controller_step_ms"]["max"] < 60.0
    # The loop waited (outside its samples) for the lead's real time and no longer.
    assert 0.1 < planning["replan_waits_s"][0] < 0.3 + 0.2
    assert metrics["joint_violations"] == 0 and metrics["torque_violations"] == 0


def test_a_plan_job_runs_the_loops_line_search_to_its_iteration_budget():
    job = _job(iterations=5)
    published = []
    plan(job, lambda iterations, torques, done: published.append(
        (iterations, torques.copy(), done)) or True)
    search = _LineSearch(pickle.loads(pickle.dumps(job.problem)), job.start, job.guess,
                         blocked=True)
    for _ in range(5):
        search.iterate()
    iterations, torques, done = published[-1]
    assert done and iterations == 5
    np.testing.assert_array_equal(torques, search.torques)
    # Each better plan was published on the way, with its iteration count.
    assert [p[0] for p in published[:-1]] == sorted(p[0] for p in published[:-1])


def test_a_new_job_replaces_one_still_running():
    planner = shared_planner()
    planner.submit(_job(iterations=100, delay=0.05))
    time.sleep(0.1)
    planner.submit(_job(iterations=3))
    torques, iterations, done = planner.collect(budget_s=30.0)
    assert done and iterations == 3 and torques.shape == (180,)


def test_a_failing_plan_is_an_error_in_the_loop():
    planner = shared_planner()
    planner.submit(_job(iterations=3, start=np.zeros(3)))  # a state of 3 entries, not 6
    with pytest.raises(RuntimeError, match="planner process failed"):
        planner.collect(budget_s=30.0)
    # The planner serves the next job.
    planner.submit(_job(iterations=1))
    torques, iterations, done = planner.collect(budget_s=30.0)
    assert done and iterations == 1 and np.all(np.isfinite(torques))


def test_a_planner_process_that_has_ended_is_an_error_and_the_next_is_a_new_one():
    planner = PlannerProcess()
    planner.submit(_job(iterations=1))
    planner._process.kill()
    planner._process.wait()
    with pytest.raises(RuntimeError, match="planner process has ended"):
        planner.submit(_job(iterations=1))
        planner.collect(budget_s=30.0)
    planner.close()
    fresh = shared_planner()
    fresh.submit(_job(iterations=1))
    assert fresh.collect(budget_s=30.0)[2]


def test_a_forked_child_gets_a_planner_of_its_own(monkeypatch):
    parent = shared_planner()
    monkeypatch.setattr("os.getpid", lambda: parent._owner + 1)  # as in a forked child
    child = shared_planner()
    assert child is not parent
    child.submit(_job(iterations=1))
    assert child.collect(budget_s=30.0)[2]


def test_the_replan_worker_key_is_checked():
    with pytest.raises(ConfigError, match="replan_worker"):
        GraspWindowSettings(replan_worker="thread").validate()
    with pytest.raises(ConfigError, match="replan_iteration_delay_s"):
        GraspWindowSettings(replan_iteration_delay_s=-1.0).validate()
