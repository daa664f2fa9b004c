"""Tests of the controllability/linearization analysis (brachiation_cosim.analysis).

Hand-checkable cases first (double integrator, an uncontrollable pair, pendulums), then the
robot against independent computations (exact SymPy ranks, scipy's cont2discrete), then the
trajectory input. The command line and the FMU comparison are in test_analysis_cli.py.
"""

from __future__ import annotations

import math
import re
from fractions import Fraction

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
import sympy as sp

from brachiation_cosim.analysis import linear, study
from brachiation_cosim.analysis.linearizations import central_differences, compare_linearizations
from brachiation_cosim.analysis.trajectory import (
    REQUIRED_COLUMNS,
    free_swing_trajectory,
    load_trajectory,
)
from brachiation_cosim.equations import make_symbols, paper_terms
from brachiation_cosim.errors import ConfigError
from brachiation_cosim.model import (
    HANGING_STATE,
    PAPER_START_STATE,
    RobotParameters,
    gripper_jacobian,
    linearize,
    state_derivative,
)

PARAMS = RobotParameters()
T = 0.01


@pytest.fixture(autouse=True)
def _one_blas_thread():
    """As the analysis itself does (threads.single_threaded): tiny matrices, no threads."""
    from brachiation_cosim.threads import single_threaded

    with single_threaded():
        yield


# --- hand-checkable cases ---------------------------------------------------------------------


def double_integrator():
    return np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])


