"""The grasp-window controller (controllers/grasp_window.py): transfers at any spacing.

Every closed-loop test states its margin: the grasp criterion is 1 cm from the target and
0.1 m/s; the design grasps ~2 mm from the target (``target_offset``) at ~0.05 m/s.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from brachiation_cosim import model
from brachiation_cosim.config import resolve_config
from brachiation_cosim.controllers.grasp_window import GraspWindowSettings, gripper_outputs
from brachiation_cosim.errors import ConfigError
from brachiation_cosim.run import execute

#: Required margins of a successful grasp in these tests: speed at most 0.08 m/s (0.02 m/s
#: below the criterion) and distance at most 7 mm (3 mm inside it).
SPEED_LIMIT_M_S = 0.08
DISTANCE_LIMIT_M = 0.007


def _run(**document):
    config = resolve_config(document, preset="grasp_window")
    return execute(config)


def _assert_grasp_with_margin(metrics: dict) -> dict:
    assert metrics["success"], metrics["grasps"]
    (grasp,) = metrics["grasps"]
    assert grasp["gripper_speed_m_s"] <= SPEED_LIMIT_M_S
    assert grasp["target_distance_m"] <= DISTANCE_LIMIT_M
    assert metrics["joint_violations"] == 0 and metrics["torque_violations"] == 0
    return grasp


def test_gripper_outputs_match_the_model_and_their_jacobian_central_differences():
    rng = np.random.default_rng(3)
    params = model.RobotParameters()
    for _ in range(5):
        x = rng.uniform(-2, 2, 6)
        z, jac = gripper_outputs(x, params)
        np.testing.assert_allclose(z[:2], model.gripper_position(x[:3], params).ravel(), atol=1e-14)
        np.testing.assert_allclose(z[2:], model.gripper_velocity(x, params).ravel(), atol=1e-13)
        numeric = np.empty((4, 6))
        for j in range(6):
            step = np.zeros(6)
            step[j] = 1e-6
            numeric[:, j] = (gripper_outputs(x + step, params)[0]
                             - gripper_outputs(x - step, params)[0]) / 2e-6
        np.testing.assert_allclose(jac, numeric, atol=1e-8)


def test_nominal_single_transfer_grasps_slowly_inside_the_window():
    _, metrics = _run()
    grasp = _assert_grasp_with_margin(metrics)
    # The capture comes inside the approach segment, before the planned end (0.9 s).
    assert 0.75 < grasp["time_s"] < 0.9
    assert metrics["planning"]["stopped_reason"] is None


@pytest.mark.parametrize(
    "plant",
    [{"m2": 2.2}, {"m1": 0.9}, {"m3": 1.1}, {"fv1": 0.0, "fv2": 0.0, "fv3": 0.0}],
    ids=["m2x1.1", "m1x0.9", "m3x1.1", "friction x0"],
)
def test_model_error_still_grasps_with_margin(plant):
    _, metrics = _run(plant=plant)
    _assert_grasp_with_margin(metrics)


def test_noisy_measurements_still_grasp_with_margin():
    _, metrics = _run(noise_std=1e-3, noise_rate_std=1e-2, seed=1)
    _assert_grasp_with_margin(metrics)


def test_a_torque_delayed_by_one_sample_still_grasps():
    result, metrics = _run(actuation_delay="one-sample")
    _assert_grasp_with_margin(metrics)
    # The plant really got each torque one sample late.
    np.testing.assert_array_equal(result.u[1:], result.u_command[:-1])
    assert result.u[0] == 0.0


@pytest.mark.parametrize("spacing", [1.0, 0.9], ids=["2 l", "1.8 l"])
def test_a_torque_applied_when_computed_still_grasps(spacing):
    # The controller times itself and plans from where the torque still on the motor leads
    # until its answer is ready (without that, the nominal 2 l transfer missed the line by
    # 37 mm under a ~1.2 ms delay, measured).
    result, metrics = _run(actuation_delay="measured", target_dx=spacing)
    _assert_grasp_with_margin(metrics)
    assert np.all(result.actuation_time_s > 0.0)
    # The filter is told when each torque reached the motor, so its model stays the plant's:
    # every estimate within 2 standard deviations of the truth (measured: < 0.05; fed the
    # step's mean torque instead, m2 was 9-20 off and the grasp speed at 1.8 l varied with
    # the machine's timing between 0.02 and 0.11 m/s).
    estimate = metrics["planning"]["estimate"]
    for name, value in estimate["parameters"].items():
        assert abs(value - estimate["nominal"][name]) < 2.0 * estimate["std"][name], name
    # Each torque reached the motor within its step; on a loaded machine a sample that took
    # the whole step leaves the previous torque on the motor for it (the master's rule).
    in_step = result.actuation_time_s < 0.01
    assert np.count_nonzero(in_step) >= 0.9 * in_step.size
    np.testing.assert_array_equal(result.u[in_step], result.u_command[in_step])
    assert metrics["actuation_delay"] == "measured"


def test_perturbing_the_start_by_1e_9_rad_changes_no_outcome():
    start = np.array(model.PAPER_START_STATE, dtype=float)
    speeds = []
    for delta in (0.0, 1e-9, -1e-9):
        _, metrics = _run(start_state=list(start + [delta, 0, 0, 0, 0, 0]))
        speeds.append(_assert_grasp_with_margin(metrics)["gripper_speed_m_s"])
    assert max(speeds) - min(speeds) < 1e-4


def test_a_missed_transfer_tries_again_then_stops_with_a_reason_in_bounded_time():
    # With the gripper kept open every attempt misses: at 1.8 l the controller swings back
    # and tries again, each new swing planned over its lead, then gives up (after its third
    # attempt, or earlier if no swing back keeps the joints within +-pi: an open gripper
    # rises past the line, unlike a real miss), says so, and only damps the body joint.
    result, metrics = _run(target_dx=0.9, cycles=0, grip=False, stop_time=8.0)
    planning = metrics["planning"]
    reason = planning["stopped_reason"]
    assert reason is not None and "no grasp within 0.05 s" in reason
    (attempts,) = planning["attempts"]
    assert attempts >= 2 and f"{attempts} attempt" in reason
    # Each new swing was planned over its lead (30 samples), at most
    # replan_iterations_per_sample line-search iterations a sample from its second.
    per_sample = GraspWindowSettings().replan_iterations_per_sample
    assert len(planning["replan_iterations"]) == attempts - 1
    assert all(0 < n <= 29 * per_sample for n in planning["replan_iterations"])
    assert metrics["controller_step_ms"]["max"] < 100.0
    # After the stop: the torque is -2 N m s/rad times omega2.
    last_end = float(re.search(r"last planned for ([0-9.]+) s", reason).group(1))
    late = result.time > last_end + 0.07
    assert np.count_nonzero(late) > 50
    np.testing.assert_allclose(result.u[late], -2.0 * result.measured_state[late, 4], atol=1e-12)
    # Each new swing keeps the gripper below the line until its approach: it comes up to
    # the capture height only near the target (x = 0.9 m), after the release from the rung
    # behind (x = -0.9 m).
    gripper = model.gripper_position(result.state[:, :3].T, model.RobotParameters())
    near_line = (gripper[1] > -2e-3) & (result.time > 0.1) & (result.time <= last_end)
    assert np.count_nonzero(near_line) > 3
    assert np.all(np.abs(gripper[0][near_line] - 0.9) < 0.05)


def test_at_2_l_a_miss_swings_back_passively_and_stays_within_the_joint_bounds():
    # At 2 l the reversed swing would run back onto the start pose, on -pi, and set the body
    # spinning; the swing back is guessed as the robot swinging under the stop law instead.
    # With the gripper kept open every attempt misses; the robot swings back and forth
    # within +-pi, then stops with the reason and damps the body joint.
    result, metrics = _run(cycles=0, grip=False, stop_time=8.0)
    planning = metrics["planning"]
    reason = planning["stopped_reason"]
    (attempts,) = planning["attempts"]
    assert attempts >= 2 and reason is not None and f"{attempts} attempt" in reason
    assert metrics["joint_violations"] == 0
    last_end = float(re.search(r"last planned for ([0-9.]+) s", reason).group(1))
    late = result.time > last_end + 0.07
    assert np.count_nonzero(late) > 50
    np.testing.assert_allclose(result.u[late], -2.0 * result.measured_state[late, 4], atol=1e-12)


def test_at_2_l_with_only_the_reversed_guess_a_miss_stops_with_a_reason():
    result, metrics = _run(
        cycles=0, grip=False, stop_time=2.0, grasp_window={"retry_guesses": ["reversed"]}
    )
    reason = metrics["planning"]["stopped_reason"]
    assert reason is not None and "1 attempt" in reason and "+-pi" in reason
    late = result.time > 1.0
    np.testing.assert_allclose(result.u[late], -2.0 * result.measured_state[late, 4], atol=1e-12)


#: Arms 4 % longer than the model's at 2 l, with the campaign's noise (seed 8): the first
#: attempt stops short of the line, and the estimate predicts the second crossing too fast.
_LONG_2L = {"target_dx": 1.0, "plant": {"l": 0.52}, "noise_std": 1e-3,
            "noise_rate_std": 1e-2, "seed": 8}


@pytest.mark.parametrize(
    ("spacing", "plant", "seed", "closing"),
    [
        (0.9, {"fv1": 0.0165, "fv2": 0.0165, "fv3": 0.0165, "l": 0.5045, "m1": 1.038,
               "m2": 1.985, "m3": 0.975}, 1573832104, {}),
        (0.8, {"fv1": 0.0017, "fv2": 0.0017, "fv3": 0.0017, "l": 0.5088, "m1": 0.996,
               "m2": 1.821, "m3": 0.968}, 1696885156, {}),
    ],
    ids=["1.8 l", "1.6 l"],
)
def test_after_a_miss_the_next_attempt_grasps(spacing, plant, seed, closing):
    # Random plants of the Monte Carlo, with the campaign's noise: the first coast to the
    # line stops short of the capture height, the second attempt grasps with the margins
    # above (2 l with longer arms: the test below).
    _, metrics = _run(target_dx=spacing, plant=plant, noise_std=1e-3, noise_rate_std=1e-2,
                      seed=seed, grasp_window=closing)
    assert metrics["planning"]["attempts"] == [2]
    grasp = _assert_grasp_with_margin(metrics)
    assert grasp["time_s"] > 2.0


@pytest.fixture
def closing_record(monkeypatch):
    """Per sample of a grasp_window run: (time, gripper_open, predicted crossing or None)."""
    from brachiation_cosim.controllers import grasp_window

    record = []
    compute = grasp_window.GraspWindowController.compute

    def recording(self, measurement):
        u = compute(self, measurement)
        active = self.stopped_reason is None and self._replan is None
        crossing = self.predicted_crossing(u, u) if active else None  # no delay: u all along
        record.append((measurement.time, self.gripper_open, crossing))
        return u

    monkeypatch.setattr(grasp_window.GraspWindowController, "compute", recording)
    return record


@pytest.mark.parametrize("spacing", [1.0, 0.9, 0.8], ids=["2 l", "1.8 l", "1.6 l"])
def test_the_predicted_crossing_speed_is_the_plants(spacing, closing_record):
    # Nominal plant, no noise: the sample before the capture predicts the grasp's speed to
    # 1 mm/s (measured: 0.5, 0.2 and 0.5 mm/s apart), and its deviation is the filter's
    # (it assumes the campaigns' noise): positive, below the squared speed limit.
    _, metrics = _run(target_dx=spacing)
    grasp = _assert_grasp_with_margin(metrics)
    time, gripper_open, crossing = [r for r in closing_record if r[0] < grasp["time_s"]][-1]
    assert not gripper_open and crossing is not None
    speed2, deviation = crossing
    assert abs(np.sqrt(speed2) - grasp["gripper_speed_m_s"]) < 1e-3
    assert 0.0 < deviation < 0.1**2


def test_a_crossing_predicted_too_fast_passes_with_the_hand_open(closing_record):
    # The second crossing of _LONG_2L is predicted above 0.1 m/s with one deviation to
    # spare: the hand stays open, the gripper passes the capture height and falls back, and
    # the third attempt grasps, 1.7 mm from the target at 0.062 m/s (measured; margins
    # 5 mm and 0.028 m/s). With two attempts it closes there, too fast (the test below).
    result, metrics = _run(**_LONG_2L)
    assert metrics["planning"]["attempts"] == [3]
    assert metrics["success"] and metrics["joint_violations"] == 0
    (grasp,) = metrics["grasps"]
    assert grasp["gripper_speed_m_s"] <= 0.09 and grasp["target_distance_m"] <= 0.007
    # The samples before the grasp whose hand was opened by the rule: a crossing predicted,
    # too fast by its own measure, inside the closing phase of the second attempt.
    opened = [
        (t, c) for t, gripper_open, c in closing_record
        if gripper_open and c is not None and t < grasp["time_s"]
        and c[0] + c[1] > 0.1**2
    ]
    assert opened
    # The gripper rose through the capture height (1 mm below the line) while the hand was
    # open there, and nothing was grasped.
    times = np.round(result.time, 6)
    rose = [
        k for k in range(len(times) - 1)
        if result.y_ee[k] < -1e-3 <= result.y_ee[k + 1] and result.grasp_count[k + 1] == 0
    ]
    opened_times = {round(t, 6) for t, _ in opened}
    assert any(times[k] in opened_times for k in rose)


def test_the_last_attempt_closes_on_any_crossing(closing_record):
    # With two attempts the second is the last: the rule leaves the hand closed through the
    # crossing it lets pass with four (the test above), predicted too fast, and the gripper
    # is captured there as predicted, too fast (0.141 m/s, measured): an impact, which ends
    # the transfer.
    _, metrics = _run(**_LONG_2L, grasp_window={"attempts": 2})
    assert metrics["planning"]["attempts"] == [2]
    (grasp,) = metrics["grasps"]
    assert grasp["gripper_speed_m_s"] > 0.1 and not metrics["success"]
    closed_on_fast = [
        t for t, gripper_open, c in closing_record
        if not gripper_open and c is not None and t < grasp["time_s"]
        and c[0] + c[1] > 0.1**2 and t > 2.0
    ]
    assert closed_on_fast


@pytest.mark.parametrize("spacing", [0.9, 0.8], ids=["1.8 l", "1.6 l"])
@pytest.mark.parametrize(
    "plant",
    [{}, {"m2": 2.2}, {"m1": 0.9}, {"l": 0.51}],
    ids=["nominal", "m2x1.1", "m1x0.9", "lx1.02"],
)
def test_bent_grasps_at_closer_spacings_coast_to_the_line_slowly(spacing, plant):
    # Noise-free plants with model error: the gripper coasts to the line on the free
    # acceleration and grasps with the margins above.
    _, metrics = _run(target_dx=spacing, plant=plant)
    _assert_grasp_with_margin(metrics)


#: Plants of the Monte Carlo's "2 l, length x1-1.05" group (campaigns/grasp_window.toml,
#: samples 94 and 2) with their noise seeds: arms 3.5 % and 0.9 % longer than the model's,
#: so the grasp at 2 l is a slightly bent one.
_LONGER_ARMS = {
    "l x1.035": ({"fv1": 0.01265, "fv2": 0.01265, "fv3": 0.01265, "l": 0.51741, "m1": 0.9959,
                  "m2": 2.1528, "m3": 1.0006}, 1243681553),
    "l x1.009": ({"fv1": 0.00721, "fv2": 0.00721, "fv3": 0.00721, "l": 0.50456, "m1": 0.9146,
                  "m2": 1.8522, "m3": 1.0938}, 1098444169),
}


@pytest.mark.parametrize("case", list(_LONGER_ARMS))
def test_longer_arms_at_2l_grasp_near_the_target_under_noise(case):
    # With arms longer than the model's, an early and noisy estimate could re-plan the swing
    # past the stretched pose to a grasp on the other side of the line, too fast or 1-3 cm
    # off target; the trust region and the damping of the online step keep the plan near
    # the offline swing (grasps at ~0.05 m/s, 2-6 mm from the target: the margins above).
    plant, seed = _LONGER_ARMS[case]
    _, metrics = _run(target_dx=1.0, plant=plant, noise_std=1e-3, noise_rate_std=1e-2,
                      seed=seed)
    _assert_grasp_with_margin(metrics)


@pytest.mark.parametrize("spacing", [0.9, 0.8])
def test_without_the_free_acceleration_a_bent_grasp_is_fast(spacing):
    # The approach reference without the acceleration no torque can change (trust -> 0 by a
    # huge capture_speed): the plan asks for a hover the robot cannot do, and the gripper
    # crosses at > 0.3 m/s.
    _, metrics = _run(target_dx=spacing, grasp_window={"capture_speed": 1e3})
    assert not metrics["success"]
    assert metrics["grasps"][0]["gripper_speed_m_s"] > 0.3


@pytest.mark.parametrize(
    ("spacing", "plant"),
    [(0.9, {}), (0.9, {"l": 0.51}), (0.8, {"m2": 2.2}), (0.8, {"fv1": 0.0, "fv2": 0.0,
                                                              "fv3": 0.0})],
    ids=["1.8 l nominal", "1.8 l lx1.02", "1.6 l m2x1.1", "1.6 l friction x0"],
)
def test_five_bent_transfers_in_a_row(spacing, plant):
    # Noise-free: the first swing aims low and misses, the second attempt grasps in the
    # state the offline plan grasps in, and each later swing starts from the grasp before
    # it (the arms' roles swapped, the pivot at the capture height); every grasp with the
    # margins above.
    _, metrics = _run(target_dx=spacing, plant=plant, cycles=5, stop_time=14.0)
    assert metrics["planning"]["attempts"] == [2, 1, 1, 1, 1]
    assert metrics["success"], metrics["grasps"]
    assert len(metrics["grasps"]) == 5
    for grasp in metrics["grasps"]:
        assert grasp["gripper_speed_m_s"] <= SPEED_LIMIT_M_S
        assert grasp["target_distance_m"] <= DISTANCE_LIMIT_M
    assert metrics["joint_violations"] == 0 and metrics["torque_violations"] == 0


def test_arms_shorter_than_the_model_grasp_off_target():
    # Geometry: 5 % shorter arms cannot reach a target 2 l (nominal) away; the estimate of
    # l tells the controller, which plans the stretched pose nearest and closes ~5 cm short.
    _, metrics = _run(plant={"l": 0.475})
    (grasp,) = metrics["grasps"]
    assert not metrics["success"]
    assert 0.03 < grasp["target_distance_m"] < 0.07


def test_settings_and_scope_errors_name_the_key():
    with pytest.raises(ConfigError, match="approach_speed"):
        resolve_config({"grasp_window": {"approach_speed": 0.0}}, preset="grasp_window")
    with pytest.raises(ConfigError, match="estimator_window"):
        resolve_config({"grasp_window": {"estimator_window": 0}}, preset="grasp_window")
    with pytest.raises(ConfigError, match="swing_duration"):
        GraspWindowSettings(swing_duration=0.1).validate()
    with pytest.raises(ConfigError, match="target_dx"):
        resolve_config({"target_dx": 1.2}, preset="grasp_window").build_controller()
    with pytest.raises(ConfigError, match="estimator"):
        resolve_config({"grasp_window": {"estimator": "magic"}}, preset="grasp_window")
    for key, value in (("closing_speed", 0.0), ("closing_lookahead", 0),
                       ("retry_joint_margin", -0.1)):
        with pytest.raises(ConfigError, match=key):
            GraspWindowSettings(**{key: value}).validate()


@pytest.mark.parametrize(
    "plant, noise",
    [({"fv1": 0.03, "fv2": 0.03, "fv3": 0.03, "m2": 1.85}, {}),
     ({"fv1": 0.0, "fv2": 0.02, "fv3": 0.005, "m1": 1.08}, {"noise_std": 1e-3,
                                                              "noise_rate_std": 1e-2})],
    ids=["noise-free", "noisy"],
)
def test_the_estimate_of_the_plant_converges_to_the_true_parameters(plant, noise):
    _, metrics = _run(plant=plant, **noise)
    _assert_grasp_with_margin(metrics)
    estimate = metrics["planning"]["estimate"]
    assert estimate["updates"] >= 8  # a window of 10 samples closes every 0.1 s
    truth = {**model.RobotParameters().as_dict(), **plant}
    noisy = bool(noise)
    for name in ("m1", "m2", "m3", "l"):
        error = abs(estimate["parameters"][name] - truth[name]) / truth[name]
        assert error < (0.03 if noisy else 0.005), (name, estimate["parameters"][name])
    for name in ("fv1", "fv2", "fv3"):
        error = abs(estimate["parameters"][name] - truth[name])
        assert error < (0.01 if noisy else 0.002), (name, estimate["parameters"][name])
        # The posterior is narrower than the prior (std 0.01 N m s/rad).
        assert estimate["std"][name] < 0.01


def test_without_the_estimate_three_times_the_friction_is_missed():
    # The same plant with the estimator off closes early and fast: the estimate is what
    # makes friction x3 grasp.
    plant = {"fv1": 0.03, "fv2": 0.03, "fv3": 0.03}
    _, learned = _run(plant=plant)
    _assert_grasp_with_margin(learned)
    _, fixed = _run(plant=plant, grasp_window={"estimate_parameters": False})
    assert not fixed["success"]
    assert fixed["grasps"][0]["gripper_speed_m_s"] > 0.1


_BLAS_PROBE = """
import json, threadpoolctl
from brachiation_cosim.config import resolve_config
from brachiation_cosim.run import execute
plant = {"m2": 2.2, "fv1": 0.03, "fv2": 0.03, "fv3": 0.03}
_, m = execute(resolve_config({"plant": plant, "noise_std": 1e-3, "noise_rate_std": 1e-2,
                               "seed": 2}, preset="grasp_window"))
