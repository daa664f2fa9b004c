"""The grasp window's per-sample problem solved by IPOPT (controllers/grasp_window_nmpc.py),
and the ``compare`` tasks that run it beside the grasp window.

The NLP is checked against the problem it claims to solve: its objective against
``_SwingProblem.cost`` on arbitrary torques (every cost term active somewhere), its solution
against one Gauss-Newton step from the same state and plan (no worse, and both inside the
torque bound and the trust region), and the ``robust`` task end to end on a short run.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from brachiation_cosim import model
from brachiation_cosim.controllers.grasp_window import _SwingProblem
from brachiation_cosim.controllers.grasp_window_nmpc import (
    GraspWindowNMPC,
    GraspWindowNMPCSettings,
    _nlp,
    _structure,
    gauss_newton_problem,
    nlp_parameters,
    nlp_point,
)
from brachiation_cosim.errors import ConfigError

#: The sample of the nominal swing the short case starts from, and its model error.
START_SAMPLE = 70
MODEL_ERROR = {"m2": 2.2, "fv2": 0.03}


@pytest.fixture(scope="module")
def controller() -> GraspWindowNMPC:
    """A controller at 2 l whose NLPs are built when first needed."""
    return GraspWindowNMPC(prebuild_samples=0)


def _case(controller: GraspWindowNMPC) -> tuple[np.ndarray, np.ndarray]:
    """The state START_SAMPLE samples into the offline swing and the plan's remaining
    torques (20): a short horizon whose segment, guard and trust region all matter."""
    plan = controller.offline_torques
    states = controller._problem.rollout(controller.start_state, plan)
    return states[:, START_SAMPLE].copy(), plan[START_SAMPLE:].copy()


def _problems(controller: GraspWindowNMPC, params: model.RobotParameters):
    """The controller's (IPOPT) problem and a plain copy of it (the Gauss-Newton step), both
    with ``params``."""
    nlp = controller._problem
    nlp.params = params
    nlp._multipliers = None
    plain = gauss_newton_problem(nlp)
    assert type(plain) is _SwingProblem and plain.capture_height == nlp.capture_height
    return nlp, plain


@pytest.mark.parametrize("n", [40, 37], ids=["40 of 40 stages", "37 of 40 stages"])
@pytest.mark.parametrize("retry", [False, True], ids=["first swing", "new attempt"])
def test_the_nlp_objective_is_the_problem_s_cost(retry: bool, n: int) -> None:
    # power_weight > 0 weights u^2 by the body's rate; a new attempt's swing has the guard
    # from stage 1, the clearance and the pull to a planned grasp state 5 stages before its
    # end. Torques of +-8 N m drive the gripper above the guard and the joints beyond +-pi,
    # so every term of the cost is active somewhere. A horizon of 37 torques solved on the
    # NLP of 40 stages, its last three padded (as a new attempt's long swings are, beyond
    # EXACT_HORIZONS), must give the same cost: the padding adds nothing.
    settings = GraspWindowNMPCSettings(power_weight=1e-2, joint_margin=0.3)
    params = model.RobotParameters()
    grasp_state = (5, np.array([0.05, -0.5, -0.1, -0.5, 9.0, 1.0])) if retry else None
    problem = _SwingProblem(settings, params, 1.0, guard_from_start=retry,
                            grasp_state=grasp_state)
    structure = _structure(40, False, settings)
    nlp = _nlp(structure)
    rng = np.random.default_rng(4)
    x0 = np.array([-3.1, 0.3, 0.05, -2.5, 0.0, 0.0])  # the gripper just below the line
    for _ in range(4):
        ubar = rng.uniform(-8.0, 8.0, n)
        torques = ubar + rng.uniform(-0.5, 0.5, n)
        states = problem.rollout(x0, torques)
        first = max(n - settings.approach_samples, 1)
        guard = problem._guard_start(first)
        heights = model.gripper_position(states[:3, guard:first], params)[1]
        assert np.any(heights > problem.guard_height)
        if retry:
            assert np.any(problem._clearance_excess(states, problem._clearance_stages(first)))
            assert problem._grasp_stage(n) == n - 5
        assert np.any(problem._joint_excess(states[:3, 1:]) > 0.0)
        p = nlp_parameters(problem, x0, ubar, problem.rollout(x0, ubar), structure.stages)
        w = nlp_point(structure, states, torques - ubar)
        value = float(nlp.objective(w, p))
        assert value == pytest.approx(problem.cost(x0, torques), rel=1e-10)


def test_long_horizons_share_padded_nlps_and_short_ones_have_their_own() -> None:
    from brachiation_cosim.controllers.grasp_window_nmpc import (
        EXACT_HORIZONS,
        NLP_STAGE_BUCKET,
        padded_stages,
    )

    assert [padded_stages(n) for n in (1, 2, 37, EXACT_HORIZONS)] == [1, 2, 37, EXACT_HORIZONS]
    longer = range(EXACT_HORIZONS + 1, 161)
    assert all(n <= padded_stages(n) < n + NLP_STAGE_BUCKET for n in longer)
    assert sorted({padded_stages(n) for n in longer}) == list(range(100, 161, 10))


def test_the_converged_solve_is_no_worse_than_one_gauss_newton_step(controller) -> None:
    x0, ubar = _case(controller)
    params = controller.params.with_values(**MODEL_ERROR)
    nlp, plain = _problems(controller, params)
    s = controller.settings
    converged = nlp.step(x0, ubar, s.damping, s.trust_region, blocked=True)
    solution = controller.last_solution
    one_step = plain.step(x0, ubar, s.damping, s.trust_region, blocked=True)
    assert solution is not None and solution.solved and solution.iterations >= 1
    before = plain.cost(x0, ubar)
    gauss_newton = plain.cost(x0, one_step)
    ipopt = plain.cost(x0, converged)
    # The model error leaves the plan far off: the step lowers its cost a lot, IPOPT a
    # little more, and its objective is the problem's cost at its answer.
    assert gauss_newton < 0.8 * before
    assert ipopt <= gauss_newton * (1.0 + 1e-9)
    assert solution.objective == pytest.approx(ipopt, rel=1e-8)
    for torques in (converged, one_step):
        assert np.max(np.abs(torques)) <= params.tau_max
        change = np.abs(torques - ubar)
        assert np.max(change) <= s.trust_region + 1e-8
        # the trust region is what holds both back here
        assert np.max(change) >= s.trust_region - 1e-6
        # the input blocking: beyond the free samples, each block of torques moves as one
        block = slice(s.free_samples, s.free_samples + s.block_samples)
        assert np.ptp(torques[block] - ubar[block]) <= 1e-9


def test_both_keep_the_torque_bound_where_it_binds(controller) -> None:
    x0, ubar = _case(controller)
    # A motor of 1 N m: the swing's remaining torques (up to 5 N m) no longer fit, and with
    # no trust region both answers press on the bound.
    params = controller.params.with_values(tau_max=1.0, **MODEL_ERROR)
    nlp, plain = _problems(controller, params)
    ubar = np.clip(ubar, -1.0, 1.0)
    s = controller.settings
    for problem in (nlp, plain):
        torques = problem.step(x0, ubar, s.damping, math.inf, blocked=True)
        assert np.max(np.abs(torques)) <= 1.0
        assert np.max(np.abs(torques)) >= 1.0 - 1e-6
    assert controller.last_solution.solved


def test_the_settings_are_those_of_the_grasp_window_and_ipopt_s() -> None:
    from brachiation_cosim.config import resolve_config

    config = resolve_config({
        "preset": "grasp_window_nmpc", "grasp_window_nmpc": {"trust_region": 0.2, "tol": 1e-6},
    })
    assert config.settings.trust_region == 0.2 and config.settings.tol == 1e-6
    with pytest.raises(ConfigError, match="grasp_window_nmpc.tol"):
        resolve_config({"preset": "grasp_window_nmpc", "grasp_window_nmpc": {"tol": 0.0}})
    with pytest.raises(ConfigError, match="grasp_window_nmpc.max_iter"):
        resolve_config({"preset": "grasp_window_nmpc", "grasp_window_nmpc": {"max_iter": 0}})
    with pytest.raises(ConfigError, match="grasp_window_nmpc.trust_region"):
        resolve_config({"preset": "grasp_window_nmpc", "grasp_window_nmpc": {"trust_region": 0}})


def test_the_robust_plants_are_the_campaign_s_first_plants_at_2_l() -> None:
    from pathlib import Path

    from brachiation_cosim.campaign.spec import generate_cases, load_spec
    from brachiation_cosim.compare import ROBUST_PLANTS, robust_plants

    spec = load_spec(Path(__file__).resolve().parent.parent / "campaigns" / "robustness.toml")
    campaign = [
        case.document["plant"] for case in generate_cases(spec)
        if case.group_name == "2 l" and case.document["preset"] == "grasp_window"
        and case.document["cycles"] == 1 and case.sample < ROBUST_PLANTS
    ]
    plants = [keys["plant"] for _, keys in robust_plants()]
    assert len(plants) == ROBUST_PLANTS == len(campaign)
    assert plants == campaign
    nominal = model.RobotParameters()
    for plant in plants:
        assert 1.0 <= plant["l"] / nominal.l <= 1.05
        assert all(0.9 <= plant[m] / getattr(nominal, m) <= 1.1 for m in ("m1", "m2", "m3"))
        assert plant["fv1"] == plant["fv2"] == plant["fv3"] <= 3.0 * nominal.fv1


def _short_compare(task: str, controllers: str, fmu_path, out) -> dict:
    """``compare`` of one task for 20 ms, one round, no sweep; its compare.json."""
    from brachiation_cosim.cli import main

    status = main([
        "compare", "--tasks", task, "--controllers", controllers,
        "--stop-time", "0.02", "--repeats", "1", "--horizons", "", "--fmu", str(fmu_path),
        "--out", str(out), "--quiet",
    ])
    assert status == 0
    return json.loads((out / "compare.json").read_text())


def test_the_robust_task_runs_end_to_end(fmu_path, tmp_path, capsys) -> None:
    from brachiation_cosim.compare import ROBUST_PLANTS

    out = tmp_path / "cmp"
    report = _short_compare("robust", "grasp_window,grasp_window_nmpc", fmu_path, out)
    task = report["tasks"]["robust"]
    assert [v["label"] for v in task["variants"]] == [
        f"plant {i + 1}" for i in range(ROBUST_PLANTS)
    ]
    step, nlp = task["controllers"]["grasp_window"], task["controllers"]["grasp_window_nmpc"]
    for entry in (step, nlp):
        assert entry["runs"] == ROBUST_PLANTS and entry["samples"] == 2 * ROBUST_PLANTS
        assert entry["horizon"] == 90 and entry["shrinking_horizon"]
        assert entry["solver_failures"] == 0 and entry["max_abs_u_Nm"] <= 30.0
        assert [v["samples"] for v in entry["variants"]] == [2] * ROBUST_PLANTS
    # IPOPT solved every sample; the replay stepped the same problems.
    assert nlp["nlp_iterations"]["median"] >= 1 and step["nlp_iterations"] is None
    same = nlp["same_problem"]
    assert same["samples"] == 2 * ROBUST_PLANTS
    assert same["samples_ipopt_cost_lower"] <= same["samples"]
    assert same["gauss_newton_cost_above_ipopt_relative"]["min"] >= -1e-9
    pair = task["grasp_window_against_ipopt"]
    assert pair["time_per_sample_ratio_median"] > 1.0
    page = (out / "compare.md").read_text()
    assert "| plant 6 | grasp window NMPC (IPOPT) |" in page
    assert "one step against IPOPT on the same problem" in page
    assert (out / f"trajectories_robust_{ROBUST_PLANTS}.png").is_file()
    assert "task robust:" in capsys.readouterr().out


def test_the_transfer_task_runs_both_spacings_each_with_its_energy_reference(
    fmu_path, tmp_path
) -> None:
    out = tmp_path / "cmp"
    task = _short_compare("transfer", "grasp_window", fmu_path, out)["tasks"]["transfer"]
    assert task["target_dx_m"] == [1.0, 0.9]
    references = [v["energy_reference_J"] for v in task["variants"]]
    # The stretched transfer is almost free; the bent one must lift the body.
    assert [v["label"] for v in task["variants"]] == ["2 l", "1.8 l"]
    assert 0.0 < references[0] < 0.01 < references[1]
    assert "energy reference): 2 l: " in (out / "compare.md").read_text()
