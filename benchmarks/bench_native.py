"""Benchmark of the compiled kernels (:mod:`brachiation_cosim.native`) against numpy.

The hot spots, at the sizes the tuned controller and the swing planner use:

* ``prediction_model`` N = 30 (one controller sample's linearisation, horizon 30);
* ``rk4_step_with_jacobians`` n = 100 (one planner iteration's Jacobians, a 1 s swing);
* ``rollout_with_feedback`` n = 100 (one planner rollout, LQR feedback, torque bound);
* ``lqr_recursion`` and ``closed_loop_sensitivities`` n = 100 (one planner iteration's
  feedback gains and closed-loop sensitivities);
* ``condensed_qp`` and ``condensed_solution`` N = 30, n = 6, m = 1, p = 10, with the tuned
  controller's
  structure (outputs: the states and four gripper rows; diagonal weights but a dense last
  state block; 3 bounded angles and one bounded output per stage): its whole QP per sample
  (the backward recursion) and the solution's prediction;
* ``gripper_output_map`` N = 30 (the gripper rows of the output map near the grasp);
* ``rollout_with_jacobians`` n = 90: the grasp-window controller's rollout and its RK4
  Jacobians per sample (the numpy side: the planner's rollout and RK4 Jacobians, C kernels
  both, so this is the gain of the single pass);
* ``swing_step_qp`` n = 90 and n = 40, blocked: the grasp-window controller's QP per sample
  from that rollout (sensitivities, the approach, guard and joint-bound rows) at the first
  sample of its 1.8 l plan and 50 samples later (the shrinking horizon; the numpy side
  computes the sensitivities with the C kernel ``closed_loop_sensitivities``, as the
  controller did before);
* ``joint_update``: one step of the joint estimator's filter (13 states), along a swing.

The numpy side is the code the kernels replace (``discrete_model.rk4_step_with_jacobians``
itself; copies of the inline blocks of ``TunedController.compute``, ``plan_swing`` and
``LinearTimeVaryingMPC.solve``, the same as in ``tests/test_native.py``). Each time is the
median over ``--repeats`` timeit repeats of the per-call time (each repeat runs the call
enough times to last ~0.2 s), BLAS limited to one thread. Before timing, the two results are
compared (largest deviation relative to the largest magnitude, the last column).

Run: ``python benchmarks/bench_native.py [--repeats R] [--cpu-time]`` (on a shared machine,
pin it to one core with ``taskset -c 0`` and time by CPU time).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import timeit
from collections.abc import Callable

import numpy as np

from brachiation_cosim import model, native
from brachiation_cosim.controllers import discrete_model as dm
from brachiation_cosim.controllers import estimation, grasp_window_problem, tuned
from brachiation_cosim.controllers import swing_planner as sp
from brachiation_cosim.controllers.lmpc_core import condensed_qp, condensed_solution

H = 0.01  # controller sample time = RK4 step, s


def _cases(params: model.RobotParameters) -> list[tuple[str, Callable, Callable]]:
    """(label, numpy call, C call) on seeded data of the controller's and planner's sizes."""
    rng = np.random.default_rng(0)

    def states(count: int) -> np.ndarray:
        return np.concatenate([
            rng.uniform(-np.pi, np.pi, (3, count)), rng.uniform(-6.0, 6.0, (3, count))
        ])

    x30, u30 = states(30), rng.uniform(-20.0, 20.0, 30)
    x100, u100 = states(100), rng.uniform(-20.0, 20.0, 100)

    # A planner rollout: LQR gains along a nominal swing, perturbed start and torques.
    start = np.asarray(model.PAPER_START_STATE, dtype=float)
    torques = 3.0 * np.sin(np.linspace(0.0, 3.0, 100))
    nominal, _ = dm.rollout_with_feedback.numpy(
        start, np.zeros((6, 101)), torques, np.zeros((100, 1, 6)), H, np.inf, params
    )
    _, a_mat, b_mat = dm.rk4_step_with_jacobians(nominal[:, :-1], torques, H, params)
    gains = dm.lqr_recursion.numpy(
        a_mat, b_mat, sp._ROLLOUT_Q, sp._ROLLOUT_R, 100.0 * sp._ROLLOUT_Q
    )[0]
    perturbed = start + rng.normal(0.0, 0.05, 6)
    trial = torques + rng.normal(0.0, 1.0, 100)
    limit = 4.0
    p_end = 100.0 * sp._ROLLOUT_Q

    n, m, p, N = 6, 1, 10, 30
    w = rng.normal(size=(N, p, p))
    mpc = {
        "x0": rng.normal(size=n), "A": np.eye(n) + 0.05 * rng.normal(size=(N, n, n)),
        "B": rng.normal(size=(N, n, m)), "c": rng.normal(size=(N, n)),
        "C": rng.normal(size=(N, p, n)), "d": rng.normal(size=(N, p)),
        "r": rng.normal(size=(N, p)), "Q": w @ w.transpose(0, 2, 1),
    }
    # The tuned controller's QP: C = [I; gripper rows], diagonal Q (a dense terminal block).
    weights = np.zeros((N, p, p))
    weights[:, range(p), range(p)] = rng.uniform(0.1, 100.0, (N, p))
    terminal = rng.normal(size=(n, n))
    weights[-1, :n, :n] += terminal @ terminal.T
    outputs = np.concatenate([np.broadcast_to(np.eye(n), (N, n, n)),
                              rng.normal(size=(N, p - n, n))], axis=1)
    tuned_qp = {
        **mpc, "C": outputs, "Q": weights, "R": np.full((N, m, m), 0.01),
        "u_ref": rng.normal(size=(N, m)), "y_min": np.full((N, 1), -np.inf),
        "y_max": np.where(np.arange(N)[:, None] > 20, 0.5, np.inf),
    }
    structures = [
        native.CondensedQP(n, m, p, N, N, [-30.0], [30.0], (0, 1, 2), [-np.pi] * 3, [np.pi] * 3,
                           (7,))
        for _ in range(2)
    ]
    native.condensed_qp(**tuned_qp, qp=structures[0])
    variables = rng.uniform(-30.0, 30.0, N * m)

    def condensed(function: Callable, qp: native.CondensedQP) -> tuple:
        constant, _ = function(**tuned_qp, qp=qp)
        return constant, qp.x_free, qp.gamma, qp.hessian, qp.gradient, qp.constraints

    points = states(30)  # gripper_output_map: the prediction points of a sample
    swing = {count: _swing_step_arguments(count) for count in (90, 40)}
    joint = _joint_update_arguments()
    return [
        (
            "prediction_model N=30",
            lambda: tuned.prediction_model.numpy(x30, u30, params, H),
            lambda: native.prediction_model(x30, u30, params, H),
        ),
        (
            "rk4_step_with_jacobians n=100",
            lambda: dm.rk4_step_with_jacobians.numpy(x100, u100, H, params),
            lambda: native.rk4_step_with_jacobians(x100, u100, H, params),
        ),
        (
            "rollout_with_feedback n=100",
            lambda: dm.rollout_with_feedback.numpy(
                perturbed, nominal, trial, gains, H, limit, params
            ),
            lambda: native.rollout_with_feedback(
                perturbed, nominal, trial, gains, H, limit, params
            ),
        ),
        (
            "lqr_recursion n=100",
            lambda: dm.lqr_recursion.numpy(a_mat, b_mat, sp._ROLLOUT_Q, sp._ROLLOUT_R, p_end),
            lambda: native.lqr_recursion(a_mat, b_mat, sp._ROLLOUT_Q, sp._ROLLOUT_R, p_end),
        ),
        (
            "closed_loop_sensitivities n=100",
            lambda: dm.closed_loop_sensitivities.numpy(a_mat, b_mat, gains),
            lambda: native.closed_loop_sensitivities(a_mat, b_mat, gains),
        ),
        (
            "condensed_qp N=30 (tuned's QP)",
            lambda: condensed(condensed_qp.numpy, structures[1]),
            lambda: condensed(native.condensed_qp, structures[0]),
        ),
        (
            "condensed_solution N=30",
            lambda: condensed_solution.numpy(variables, structures[0]),
            lambda: native.condensed_solution(variables, structures[0]),
        ),
        (
            "gripper_output_map N=30",
            lambda: dm.gripper_output_map.numpy(points, params),
            lambda: native.gripper_output_map(points, params),
        ),
        (
            "rollout_with_jacobians n=90",
            lambda: grasp_window_problem.rollout_with_jacobians.numpy(
                x100[:, 0], u100[:90], H, params
            ),
            lambda: native.rollout_with_jacobians(x100[:, 0], u100[:90], H, params),
        ),
        *(
            (
                f"swing_step_qp n={count} blocked",
                lambda count=count: grasp_window_problem.swing_step_qp.numpy(*swing[count]),
                lambda count=count: native.swing_step_qp(*swing[count]),
            )
            for count in swing
        ),
        (
            "joint_update (13 states)",
            lambda: estimation._joint_update.numpy(*joint),
            lambda: native.joint_update(*joint),
        ),
    ]


def _swing_step_arguments(count: int) -> tuple:
    """swing_step_qp's arguments at the first sample of the grasp-window controller's 1.8 l
    plan, its horizon cut to the last ``count`` samples (their states from the plan), the
    torques 0.3 N m (rms) off the plan: at the plan itself the gradient is a difference of
    much larger terms, so the deviation relative to its largest magnitude says little."""
    from brachiation_cosim.config import resolve_config

    controller = resolve_config({"target_dx": 0.9}, preset="grasp_window").build_controller()
    problem, settings = controller._problem, controller.settings
    torques = controller._torques + np.random.default_rng(count).normal(
        0.0, 0.3, controller._torques.size
    )
    states = problem.rollout(controller.start_state, torques)
    states, torques = states[:, -count - 1:], torques[-count:]
    first = max(count - settings.approach_samples, 1)
    start = max(first - settings.guard_samples, 1)
    starts, _ = problem._blocking(count)
    _, a, b = dm.rk4_step_with_jacobians(states[:, :-1], torques, H, problem.params)
    return (
        states, a, b, torques, problem.params, problem._torque_weights(states, count),
        settings.damping, first,
        problem._references(count, np.arange(first, count + 1), states), problem.weights,
        start, problem.guard_height, settings.weight_height, np.pi - settings.joint_margin,
        starts, settings.trust_region, problem.params.tau_max,
    )


def _joint_update_arguments() -> tuple:
    """joint_update's arguments after 30 samples of a noisy swing."""
    params = model.RobotParameters()
    rng = np.random.default_rng(1)
    estimator = estimation.JointEstimator(params, H)
    x = np.asarray(model.PAPER_START_STATE, dtype=float)
    estimator.start(x)
    for k in range(30):
        x = dm.rk4_step(x, 3.0 * np.sin(0.1 * k), H, params)
        estimator.update(x + rng.normal(0.0, 1e-3, 6), 3.0 * np.sin(0.1 * k))
    return (
        estimator.mean, estimator.covariance, x, 1.0, H, estimator.nominal,
        estimator._process, estimator._measurement, estimator._lower, estimator._upper,
        estimation._PHYSICAL_INDEX, estimation.DIFFERENCE_STEP,
    )