kernels = [d.get("architecture") for d in threadpoolctl.threadpool_info()]
print(json.dumps({"success": m["success"], "speed": m["grasps"][0]["gripper_speed_m_s"],
                  "kernels": kernels}))
"""


def test_the_blas_kernel_choice_changes_no_outcome(fmu_path):
    # OpenBLAS picks its kernels by processor type; a generic old one (Prescott) and the
    # machine's own must give the same success and nearly the same grasp speed.
    import json
    import os
    import subprocess
    import sys

    outcomes = []
    for coretype in (None, "Prescott"):
        env = {**os.environ, "BRACHIATION_FMU": str(fmu_path)}
        env.pop("OPENBLAS_CORETYPE", None)
        if coretype:
            env["OPENBLAS_CORETYPE"] = coretype
        done = subprocess.run([sys.executable, "-c", _BLAS_PROBE], env=env, capture_output=True,
                              text=True, timeout=300, check=True)
        outcomes.append(json.loads(done.stdout.strip().splitlines()[-1]))
    assert outcomes[0]["kernels"] != outcomes[1]["kernels"]  # the kernel really changed
    assert all(o["success"] for o in outcomes)
    assert abs(outcomes[0]["speed"] - outcomes[1]["speed"]) < 1e-3
    assert max(o["speed"] for o in outcomes) <= SPEED_LIMIT_M_S


def test_power_weight_lowers_the_energy_and_the_joint_guard_keeps_the_bound():
    _, plain = _run()
    _, weighted = _run(grasp_window={"power_weight": 1e-2, "joint_margin": 0.002})
    _assert_grasp_with_margin(weighted)  # joint_violations == 0 included
    # Measured 3.96 J and 3.19 J: the power weight saves ~0.8 J of the motor's work.
    assert weighted["energy_input_J"] < plain["energy_input_J"] - 0.5


def test_after_its_grasp_the_controller_only_damps_the_body(closing_record):
    # grip on but no stop at the grasp: the run goes on after the transfer it planned.
    result, metrics = _run(cycles=0, grip=True, stop_time=1.4)
    assert len(result.grasps) >= 1
    assert "grasped" in metrics["planning"]["stopped_reason"]
    after = result.time > result.grasps[0].time_s + 0.02
    np.testing.assert_allclose(result.u[after], -2.0 * result.measured_state[after, 4], atol=1e-12)
    # With nothing left to grasp the hand stays open: one grasp only.
    assert all(gripper_open for t, gripper_open, _ in closing_record
               if t > result.grasps[0].time_s + 0.02)
    assert len(result.grasps) == 1


def test_without_the_pull_to_the_planned_grasp_a_later_transfer_spins_off():
    # The case above with arms 2 % longer, its second attempt free to grasp in any state:
    # the next transfers start where their offline plans were not made for, and the third
    # one spins off (the joints beyond +-pi).
    _, metrics = _run(target_dx=0.9, plant={"l": 0.51}, cycles=5, stop_time=14.0,
                      grasp_window={"retry_grasp_weight": 0.0})
    assert not metrics["success"]
    assert len(metrics["grasps"]) <= 3 and metrics["joint_violations"] > 0


def test_a_new_attempt_keeps_its_joints_clear_of_the_bounds():
    # A random plant of the five-transfer Monte Carlo at 1.8 l, with the campaign's noise:
    # the first two attempts miss, and the third swing back turns the holding arm towards
    # -pi. Planned within pi - retry_joint_margin (0.05 rad) it stays 0.0498 rad inside
    # (measured; margin 0.03 rad asserted); planned up to pi itself it went 1.6e-4 rad
    # beyond in one sample, a failure by the plant's rounding of the estimate's error.
    plant = {"fv1": 0.02485, "fv2": 0.02485, "fv3": 0.02485, "l": 0.475256, "m1": 1.098155,
             "m2": 1.860877, "m3": 1.029165}
    _, metrics = _run(target_dx=0.9, plant=plant, noise_std=1e-3, noise_rate_std=1e-2,
                      seed=2200582)
    assert metrics["planning"]["attempts"][0] >= 2
    assert metrics["success"] and metrics["joint_violations"] == 0
    assert metrics["max_abs_theta_rad"] < np.pi - 0.03


def test_a_new_attempt_starts_from_the_cheapest_guess_that_swings_back():
    from brachiation_cosim.controllers.grasp_window import GraspWindowController, _swings_back
    from brachiation_cosim.controllers.grasp_window_problem import _SwingProblem

    params = model.RobotParameters()
    controller = GraspWindowController(
        params, target_dx=0.9, start_state=model.rungs_start_state(0.9, params), transfers=2
    )
    plan = controller._plans[1]  # the second transfer starts from a moving robot
    problem = _SwingProblem(controller.settings, plan["params"], 0.9, controller._pivot(1))
    end = problem.rollout(plan["start"], plan["torques"])[:, -1]
    rng = np.random.default_rng(0)
    chose_a_later_guess = False
    for _ in range(12):
        state = end + np.r_[0.0, 0.0, 0.0, rng.normal(0.0, 1.0, 3)]
        costs = {}
        for kind in controller.settings.retry_guesses:
            guess, back = controller._retry_guess(
                kind, state, plan["torques"], plan["torques"], 5, problem.params
            )
            if _swings_back(problem, problem.rollout(state, guess), back):
                costs[kind] = (problem.cost(state, guess), guess)
        chosen = controller._swing_back(problem, state, plan["torques"], plan["torques"], 5)
        if not costs:
            assert chosen is None
            continue
        best = min(costs, key=lambda kind: costs[kind][0])
        np.testing.assert_array_equal(chosen[0], costs[best][1])
        assert chosen[2] == best
        chose_a_later_guess |= best != controller.settings.retry_guesses[0] and len(costs) > 1
    # Not simply the first guess that swings back: here the passive one was cheaper.
    assert chose_a_later_guess



def test_a_filtered_gripper_already_above_the_capture_height_crosses_now():
    # The filter's height is off by ~0.3 mm: it can have the gripper above the capture
    # height while the plant's, not captured, is still below. Rising, that is a crossing
    # now, at the speed the climb from there implies; the rule used to see none and close
    # (measured: impacts at 0.13-0.36 m/s in the five-transfer Monte Carlo).
    from brachiation_cosim.controllers.base import Measurement
    from brachiation_cosim.controllers.grasp_window import GraspWindowController
    from brachiation_cosim.controllers.grasp_window_problem import _SwingProblem

    params = model.RobotParameters()
    start = model.rungs_start_state(0.9, params)
    controller = GraspWindowController(params, target_dx=0.9, start_state=start)
    controller.reset(Measurement(time=0.0, state=start, pivot_x=0.0, grasp_count=0,
                                 support_arm=1))
    plan = controller._plans[0]
    problem = _SwingProblem(controller.settings, params, 0.9)
    states = problem.rollout(start, plan["torques"])
    grasp = plan["grasp_sample"]
    heights = model.gripper_position(states[:3], params)[1] - problem.capture_height
    assert heights[grasp - 1] < 0.0 <= heights[grasp]
    crossings = {}
    for sample in (grasp - 1, grasp):
        controller._estimator.mean[:6] = states[:, sample]
        controller._torques = plan["torques"][sample:].copy()
        u = float(plan["torques"][sample])
        crossings[sample] = controller.predicted_crossing(u, u)
    below, above = crossings[grasp - 1], crossings[grasp]
    assert below is not None and above is not None
    # Both near the planned approach speed (0.05 m/s), the one from above a little faster
    # (extrapolated back to the capture height).
    assert abs(np.sqrt(below[0]) - 0.05) < 0.02
    assert np.sqrt(above[0]) >= np.sqrt(below[0]) - 1e-3
    # Falling after the apex, there is no crossing ahead.
    apex = grasp + int(np.argmax(heights[grasp:]))
    controller._estimator.mean[:6] = states[:, apex + 3]
    controller._torques = plan["torques"][min(apex + 3, plan["torques"].size - 1):].copy()
    assert controller.predicted_crossing(0.0, 0.0) is None


#: A random plant of the five-transfer Monte Carlo at 1.8 l (campaigns/closing.toml's plants,
#: seed 307853670, the campaign's noise): its second transfer grasps on a second attempt.
_HANDOVER_PLANT = {"fv1": 0.0046986861400027, "fv2": 0.0046986861400027,
                   "fv3": 0.0046986861400027, "l": 0.522785830447617, "m1": 1.0973209636427752,
                   "m2": 1.8848194862771623, "m3": 1.075841759643014}


@pytest.mark.parametrize("handover", [True, False], ids=["pulled", "free"])
def test_each_grasp_hands_the_robot_over_to_the_next_plan(handover):
    # Left free, a transfer's first attempt grasps in whatever body state it arrives in:
    # here the third grasp came with the body at 6 rad/s against the 2.7 rad/s the next
    # plan starts from, and the body joint passed +pi in the fourth swing (3.27 rad,
    # measured). Pulled towards the state its offline plan grasps in (handover_weight), it
    # stays 0.25 rad inside (margin asserted: 0.15 rad), and all four grasps have the
    # margins above (worst 0.073 m/s, 2.7 mm).
    _, metrics = _run(target_dx=0.9, cycles=4, stop_time=26.0, stop_on_failure=True,
                      plant=_HANDOVER_PLANT, noise_std=1e-3, noise_rate_std=1e-2,
                      seed=307853670, grasp_window={"handover_weight": 100.0 if handover else 0.0})
    if handover:
        assert metrics["success"] and len(metrics["grasps"]) == 4
        assert metrics["max_abs_theta_rad"] < np.pi - 0.15
        for grasp in metrics["grasps"]:
            assert grasp["gripper_speed_m_s"] <= SPEED_LIMIT_M_S
            assert grasp["target_distance_m"] <= DISTANCE_LIMIT_M
    else:
        assert not metrics["success"]
        assert metrics["joint_violations"] > 0 and metrics["max_abs_theta_rad"] > np.pi + 0.05


def _height_errors(monkeypatch, restart: bool, seeds: range) -> dict[int, float]:
    """RMS of the joint filter's error in the gripper's height (m) over the last 2 cm of the
    climb to each transfer's first crossing, per transfer (1-based): three noisy transfers
    at 1.8 l, nominal plant, each seed of ``seeds``; ``restart``: after a grasp the filter
    restarts from the measurement instead of predicting through the grasp."""
    from brachiation_cosim import cosim
    from brachiation_cosim.controllers import estimation, grasp_window

    truth = {}
    measure = cosim._Sensor.measure

    def measuring(self, state):
        truth["x"] = np.array(state[:6], dtype=float)
        return measure(self, state)

    def restarting(self, measured, applied_torque):
        estimation._swap_roles(self, 6)
        self.mean[:6] = measured
        self.covariance[:6, :] = 0.0
        self.covariance[:, :6] = 0.0
        self.covariance[:6, :6] = self._measurement
        return self.state

    errors: dict[int, list[float]] = {}
    compute = grasp_window.GraspWindowController.compute

    def recording(self, measurement):
        u = compute(self, measurement)
        params = model.RobotParameters()
        true_height = model.gripper_position(truth["x"][:3], params)[1]
        rising = gripper_outputs(truth["x"][None, :], params)[0][0, 3] > 0.0
        # While the filter runs: once the controller has stopped it is no longer updated.
        active = self.stopped_reason is None and self._attempt == 1
        if active and rising and -0.02 < true_height < -1e-3 * (self._grasps == 0):
            estimated = model.gripper_position(self._estimator.state[:3], params)[1]
            errors.setdefault(measurement.grasp_count + 1, []).append(estimated - true_height)
        return u

    monkeypatch.setattr(cosim._Sensor, "measure", measuring)
    monkeypatch.setattr(grasp_window.GraspWindowController, "compute", recording)
    if restart:
        monkeypatch.setattr(estimation.JointEstimator, "through_grasp", restarting)
    for seed in seeds:
        _run(target_dx=0.9, cycles=3, stop_time=20.0, noise_std=1e-3, noise_rate_std=1e-2,
             seed=seed)
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errors.items()}


def test_through_a_grasp_the_next_swing_starts_with_what_the_filter_knew(monkeypatch):
    # Nominal plant at 1.8 l with the campaigns' noise, three transfers, four seeds. The
    # filter's height error near the later transfers' crossings, predicting through each
    # grasp, against restarting from the first measurement after it (measured, RMS: 0.08
    # and 0.07 mm against 0.17 and 0.12 mm for transfers 2 and 3, ratios 0.48 and 0.60,
    # 0.75 asserted; 0.1 mm of height is a quarter of the window of a slow crossing).
    through = _height_errors(monkeypatch, False, range(4))
    monkeypatch.undo()
    restart = _height_errors(monkeypatch, True, range(4))
    assert through[1] == pytest.approx(restart[1], rel=1e-6)  # the first transfer is the same
    for transfer in (2, 3):
        assert through[transfer] < 0.75 * restart[transfer], (through, restart)


def test_a_linearisation_carries_the_cost_of_a_new_attempts_swing():
    """The line search takes a candidate's cost from its linearisation (the QP kernel's),
    not from a rollout of its own: on a new attempt's problem, with its clearance and its
    pull to a planned grasp, the two agree to rounding; and the damped step from it solves
    the damped QP, the damping counted once per torque of each block move."""
    from brachiation_cosim.controllers.grasp_window_problem import _SwingProblem

    params = model.RobotParameters()
    settings = GraspWindowSettings()
    start = model.rungs_start_state(0.9, params)
    first = _SwingProblem(settings, params, 0.9)
    torques, _ = first.plan(start, np.zeros(settings.swing_samples), 20)
    states = first.rollout(start, torques)
    problem = _SwingProblem(settings, params, 0.9, guard_from_start=True,
                            grasp_state=(5, states[:, -5]))
    guess = torques + np.random.default_rng(3).normal(0.0, 0.5, torques.size)
    point = problem.linearise(start, guess, math.inf, blocked=True)
    assert point.qp.cost == pytest.approx(problem.cost(start, guess), rel=1e-12)
    damped = problem.solve(point, 0.7)
    n = guess.size
    starts = problem._blocking(n)[0]
    sizes = np.diff(np.append(starts, n))
    moves = (damped - guess)[starts]  # each block's torques take its move
    hessian, gradient, lower, upper, _ = point.qp
    residual = (hessian + np.diag(2.0 * 0.7 * sizes)) @ moves + gradient
    free = (moves > lower + 1e-9) & (moves < upper - 1e-9)
    assert free.sum() > 10
    # Stationary where no bound holds, to ProxSuite's tolerance (eps_abs 1e-8).
    assert np.max(np.abs(residual[free])) <= 1e-6 * np.max(np.abs(gradient))
    np.testing.assert_allclose(problem.step(start, guess, 0.7, math.inf, blocked=True),
                               damped, rtol=0.0, atol=1e-9)
