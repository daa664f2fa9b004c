"""The grasp-window controller's per-sample problem solved to convergence by IPOPT.

:class:`GraspWindowNMPC` is :class:`~.grasp_window.GraspWindowController` with one change:
where the controller takes one Gauss-Newton step of its shrinking-horizon problem to the grasp
(a ProxSuite box QP, :meth:`~.grasp_window_problem._SwingProblem.step`), this one solves the same
problem with IPOPT to its tolerance. Everything else is the controller's own code, run as it
is: the offline plans, the joint estimator, the references of the approach segment, the
retries after a miss, the several transfers and the bookkeeping. It exists to measure what a
converged nonlinear solve buys over the one step, and what it costs per sample
(``brachiation-cosim compare``, docs/nmpc_comparison.md).

The problem of one sample
-------------------------
At a sample with n torques left, from the (filtered) state x0 and the previous plan shifted
by one sample, ``ubar`` (n,), N m::

    minimise   sum_k w_k u_k^2
               + sum_{j in segment} sum_i W_i (z_i(x_j) - r_ij)^2
               + w_h sum_{j in guard} max(y(x_j) - y_guard, 0)^2
               + w_h sum_{j in clearance} max(y(x_j) - y_clear, 0)^2
               + w_h sum_{j = 1..n} sum_i max(|theta_ij| - theta_max, 0)^2
    subject to x_{j+1} = F(x_j, u_j)       j = 0..n-1  (multiple shooting)
               u = ubar + B v              (the input blocking, B the 0/1 block matrix)
               |u_k| <= tau_max, |v_c| <= trust_region  (the step's box, per block)

the cost of :meth:`~.grasp_window_problem._SwingProblem.cost` term by term, with its settings'
weights: ``w_k = torque_weight + power_weight * omega2_k^2``, z = the free gripper's (x, y, vx,
vy), the segment's references ``r`` (:meth:`~.grasp_window_problem._SwingProblem._references`, taken
from the rollout of ``ubar`` as the step takes them), the guard and the clearance of a new
attempt's swing, the joint bounds. F is one RK4 step of 10 ms with the torque held, the CasADi
function of :func:`brachiation_cosim.analysis.energy_reference.casadi_rk4_step` (from the SymPy
equations of :mod:`brachiation_cosim.equations`, the same model as the controller's C
kernels to rounding). The box is the QP's: the blocked moves v, each bounded by the
intersection over its block of ``[-tau_max - ubar, tau_max - ubar]`` and
``[-trust_region, trust_region]``. The Gauss-Newton step minimises the same cost linearised
along the rollout, plus the damping ``damping * |v|^2``; IPOPT minimises the cost itself
(no damping: the step's damping only regularises the linearisation).

Solver: ``casadi.nlpsol`` over SX (exact Hessian), one NLP per number of stages. Where the
segment, the guard, a new attempt's clearance and its pull to a planned grasp lie are
per-stage 0/1 parameters, so one NLP serves every swing, a first one or a new attempt's.
Horizons up to :data:`EXACT_HORIZONS` (90) torques have an NLP of their own; a longer one
(a new attempt's swing) is solved on the NLP of the next multiple of
:data:`NLP_STAGE_BUCKET` (10) stages, its stages beyond n padded (their steps weighted 0, so
the padded nodes repeat x_n, and their cost masked out). The NLPs the first swings meet
within the run's stop time are built when the controller is made (89 for a 0.9 s swing,
about a minute); the few more a new attempt's swing needs are built in the sample that first
needs them (``nlp_builds_in_loop`` counts them); all are kept for the process. An NLP over
SX runs about twice as fast per IPOPT iteration as the same NLP over MX. IPOPT options:
:data:`IPOPT_OPTIONS`, the NMPC's (:data:`.nmpc.IPOPT_OPTIONS`: warm start, ``mu_init``
1e-3, MUMPS) with IPOPT's adaptive barrier update; ``tol`` (1e-8) and ``max_iter`` (100)
from the settings. Warm start: the primal point is ``ubar`` (v = 0) and its rollout, the
defects' multipliers those of the previous sample shifted by one stage (the horizon shrinks
by one, so the previous solution's tail is this problem's whole horizon). A solve that
IPOPT does not report as ``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``, or a
non-finite answer, counts as a failure (``stats.qp_failures``) and the controller keeps
``ubar``.

Each online solve is kept in :attr:`GraspWindowNMPC.last_solution` (an
:class:`~.nmpc.NMPCSolution`: IPOPT's iterations, status and objective) and, with
``record_problems``, in :attr:`GraspWindowNMPC.records`, which :func:`replay_gauss_newton`
replays with the Gauss-Newton step: both on the very same problems, timed alike.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..model import RobotParameters
from .base import Measurement
from .grasp_window import GraspWindowController
from .grasp_window_problem import _block_starts, _SwingProblem
from .grasp_window_settings import PRESETS as _GRASP_WINDOW_PRESETS
from .grasp_window_settings import GraspWindowSettings
from .nmpc import _IPOPT_SUCCESS, NMPCSolution
from .nmpc import IPOPT_OPTIONS as NMPC_IPOPT_OPTIONS

__all__ = [
    "IPOPT_OPTIONS",
    "PRESETS",
    "GraspWindowNMPC",
    "GraspWindowNMPCSettings",
    "SampleRecord",
    "gauss_newton_problem",
    "nlp_parameters",
    "replay_gauss_newton",
]


#: IPOPT's options besides ``tol`` and ``max_iter``. On 15 of the online problems of the
#: nominal transfer (every sixth sample), the adaptive barrier update took a median of 2
#: iterations (at most 9) against 6 (11) with the NMPC's monotone one, at half the time, to
#: the same costs; without the warm-start options, 5 (10).
IPOPT_OPTIONS: dict[str, Any] = {**NMPC_IPOPT_OPTIONS, "mu_strategy": "adaptive"}


@dataclass(frozen=True)
class GraspWindowNMPCSettings(GraspWindowSettings):
    """Keys of the ``[grasp_window_nmpc]`` table: every key of
    :class:`~.grasp_window.GraspWindowSettings` (the same problem, the same estimator and
    retries), and IPOPT's.

    Attributes
    ----------
    tol : float
        IPOPT's convergence tolerance (its ``tol``, the scaled KKT error), 1e-12..1.
    max_iter : int
        IPOPT's iteration limit per sample, >= 1.
    record_problems : bool
        Keep every online problem and IPOPT's answer (:attr:`GraspWindowNMPC.records`) for
        :func:`replay_gauss_newton`.
    """

    tol: float = 1e-8
    max_iter: int = 100
    record_problems: bool = False

    def validate(self) -> None:
        """Raise ConfigError naming the first bad key."""
        super().validate()
        if not 1e-12 <= self.tol <= 1.0:
            raise ConfigError(f"tol: must be in 1e-12..1, got {self.tol}")
        if self.max_iter < 1:
            raise ConfigError(f"max_iter: must be >= 1, got {self.max_iter}")


PRESETS = {
    "grasp_window_nmpc": {
        **{k: v for k, v in _GRASP_WINDOW_PRESETS["grasp_window"].items() if k != "grasp_window"},
        "controller": "grasp_window_nmpc",
        "grasp_window_nmpc": {},
    },
}


#: Horizons of up to this many torques (a first swing's: 0.9 s) each have an NLP of their
#: own. Longer ones (a new attempt's swing, up to ~1.6 s) are solved on the NLP of the next
#: multiple of :data:`NLP_STAGE_BUCKET` stages, their stages beyond n padded (see
#: :func:`_build_nlp`): one NLP for ten horizons. Padded stages cost IPOPT time, so short
#: horizons are not padded (docs/nmpc_comparison.md, "NLP").
EXACT_HORIZONS = 90
NLP_STAGE_BUCKET = 10


def padded_stages(n: int) -> int:
    """The stages of the NLP that solves a horizon of ``n`` torques: n up to
    :data:`EXACT_HORIZONS`, else the next multiple of :data:`NLP_STAGE_BUCKET`."""
    if n <= EXACT_HORIZONS:
        return max(int(n), 1)
    return NLP_STAGE_BUCKET * math.ceil(n / NLP_STAGE_BUCKET)


@dataclass(frozen=True)
class _Structure:
    """What fixes an NLP: its stages, the input blocking and IPOPT's limits.

    Stage j (1..stages) is the state after j torques. The input blocking is the same for
    every horizon up to ``stages`` (:func:`~.grasp_window_problem._block_starts` numbers the moves
    from the first torque on), so the horizon n, the segment, the guard, the clearance and
    the pull to a planned grasp are all parameters (:func:`nlp_parameters`).
    """

    stages: int
    sample_time: float
    blocked: bool
    free_samples: int
    block_samples: int
    tol: float
    max_iter: int

    @property
    def blocks(self) -> tuple[NDArray, NDArray]:
        """The first torque of each block move and the block move of each torque, shapes
        (m,) and (stages,); one move a torque without blocking."""
        if not self.blocked:
            return np.arange(self.stages), np.arange(self.stages)
        return _block_starts(self.stages, self.free_samples, self.block_samples)


def _structure(n: int, blocked: bool, settings: GraspWindowNMPCSettings) -> _Structure:
    """The structure of the NLP that solves a horizon of ``n`` torques."""
    return _Structure(
        stages=padded_stages(n),
        sample_time=float(settings.sample_time),
        blocked=bool(blocked),
        free_samples=int(settings.free_samples),
        block_samples=int(settings.block_samples),
        tol=float(settings.tol),
        max_iter=int(settings.max_iter),
    )


#: Scalars of the NLP's parameter vector after the per-stage blocks.
_SCALARS = ("torque_weight", "power_weight", "weight_height", "guard_height", "clear_height",
            "joint_bound")
#: Per-stage 0/1 masks of the NLP's parameters (one value per stage 1..stages): the stage
#: lies within the horizon, in the approach segment, the guard, a new attempt's clearance,
#: or is the stage of the pull to a planned grasp.
_MASKS = ("active", "segment", "guard", "clearance", "grasp")


@dataclass(frozen=True)
class _NLP:
    """The NLP of one structure: IPOPT's solver, and its objective as a function (w, p) -> f
    of the same variables and parameters."""

    solver: Any
    objective: Any


def _build_nlp(structure: _Structure) -> _NLP:
    """The NLP of one structure (see the module docstring).

    Variables w: the nodes x_0..x_N (column-major, 6 (N + 1)) and the block moves v (m), N =
    ``structure.stages``. Parameters p: x0 (6), ubar (N), the physical parameters (8), the
    segment's references (4 per stage, N stages), its four weights, the masks of
    :data:`_MASKS` (N each), :data:`_SCALARS`, then the planned grasp state (6) and its
    weights (6) of a new attempt's pull.

    A horizon of n < N torques leaves its stages beyond n padded: there the defect is
    ``x_{j+1} = x_j`` (the step is weighted by ``active``), and every cost term is masked out,
    so the padded nodes only repeat x_n and the padded moves are held at 0 by their bounds.
    """
    import casadi as ca

    from ..analysis.energy_reference import casadi_gripper, casadi_rk4_step

    N = structure.stages
    starts, moves = structure.blocks
    m = int(starts.size)
    step = casadi_rk4_step(structure.sample_time)
    gripper = casadi_gripper()
    X = ca.SX.sym("X", 6, N + 1)
    V = ca.SX.sym("V", m)
    P = ca.SX.sym("P", 6 + N + 8 + 4 * N + 4 + len(_MASKS) * N + len(_SCALARS) + 12)
    x0, ubar, phys = P[:6], P[6 : 6 + N], P[6 + N : 14 + N]
    refs = ca.reshape(P[14 + N : 14 + 5 * N], 4, N)
    weights = P[14 + 5 * N : 18 + 5 * N]
    active, segment, guard, clearance, grasp = (
        P[18 + 5 * N + i * N : 18 + 5 * N + (i + 1) * N].T for i in range(len(_MASKS))
    )
    tail = 18 + (5 + len(_MASKS)) * N
    torque_w, power_w, weight_h, guard_h, clear_h, bound = (
        P[tail + i] for i in range(len(_SCALARS))
    )
    grasp_ref = P[tail + len(_SCALARS) : tail + len(_SCALARS) + 6]
    grasp_w = P[tail + len(_SCALARS) + 6 : tail + len(_SCALARS) + 12]
    u = ubar + V[[int(c) for c in moves]]
    nodes = X[:, 1:]
    stepped = step.map(N)(X[:, :N], u.T, phys)
    defects = nodes - X[:, :N] - (stepped - X[:, :N]) * ca.repmat(active, 6, 1)
    z = gripper.map(N)(nodes, phys)  # column j - 1: stage j
    cost = ca.sum2(active * (torque_w + power_w * X[4, :N] ** 2) * u.T ** 2)
    cost += ca.dot(weights, ca.sum2(ca.repmat(segment, 4, 1) * (z - refs) ** 2))
    cost += weight_h * ca.sum2(guard * ca.fmax(z[1, :] - guard_h, 0) ** 2)
    cost += weight_h * ca.sum2(clearance * ca.fmax(z[1, :] - clear_h, 0) ** 2)
    cost += ca.sum2(grasp * ca.mtimes(grasp_w.T, (nodes - ca.repmat(grasp_ref, 1, N)) ** 2))
    theta = nodes[:3, :]
    cost += weight_h * ca.sum2(active * ca.sum1(
        ca.fmax(theta - bound, 0) ** 2 + ca.fmax(-theta - bound, 0) ** 2
    ))
    options = {
        "ipopt": {**IPOPT_OPTIONS, "tol": structure.tol, "max_iter": structure.max_iter},
        "print_time": False,
    }
    w = ca.vertcat(ca.vec(X), V)
    problem = {"x": w, "p": P, "f": cost, "g": ca.vertcat(X[:, 0] - x0, ca.vec(defects))}
    return _NLP(
        solver=ca.nlpsol(f"grasp_window_nlp_{N}", "ipopt", problem, options),
        objective=ca.Function(f"grasp_window_cost_{N}", [w, P], [cost]),
    )


def _stage_masks(problem: _SwingProblem, n: int, stages: int) -> NDArray:
    """The masks of :data:`_MASKS` for a horizon of ``n`` torques on an NLP of ``stages``,
    from the problem's own helpers (where the step puts the segment, the guard, the
    clearance and the pull to a planned grasp), shape (len(_MASKS), stages)."""
    first = max(n - problem.settings.approach_samples, 1)
    masks = np.zeros((len(_MASKS), stages + 1))  # column j: stage j (column 0 unused)
    masks[0, 1 : n + 1] = 1.0
    masks[1, first : n + 1] = 1.0
    masks[2, problem._guard_start(first) : first] = 1.0
    masks[3, problem._clearance_stages(first)] = 1.0
    grasp = problem._grasp_stage(n)
    if grasp:
        masks[4, grasp] = 1.0
    return masks[:, 1:]


def nlp_parameters(
    problem: _SwingProblem, x0: NDArray, torques: NDArray, states: NDArray,
    stages: int | None = None,
) -> NDArray:
    """The NLP's parameters (see :func:`_build_nlp`) for ``problem`` at the state ``x0`` (6,)
    with the shifted plan ``torques`` (n,) and its rollout ``states`` (6, n + 1), from which
    the segment's references are taken as the Gauss-Newton step takes them, on an NLP of
    ``stages`` (default :func:`padded_stages` of n)."""
    s = problem.settings
    n = torques.size
    stages = padded_stages(n) if stages is None else int(stages)
    if stages < n:
        raise ValueError(f"stages: an NLP of {stages} stages cannot hold {n} torques")
    first = max(n - s.approach_samples, 1)
    refs = np.zeros((stages, 4))
    refs[first - 1 : n] = problem._references(n, np.arange(first, n + 1), states)
    scalars = (
        s.torque_weight, s.power_weight, s.weight_height, problem.guard_height,
        problem.guard_height - s.retry_clearance, problem.joint_bound,
    )
    grasp = (
        np.zeros(12) if problem.grasp_state is None
        else np.concatenate([problem.grasp_state[1], problem._grasp_weights])
    )
    return np.concatenate([
        x0, np.pad(torques, (0, stages - n)), np.asarray(problem.params.physical, dtype=float),
        refs.ravel(), problem.weights, _stage_masks(problem, n, stages).ravel(),
        scalars, grasp,
    ])


def nlp_point(structure: _Structure, states: NDArray, moves: NDArray) -> NDArray:
    """The NLP's variables w for the nodes ``states`` (6, n + 1) and the block moves
    ``moves`` of the n torques' blocks, padded to ``structure``: the nodes beyond x_n repeat
    it and the moves of no torque are 0."""
    n = states.shape[1] - 1
    nodes = np.concatenate([states, np.repeat(states[:, -1:], structure.stages - n, axis=1)],
                           axis=1)
    count = structure.blocks[0].size
    return np.concatenate([nodes.T.ravel(), np.pad(moves, (0, count - moves.size))])


#: The NLPs, built once per process and kept: those the first swings meet when the
#: controller is made, a new attempt's longer ones when first needed (a 1.6 s swing's: 7).
_nlp = cache(_build_nlp)


@dataclass
class SampleRecord:
    """One online problem and IPOPT's answer (``record_problems``).

    Attributes
    ----------
    problem : _SwingProblem
        The controller's problem of that swing (its settings, target and pivot).
    params : RobotParameters
        The model it was solved with (the estimate of that sample).
    x0, torques : ndarray
        The state it started from (6,) and the shifted plan ``ubar`` (n,).
    damping, trust_region : float
        The step's damping (unused by IPOPT) and its trust region, N m.
    blocked : bool
        Input blocking on.
    solution : ndarray
        IPOPT's torques (n,), or ``ubar`` where it failed.
    seconds : float
        The time of the whole online step (rollout, references, NLP), s.
    """

    problem: _SwingProblem
    params: RobotParameters
    x0: NDArray
    torques: NDArray
    damping: float
    trust_region: float
    blocked: bool
    solution: NDArray
    seconds: float


class _SwingNLP(_SwingProblem):
    """A :class:`~.grasp_window_problem._SwingProblem` whose online step IPOPT solves to
    convergence.

    Made from the controller's problem by :meth:`adopt` (the same attributes: settings,
    model, target, pivot, guard); its cost, rollout, references and plans are the problem's
    own. Only :meth:`step` differs.
    """

    controller: GraspWindowNMPC
    _multipliers: NDArray | None

    @classmethod
    def adopt(cls, problem: _SwingProblem, controller: GraspWindowNMPC) -> _SwingNLP:
        """``problem`` itself if already adopted, else a copy of it that solves with IPOPT."""
        if isinstance(problem, cls):
            return problem
        adopted = cls.__new__(cls)
        adopted.__dict__.update(problem.__dict__)
        adopted.controller = controller
        adopted._multipliers = None
        return adopted

    def step(
        self,
        x0: NDArray,
        torques: NDArray,
        damping: float,
        trust_region: float,
        blocked: bool = False,
    ) -> NDArray:
        """The solution of the sample's NLP from ``torques`` (the shifted plan): the new
        torques, N m, within ``tau_max`` and ``trust_region`` of ``torques`` (per block)."""
        tic = time.perf_counter()
        owner = self.controller
        n = torques.size
        structure = _structure(n, blocked, owner.settings)
        misses = _nlp.cache_info().misses
        solver = _nlp(structure).solver
        owner.nlp_builds_in_loop += _nlp.cache_info().misses - misses
        states = self.rollout(x0, torques)
        parameters = nlp_parameters(self, x0, torques, states, structure.stages)
        all_starts, all_moves = structure.blocks
        starts = all_starts[all_starts < n]  # the moves of the n torques: a prefix
        limit = self.params.tau_max
        bounds = np.zeros((2, all_starts.size))  # the moves of no torque stay at 0
        bounds[0, : starts.size] = np.maximum.reduceat(
            np.maximum(-limit - torques, -trust_region), starts)
        bounds[1, : starts.size] = np.minimum.reduceat(
            np.minimum(limit - torques, trust_region), starts)
        n_nodes = 6 * (structure.stages + 1)
        arguments: dict[str, Any] = {
            "x0": nlp_point(structure, states, np.zeros(starts.size)),
            "p": parameters,
            "lbx": np.concatenate([np.full(n_nodes, -np.inf), bounds[0]]),
            "ubx": np.concatenate([np.full(n_nodes, np.inf), bounds[1]]),
            "lbg": 0.0, "ubg": 0.0,
        }
        if self._multipliers is not None:
            # The previous horizon's defects, shifted by one stage (the padded stages' are
            # ~0; the last repeated where this NLP has more stages than the previous one).
            previous = self._multipliers[6:]
            while previous.size < n_nodes:
                previous = np.concatenate([previous, previous[-6:]])
            arguments["lam_g0"] = previous[:n_nodes]
        result = solver(**arguments)
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        w = np.asarray(result["x"]).reshape(-1)
        solved = status in _IPOPT_SUCCESS and bool(np.all(np.isfinite(w)))
        if solved:
            self._multipliers = np.asarray(result["lam_g"]).reshape(-1)
            new = np.clip(torques + w[n_nodes:][all_moves[:n]], -limit, limit)
            nodes = w[:n_nodes].reshape(-1, 6)[: n + 1]
        else:
            self._multipliers = None
            new = torques.copy()
            nodes = np.full((n + 1, 6), np.nan)
        owner._solved(
            NMPCSolution(
                u=new, x=nodes, solved=solved, status=status,
                iterations=int(stats.get("iter_count", 0)), qp_iterations=0,
                relaxed_state_bounds=0, objective=float(result["f"]),
            ),
            SampleRecord(
                problem=self, params=self.params, x0=np.array(x0, dtype=float),
                torques=torques.copy(), damping=float(damping),
                trust_region=float(trust_region), blocked=bool(blocked), solution=new.copy(),
                seconds=time.perf_counter() - tic,
            ),
        )
        return new


class GraspWindowNMPC(GraspWindowController):
    """:class:`~.grasp_window.GraspWindowController` whose per-sample problem IPOPT solves to
    convergence (see the module docstring).

    Parameters
    ----------
    params, settings
        As for :class:`~.grasp_window.GraspWindowController` (``settings`` a
        :class:`GraspWindowNMPCSettings`).
    prebuild_samples : int, optional
        Build the NLPs of the first this many samples of each first swing now (default: the
        whole swing; 0: each when first needed).
    **keywords
        ``target_dx``, ``start_state``, ``actuation_delay``, ``transfers``: as for
        :class:`~.grasp_window.GraspWindowController`.
    """

    settings: GraspWindowNMPCSettings

    @classmethod
    def from_settings(
        cls, settings: GraspWindowNMPCSettings, model_params: RobotParameters, run: Any
    ) -> GraspWindowNMPC:
        """The controller of a run with these ``[grasp_window_nmpc]`` settings, its NLPs
        built for the samples that the run's stop time lets its first swings reach."""
        return cls(
            model_params,
            settings,
            prebuild_samples=int(math.ceil(float(run.stop_time) / settings.sample_time)) + 1,
            **cls._run_keywords(run),
        )

    def __init__(
        self,
        params: RobotParameters | None = None,
        settings: GraspWindowNMPCSettings | None = None,
        *,
        prebuild_samples: int | None = None,
        **keywords: Any,
    ) -> None:
        self.last_solution: NMPCSolution | None = None
        self.records: list[SampleRecord] = []
        super().__init__(
            params, GraspWindowNMPCSettings() if settings is None else settings, **keywords
        )
        started = time.perf_counter()
        self._prebuild(prebuild_samples)
        self.nlp_build_time_s = time.perf_counter() - started

    # The controller's problem: every problem it assigns (reset, the next swing, an adopted
    # new attempt) is adopted by _SwingNLP, so that the online step is IPOPT's; the offline
    # plans and a new attempt's line search keep their own problems.
    @property
    def _problem(self) -> _SwingNLP:
        return self.__dict__["_swing_nlp"]

    @_problem.setter
    def _problem(self, problem: _SwingProblem) -> None:
        self.__dict__["_swing_nlp"] = _SwingNLP.adopt(problem, self)

    def _prebuild(self, samples: int | None) -> None:
        """Build the NLPs that the first swings' online steps meet in ``samples`` samples."""
        s = self.settings
        blocked = s.block_samples > 1
        for plan in self._plans:
            n = plan["first"].size - (1 if self.delayed else 0)
            count = n if samples is None else min(int(samples), n)
            for k in range(count):
                _nlp(_structure(max(n - k, s.min_horizon), blocked, s))

    def reset(self, measurement: Measurement) -> None:
        super().reset(measurement)
        self.last_solution = None
        self.records = []
        self.nlp_builds_in_loop = 0

    def compute(self, measurement: Measurement) -> float:
        self.last_solution = None  # set by this sample's solve, if it solves
        return super().compute(measurement)

    def _solved(self, solution: NMPCSolution, record: SampleRecord) -> None:
        """Bookkeeping of one online solve."""
        self.last_solution = solution
        if not solution.solved:
            self.stats.qp_failures += 1
            self.stats.fallbacks += 1
        if self.settings.record_problems:
            self.records.append(record)


