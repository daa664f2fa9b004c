"""The physics of a slow grasp (model.free_gripper_acceleration) and the capture limits."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from brachiation_cosim import model
from brachiation_cosim.analysis import capture_limits as cl
from brachiation_cosim.model import RobotParameters


def _gripper_acceleration(x, u, params):
    """d/dt of the gripper velocity from the full model: J_dot omega + J theta_dd."""
    h = 1e-7
    xdot = model.state_derivative(x, u, params)
    v0 = model.gripper_velocity(x, params)
    v1 = model.gripper_velocity(x + h * xdot, params)
    return (v1 - v0) / h


@pytest.mark.parametrize("spacing", [0.998, 0.9, 0.8, 0.6])
def test_no_torque_body_state_or_mass_moves_the_free_acceleration(spacing):
    # Arms at rest: whatever the torque, the body's angle and rate, the masses and the
    # friction, the gripper's acceleration across the torque's direction is the free one.
    rng = np.random.default_rng(7)
    for below in (True, False):
        for _ in range(4):
            params = RobotParameters(
                m1=rng.uniform(0.5, 2), m2=rng.uniform(1, 4), m3=rng.uniform(0.5, 2),
                fv1=rng.uniform(0, 0.1), fv2=rng.uniform(0, 0.1), fv3=rng.uniform(0, 0.1),
            )
            theta1, theta3 = model.arm_pose((spacing, -1e-3), params, below)
            direction, free = model.free_gripper_acceleration(theta1, theta3, params)
            for _ in range(3):
                x = np.array([theta1, rng.uniform(-3, 3), theta3, 0, rng.uniform(-8, 8), 0])
                a = _gripper_acceleration(x, rng.uniform(-30, 30), params)
                across = a - (a @ direction) * direction
                np.testing.assert_allclose(across, free, atol=2e-5)


def test_the_arm_pose_puts_the_gripper_there_on_either_side():
    params = RobotParameters()
    for point in [(0.9, -1e-3), (0.6, 0.2), (-0.7, -0.3)]:
        for below in (True, False):
            theta1, theta3 = model.arm_pose(point, params, below)
            np.testing.assert_allclose(
                model.gripper_position([theta1, 0.0, theta3], params), point, atol=1e-12
            )
            shoulder = model.link_endpoints([theta1, 0.0, theta3], params)["shoulder"]
            cross = point[0] * shoulder[1] - point[1] * shoulder[0]
            assert (cross < 0) == below
    with pytest.raises(ValueError, match="reach"):
        model.arm_pose((1.2, 0.0), params)
    # nearest: beyond the reach, the stretched pose towards the point.
    theta1, theta3 = model.arm_pose((1.2, -0.1), params, nearest=True)
    assert theta3 == 0.0 and theta1 == pytest.approx(np.arctan2(-0.1, 1.2))


def test_the_apex_window_at_each_spacing():
    params = RobotParameters()
    stretched = cl.capture_window(1.0, params)
    assert math.isinf(stretched.apex_window_m)  # the motor holds the height at 2 l
    for spacing, down in [(0.9, 12.29), (0.8, 10.25)]:
        window = cl.capture_window(spacing, params)
        assert window.downward_m_s2 == pytest.approx(down, abs=0.01)
        assert window.apex_window_m == pytest.approx(0.1**2 / (2 * down), rel=1e-3)
        # Independent of the masses: the free arm's own gravity sets it.
        heavy = cl.capture_window(spacing, params.with_values(m2=3.0, m3=1.5))
        assert heavy.free_acceleration == pytest.approx(window.free_acceleration, abs=1e-12)
    with pytest.raises(ValueError, match="spacing"):
        cl.capture_window(1.2, params)


def test_the_height_bound_follows_the_noise_and_never_exceeds_the_prior():
    params = RobotParameters()
    start = model.rungs_start_state(0.9, params)
    torques = np.zeros(60)
    sens, grad, prior = cl.height_information(start, torques, params, 0.01)
    assert np.all(sens[0] == 0.0)  # the start is known
    prior_only = math.sqrt(grad @ (prior**2 * grad))
    coarse = cl.height_std_bound(sens, grad, prior, 1e-3, 1e-2)
    fine = cl.height_std_bound(sens, grad, prior, 1e-4, 1e-3)
    assert fine < coarse < prior_only
    # Far from the prior the measurements dominate: ten times less noise, ~ten times less.
    assert 8.0 < coarse / fine < 10.5
    with pytest.raises(ValueError, match="noise"):
        cl.height_std_bound(sens, grad, prior, 0.0, 1e-2)


def test_the_success_bound_is_a_centred_gaussian_window():
    assert cl.success_bound(2 * 1.959964, 1.0) == pytest.approx(0.95, abs=1e-6)
    assert cl.success_bound(math.inf, 1.0) == 1.0
    assert cl.success_bound(1e-3, 1e-3) < cl.success_bound(1e-3, 1e-4)


def test_limits_command_writes_its_table_and_refuses_bad_noise(tmp_path):
    out = tmp_path / "limits"
    done = subprocess.run(
        [sys.executable, "-m", "brachiation_cosim.cli", "limits", "--spacing", "0.9",
         "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert (out / "success_bound.png").stat().st_size > 1000
    import json

    (row,) = json.loads((out / "limits.json").read_text())
    assert row["apex_window_m"] == pytest.approx(4.07e-4, rel=0.01)
    # The bound at the campaigns' noise (1e-3 rad, 1e-2 rad/s) is far below 95 %, and lower
    # still from the measurements up to 5, 10, 20 samples before the grasp.
    assert 0.5 < row["success_bound"] < 0.9
    earlier = [e["success_bound"] for e in row["measured_until"]]
    assert earlier == sorted(earlier, reverse=True) and earlier[0] < row["success_bound"]
    bad = subprocess.run(
        [sys.executable, "-m", "brachiation_cosim.cli", "limits", "--noise", "-1",
         "--out", str(out)],
        capture_output=True, text=True, timeout=60,
    )
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "--noise" in bad.stderr