def _deviation(reference: tuple, result: tuple) -> float:
    """Largest |difference| over the largest |reference| of each output, the worst output."""
    worst = 0.0
    for ref, got in zip(reference, result, strict=True):
        ref = np.asarray(ref, dtype=float)
        scale = float(np.max(np.abs(ref))) or 1.0
        worst = max(worst, float(np.max(np.abs(np.asarray(got) - ref))) / scale)
    return worst


def median_call_time(call: Callable, repeats: int, cpu_time: bool = False) -> float:
    """Median per-call time, s, over ``repeats`` timeit repeats of ~0.2 s each (wall clock,
    or this process's CPU time, which other processes' load does not inflate)."""
    timer = timeit.Timer(call, timer=time.process_time if cpu_time else time.perf_counter)
    number, _ = timer.autorange()  # calls per repeat so that one lasts >= 0.2 s
    return statistics.median(t / number for t in timer.repeat(repeat=repeats, number=number))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="timeit repeats (default 7)")
    parser.add_argument(
        "--cpu-time", action="store_true",
        help="time by this process's CPU time instead of the wall clock (a shared machine)",
    )
    args = parser.parse_args(argv)
    if not native.available():
        print(f"native kernels unavailable: {native.unavailable_reason()}", file=sys.stderr)
        return 1
    from threadpoolctl import threadpool_limits

    params = model.RobotParameters()
    rows = []
    with threadpool_limits(limits=1, user_api="blas"):
        for label, numpy_call, c_call in _cases(params):
            deviation = _deviation(numpy_call(), c_call())
            t_numpy = median_call_time(numpy_call, args.repeats, args.cpu_time)
            t_c = median_call_time(c_call, args.repeats, args.cpu_time)
            rows.append((label, t_numpy, t_c, deviation))
    clock = "CPU time" if args.cpu_time else "wall clock"
    print(f"native kernels: {native.library_path()}; medians of {args.repeats} repeats, {clock}")
    print(f"{'kernel':32s} {'numpy [us]':>11s} {'C [us]':>9s} {'speedup':>8s} {'max dev':>9s}")
    for label, t_numpy, t_c, deviation in rows:
        print(
            f"{label:32s} {t_numpy * 1e6:11.1f} {t_c * 1e6:9.1f} {t_numpy / t_c:7.1f}x "
            f"{deviation:9.1e}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