def gauss_newton_problem(problem: _SwingProblem) -> _SwingProblem:
    """A plain :class:`~.grasp_window_problem._SwingProblem` with the attributes of ``problem`` (its
    settings, model, target, pivot, guard), its own ProxSuite QPs: the grasp window's step on
    the same problem."""
    plain = _SwingProblem.__new__(_SwingProblem)
    plain.__dict__.update(
        {k: v for k, v in problem.__dict__.items() if k not in ("controller", "_multipliers")}
    )
    plain._qps = {}
    return plain


def replay_gauss_newton(records: list[SampleRecord]) -> dict[str, NDArray]:
    """The Gauss-Newton step of :class:`~.grasp_window.GraspWindowController` on each recorded
    problem: its time, its cost and its QP iterations, beside IPOPT's.

    Each swing's problem is copied once as a plain :class:`~.grasp_window_problem._SwingProblem` and
    stepped sample after sample, as the controller steps it (so its ProxSuite QPs are built
    and reused as in the loop).

    Returns
    -------
    dict of ndarray, one entry a sample
        ``gauss_newton_s`` and ``ipopt_s`` (the whole step, s), ``gauss_newton_cost`` and
        ``ipopt_cost`` (:meth:`~.grasp_window_problem._SwingProblem.cost` of each answer),
        ``qp_iterations`` (ProxSuite's) and ``horizon`` (n).
    """
    plain: dict[int, _SwingProblem] = {}
    out: dict[str, list[float]] = {
        key: [] for key in ("gauss_newton_s", "ipopt_s", "gauss_newton_cost", "ipopt_cost",
                            "qp_iterations", "horizon")
    }
    for record in records:
        problem = plain.get(id(record.problem))
        if problem is None:
            problem = plain[id(record.problem)] = gauss_newton_problem(record.problem)
        problem.params = record.params
        tic = time.perf_counter()
        stepped = problem.step(
            record.x0, record.torques, record.damping, record.trust_region,
            blocked=record.blocked,
        )
        out["gauss_newton_s"].append(time.perf_counter() - tic)
        out["ipopt_s"].append(record.seconds)
        out["gauss_newton_cost"].append(problem.cost(record.x0, stepped))
        out["ipopt_cost"].append(problem.cost(record.x0, record.solution))
        m = (problem._blocking(record.torques.size)[0].size if record.blocked
             else record.torques.size)
        out["qp_iterations"].append(int(problem._qps[m].results.info.iter))
        out["horizon"].append(record.torques.size)
    return {key: np.asarray(values) for key, values in out.items()}