def test_double_integrator_rank_and_zoh_closed_form():
    f_x, f_u = double_integrator()
    assert linear.controllability(f_x, f_u).rank == 2
    A, B = linear.zero_order_hold(f_x, f_u, 0.1)
    np.testing.assert_allclose(A, [[1.0, 0.1], [0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(B, [[0.1**2 / 2], [0.1]], atol=1e-15)
    # Forward difference loses the T^2/2 position term of B.
    A_fd, B_fd = linear.forward_difference(f_x, f_u, 0.1)
    np.testing.assert_allclose(B_fd, [[0.0], [0.1]])
    assert linear.controllability(A_fd, B_fd).rank == 2


@pytest.mark.parametrize("horizon", [1, 2, 5, 40])
def test_double_integrator_ltv_gramian_closed_form(horizon):
    # W_N = sum_k A^k B B^T A^kT with A^k B = (T^2 (k + 1/2), T):
    # W11 = T^4 (N^3/3 - N/12), W12 = T^3 N^2 / 2, W22 = T^2 N.
    f_x, f_u = double_integrator()
    Ts = 0.05
    A, B = linear.zero_order_hold(f_x, f_u, Ts)
    gramians = linear.ltv_reachability_gramians(
        np.repeat(A[None], horizon, 0), np.repeat(B[None], horizon, 0), horizon
    )
    N = horizon
    expected = np.array(
        [[Ts**4 * (N**3 / 3 - N / 12), Ts**3 * N**2 / 2], [Ts**3 * N**2 / 2, Ts**2 * N]]
    )
    np.testing.assert_allclose(gramians[-1], expected, rtol=1e-12)
    summary = linear.summarize_gramian(gramians[-1])
    assert summary.rank == (1 if N == 1 else 2)


def test_ltv_gramian_matches_explicit_sum_for_random_time_varying_pairs():
    rng = np.random.default_rng(3)
    A_seq = np.eye(4) + 0.1 * rng.standard_normal((7, 4, 4))
    B_seq = rng.standard_normal((7, 4, 1))
    gramians = linear.ltv_reachability_gramians(A_seq, B_seq, 7)
    for N in range(1, 8):
        explicit = np.zeros((4, 4))
        for j in range(N):
            phi = np.eye(4)
            for i in range(j + 1, N):  # Phi(N, j+1) = A(N-1) ... A(j+1)
                phi = A_seq[i] @ phi
            explicit += phi @ B_seq[j] @ B_seq[j].T @ phi.T
        np.testing.assert_allclose(gramians[N - 1], explicit, rtol=1e-12, atol=1e-14)
        # One input: at most N directions in N steps.
        assert linear.summarize_gramian(gramians[N - 1]).rank == min(N, 4)


def test_uncontrollable_pair_rank_and_pbh_names_the_mode():
    A = np.diag([-1.0, 2.0])
    B = np.array([[1.0], [0.0]])
    assert linear.controllability(A, B).rank == 1
    modes = linear.pbh_test(A, B, discrete=False)
    by_eig = {round(m.eigenvalue.real): m for m in modes}
    assert not by_eig[2].controllable and by_eig[2].unstable
    assert by_eig[2].pbh_sigma_min < 1e-15 and by_eig[2].input_cosine < 1e-15
    assert by_eig[-1].controllable and not by_eig[-1].unstable
    assert linear.weakest_mode(modes).eigenvalue == pytest.approx(2.0)
    assert not linear.is_stabilizable(modes)
    failed = linear.dlqr_design(*linear.zero_order_hold(A, B, 0.1))
    assert failed.gain is None and not failed.stable and failed.message
    # The same structure with the uncontrollable mode stable: stabilizable, rank still 1.
    stable_modes = linear.pbh_test(np.diag([-1.0, -2.0]), B, discrete=False)
    assert linear.is_stabilizable(stable_modes)


def test_weakly_controllable_mode_is_named_by_pbh():
    eps = 1e-6
    A = np.diag([-1.0, -3.0])
    B = np.array([[1.0], [eps]])
    weakest = linear.weakest_mode(linear.pbh_test(A, B, discrete=False))
    assert weakest.eigenvalue == pytest.approx(-3.0)
    assert weakest.controllable  # eps is far above the sqrt(eps_machine) threshold
    assert weakest.input_cosine == pytest.approx(eps, rel=1e-6)


@pytest.mark.parametrize("g_over_l", [9.81, 19.62])
def test_pendulum_eigenvalues_gramian_and_lqr(g_over_l):
    w = math.sqrt(g_over_l)
    hanging = np.array([[0.0, 1.0], [-g_over_l, 0.0]])
    upright = np.array([[0.0, 1.0], [g_over_l, 0.0]])
    B = np.array([[0.0], [1.0]])
    eig_h = sorted(m.eigenvalue.imag for m in linear.pbh_test(hanging, B, discrete=False))
    eig_u = sorted(m.eigenvalue.real for m in linear.pbh_test(upright, B, discrete=False))
    np.testing.assert_allclose(eig_h, [-w, w], rtol=1e-12)
    np.testing.assert_allclose(eig_u, [-w, w], rtol=1e-12)
    wn, _, _ = control.damp(control.ss(hanging, B, np.eye(2), 0), doprint=False)
    np.testing.assert_allclose(wn, w, rtol=1e-12)
    # Upright: unstable, no infinite-horizon Gramian, but LQR stabilizes it.
    assert linear.continuous_gramian(upright, B)[0] is None
    lqr = linear.dlqr_design(*linear.zero_order_hold(upright, B, 0.01))
    assert lqr.stable and lqr.spectral_radius < 1
    # Damped hanging pendulum: W = diag(1/(4 zeta w^3), 1/(4 zeta w)).
    zeta = 0.1
    damped = np.array([[0.0, 1.0], [-(w**2), -2 * zeta * w]])
    gramian, method = linear.continuous_gramian(damped, B)
    np.testing.assert_allclose(
        gramian, np.diag([1 / (4 * zeta * w**3), 1 / (4 * zeta * w)]), rtol=1e-10, atol=1e-14
    )
    assert method in ("control.gram", "scipy.linalg.solve_continuous_lyapunov")


def test_rank_tolerance_and_scaling():
    assert linear.rank_tolerance([2.0, 1.0], (6, 6)) == pytest.approx(2.0 * 6 * np.finfo(float).eps)
    A = np.diag([1.0, 2.0, 3.0])
    x_scale = np.array([1.0, 10.0, 0.1])
    A_s, B_s = linear.scale_pair(A, np.ones((3, 1)), x_scale, 2.0)
    # x_s = S^-1 x: A_s = S^-1 A S keeps the diagonal, B_s = S^-1 B u_scale.
    np.testing.assert_allclose(A_s, A)
    np.testing.assert_allclose(B_s[:, 0], 2.0 / x_scale)


def test_zonotope_extent_of_known_shapes():
    far, thin = linear.zonotope_extent(np.eye(2))  # the square [-1, 1]^2
    assert far == pytest.approx(math.sqrt(2), rel=1e-5)
    assert thin == pytest.approx(1.0)
    far, thin = linear.zonotope_extent(np.array([[3.0, -1.5], [4.0, -2.0]]))  # a segment
    assert far == pytest.approx(7.5, rel=1e-5)
    assert thin == pytest.approx(0.0, abs=1e-12)


# --- the robot: discretizations and linearizations --------------------------------------------


@pytest.mark.parametrize("sample_time", [1e-3, 0.01, 0.05])
def test_zoh_matches_scipy_cont2discrete_on_the_robot(sample_time):
    traj = free_swing_trajectory(stop_time=1.0)
    for x in (HANGING_STATE, PAPER_START_STATE, traj.states[37], traj.states[80]):
        _, f_x, f_u = linearize(x, 0.3, PARAMS)
        A, B = linear.zero_order_hold(f_x, f_u, sample_time)
        A_ref, B_ref, *_ = scipy.signal.cont2discrete(
            (f_x, f_u, np.eye(6), np.zeros((6, 1))), sample_time, method="zoh"
        )
        np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(B, B_ref, rtol=1e-12, atol=1e-16)


def test_forward_difference_error_is_second_order_in_T():
    traj = free_swing_trajectory(stop_time=1.0)
    _, f_x, f_u = linearize(traj.states[::10].T, traj.inputs[::10], PARAMS)
    result = study.discretization_study(f_x, f_u)
    assert 1.9 < result["slopes"]["A_error"] < 2.1
    assert 1.9 < result["slopes"]["B_error"] < 2.1
    assert 0.9 < result["slopes"]["A_relative_error"] < 1.1


def test_analytic_jacobian_agrees_with_python_central_differences():
    traj = free_swing_trajectory(stop_time=1.0)
    comparison = compare_linearizations(traj, PARAMS, fmu_path=None, max_samples=30)
    ((value, _),) = comparison.max_disagreement.values()
    assert value < 1e-6
    # And the differencing itself is right on a function with a known Jacobian.
    f_x, f_u = central_differences(lambda x, u: np.array([x[0] * x[1], u**2]), [2.0, 3.0], 0.5)
    np.testing.assert_allclose(f_x, [[3.0, 2.0], [0.0, 0.0]], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(f_u, [[0.0], [1.0]], rtol=1e-9)


# --- the robot: exact ranks at the hanging and start poses ------------------------------------


def _exact_pair(theta_point, params: RobotParameters):
    """f_x, f_u at rest with u = 0, exactly, from the paper's printed terms (g3 corrected).

    An independent route: SymPy on D, H, G of the paper (not the Lagrangian derivation the
    generated code comes from), rational parameters, exact trigonometry at the pose.
    """
    s = make_symbols()
    mass, _coriolis, gravity = paper_terms(s)
    values = {
        s.m1: Fraction(params.m1).limit_denominator(1000),
        s.m2: Fraction(params.m2).limit_denominator(1000),
        s.m3: Fraction(params.m3).limit_denominator(1000),
        s.l: Fraction(params.l).limit_denominator(1000),
        s.g: Fraction(params.g).limit_denominator(1000),
    }
    values = {k: sp.Rational(v.numerator, v.denominator) for k, v in values.items()}
    point = dict(zip(s.theta, theta_point, strict=True))
    fv = (params.fv1, params.fv2, params.fv3)
    friction = sp.diag(*[sp.Rational(Fraction(v).limit_denominator(10000)) for v in fv])
    D = mass.subs(values).subs(point)
    acc = D.LUsolve(-gravity.subs(values).subs(point))  # at rest, u = 0 (H = 0 at omega = 0)
    # d(acc)/dtheta_k = -D^-1 (dG/dtheta_k + dD/dtheta_k acc); d(acc)/domega = -D^-1 F_v
    # (H is quadratic in omega); d(acc)/du = D^-1 P.
    columns = []
    for th in s.theta:
        dG = sp.diff(gravity, th).subs(values).subs(point)
        dD = sp.diff(mass, th).subs(values).subs(point)
        columns.append(-D.LUsolve(dG + dD * acc))
    d_theta = sp.Matrix.hstack(*columns)
    d_omega = -D.LUsolve(friction)
    f_x = sp.Matrix.vstack(
        sp.Matrix.hstack(sp.zeros(3), sp.eye(3)), sp.Matrix.hstack(d_theta, d_omega)
    )
    f_u = sp.Matrix.vstack(sp.zeros(3, 1), D.LUsolve(sp.Matrix([0, 1, 0])))
    return f_x, f_u


def _exact_ctrb_rank(f_x, f_u, sample_time=None):
    if sample_time is not None:  # forward difference with an exact rational T
        f_x = sp.eye(6) + sample_time * f_x
        f_u = sample_time * f_u
    blocks = [f_u]
    for _ in range(5):
        blocks.append(f_x * blocks[-1])
    return sp.Matrix.hstack(*blocks).rank()


@pytest.mark.parametrize(
    ("name", "theta_exact", "state"),
    [
        ("hanging", (-sp.pi / 2, 0, 0), HANGING_STATE),
        ("start", (-sp.pi, 0, 0), PAPER_START_STATE),
    ],
)
def test_ranks_at_hanging_and_start_poses_match_exact_sympy(name, theta_exact, state):
    f_x_exact, f_u_exact = _exact_pair(theta_exact, PARAMS)
    exact_continuous = _exact_ctrb_rank(f_x_exact, f_u_exact)
    exact_discrete = _exact_ctrb_rank(f_x_exact, f_u_exact, sp.Rational(1, 100))
    point = study.analyze_point(name, state, 0.0, PARAMS, T)
    _, f_x, f_u = linearize(state, 0.0, PARAMS)
    A_fd, B_fd = linear.scale_pair(
        *linear.forward_difference(f_x, f_u, T), linear.state_scale(), PARAMS.tau_max
    )
    assert point["continuous_ctrb_rank"] == exact_continuous
    assert point["ctrb_rank"] == exact_continuous  # ZOH keeps the rank at this T
    assert linear.controllability(A_fd, B_fd).rank == exact_discrete
    # The numeric f_x agrees with the exact one (the two derivations are independent).
    np.testing.assert_allclose(f_x, np.array(f_x_exact, dtype=float), rtol=1e-12, atol=1e-12)
    expected = {"hanging": 6, "start": 4}[name]
    assert exact_continuous == expected == exact_discrete


def test_start_pose_uncontrollable_subspace_is_the_passive_momenta():
    result = study.start_pose_study(PARAMS, T)
    assert result["ctrb_rank"] == 4
    assert result["null_space_max_principal_angle_rad"] < 1e-9
    assert not result["stabilizable"]
    assert not result["lqr"]["designed"]
    assert result["weakest_mode"]["eigenvalue"] == pytest.approx([1.0, 0.0])
    # Not an equilibrium: gravity accelerates the joints there.
    assert np.abs(result["acceleration_rad_s2"]).max() > 1.0


# --- the robot: equilibria --------------------------------------------------------------------


def test_equilibria_are_equilibria_and_lqr_stabilizes_them():
    equilibria = linear.static_equilibria(PARAMS)
    assert len(equilibria) == 8
    assert len({tuple(np.round(e.state, 9)) for e in equilibria}) == 8
    family = [
        linear.torque_equilibrium(phi, PARAMS, branch, up)
        for phi in np.linspace(-3.0, 3.0, 7)
        for branch in (-1, 1)
        for up in (False, True)
    ]
    for e in equilibria + family:
        residual = state_derivative(e.state, e.torque, PARAMS)
        assert np.abs(residual).max() < 1e-12, e.name
        assert abs(e.torque) <= PARAMS.m2 * PARAMS.g * PARAMS.l / 2 + 1e-12
    hanging = study.analyze_point("h", HANGING_STATE, 0.0, PARAMS, T)
    assert hanging["unstable_eigenvalues"] == 0
    assert hanging["continuous_gramian"]["eigenvalues"] is not None
    for e in equilibria:
        point = study.analyze_point(e.name, e.state, e.torque, PARAMS, T)
        assert point["ctrb_rank"] == 6 and point["stabilizable"], e.name
        assert point["lqr"]["stable"], e.name
        closed = np.asarray(point["lqr"]["closed_loop_eigenvalues"])
        assert np.abs(closed).max() < 1.0
    upright = study.analyze_point("u", equilibria[-1].state, 0.0, PARAMS, T)
    assert upright["unstable_eigenvalues"] == 3  # every link inverted


def test_two_sample_reach_of_forward_difference_is_a_segment_of_known_length():
    # Eq. 7: only u(k) reaches the angles at k+2, by T^2 D^-1 P u(k).
    traj = free_swing_trajectory(stop_time=0.2)
    _, f_x, f_u = linearize(traj.states.T, traj.inputs, PARAMS)
    A, B = linear.forward_difference(f_x, f_u, T)
    jac = gripper_jacobian(traj.states[5, :3], PARAMS)
    generators = linear.gripper_reach_generators(A[5:], B[5:], jac, 2, PARAMS.tau_max)
    expected = PARAMS.tau_max * T**2 * jac @ f_u[5, 3:, 0]
    np.testing.assert_allclose(generators[:, 0], expected, rtol=1e-12)
    np.testing.assert_allclose(generators[:, 1], 0.0, atol=1e-18)


# --- trajectory input -------------------------------------------------------------------------


def _write_csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(map(str, r)) for r in rows))
    return path


def test_csv_round_trip(tmp_path):
    traj = free_swing_trajectory(stop_time=0.1)
    header = ["time", *REQUIRED_COLUMNS[1:], "x_ee", "y_ee"]
    rows = [
        [t, *x, u, 0.0, 0.0] for t, x, u in zip(traj.time, traj.states, traj.inputs, strict=True)
    ]
    loaded = load_trajectory(_write_csv(tmp_path / "t.csv", header, rows))
    np.testing.assert_allclose(loaded.states, traj.states, rtol=1e-15)
    assert loaded.sample_time == pytest.approx(0.01)


@pytest.mark.parametrize(
    ("header", "rows", "message"),
    [
        (["a", "b"], [[1, 2]] * 4, "missing column(s) time, theta1"),
        (list(REQUIRED_COLUMNS[:-1]), [[0] * 7] * 4, "missing column(s) u"),
        (list(REQUIRED_COLUMNS), [[0, 0, 0, 0, 0, 0, 0, "x"]], "column 'u' data row 1"),
        (list(REQUIRED_COLUMNS), [[0.0] * 8, [0.01] + [0] * 7], "at least 3"),
        (
            list(REQUIRED_COLUMNS),
            [[t] + [0] * 7 for t in (0.0, 0.01, 0.03, 0.04)],
            "not uniformly sampled",
        ),
        (
            list(REQUIRED_COLUMNS),
            [[t] + [0] * 7 for t in (0.0, 0.01, 0.01, 0.02)],
            "not strictly increasing",
        ),
        (list(REQUIRED_COLUMNS), [[0, "nan", 0, 0, 0, 0, 0, 0]] * 3, "not finite"),
    ],
)
def test_malformed_csv_is_a_config_error_naming_the_culprit(tmp_path, header, rows, message):
    path = _write_csv(tmp_path / "bad.csv", header, rows)
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_trajectory(path)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(ConfigError, match="no such trajectory file"):
        load_trajectory(tmp_path / "nope.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ConfigError, match="empty file"):
        load_trajectory(tmp_path / "empty.csv")


def test_held_body_family_loses_controllability_where_the_input_coupling_changes_sign():
    # Independent of the PBH singular value: for the real unstable mode of the inverted arm 3
    # the coupling w^T B (left eigenvector, fixed sign convention) must change sign across the
    # body angle the study reports, so it is exactly zero in between.
    family = study.equilibrium_family_study(PARAMS, T, n_angles=73)
    lost = [
        m
        for m in family["branches"]["arm 1 above, arm 3 up"]["local_minima"]
        if not m["controllable"]
    ]
    assert lost and all(m["unstable"] for m in lost)

    def coupling(phi, target):
        e = linear.torque_equilibrium(phi, PARAMS, 1, True)
        _, f_x, f_u = linearize(e.state, e.torque, PARAMS)
        eigenvalues, left = scipy.linalg.eig(f_x, left=True, right=False)
        index = int(np.argmin(np.abs(eigenvalues - target)))
        w = left[:, index].real
        w = w * np.sign(w[5])  # fix the arbitrary sign on the omega3 component
        return float(w @ f_u[:, 0])

    for m in lost:
        s_mode = m["continuous_eigenvalue"].real
        delta = 1e-3  # rad
        before = coupling(m["body_angle_rad"] - delta, s_mode)
        after = coupling(m["body_angle_rad"] + delta, s_mode)
        assert before * after < 0
        # There the pair is not stabilizable; a grid step away it is.
        point = study.analyze_point("p", m["state"], m["torque_Nm"], PARAMS, T)
        assert point["residual_acceleration"] < 1e-12  # an equilibrium with its torque
        assert not point["stabilizable"]
        near = linear.torque_equilibrium(m["body_angle_rad"] + 0.05, PARAMS, 1, True)
        assert study.analyze_point("q", near.state, near.torque, PARAMS, T)["stabilizable"]
