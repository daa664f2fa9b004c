"""The grasp-window controller's per-sample problem solved to convergence by IPOPT.

:class:`GraspWindowNMPC` is :class:`~.grasp_window.GraspWindowController` with one change:
where the controller takes one Gauss-Newton step of its shrinking-horizon problem to the grasp
(a ProxSuite box QP, :meth:`~.grasp_window._SwingProblem.step`), this one solves the same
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

the cost of :meth:`~.grasp_window._SwingProblem.cost` term by term, with its settings'
weights: ``w_k = torque_weight + power_weight * omega2_k^2``, z = the free gripper's (x, y, vx,
vy), the segment's references ``r`` (:meth:`~.grasp_window._SwingProblem._references`, taken
from the rollout of ``ubar`` as the step takes them), the guard and the clearance of a new
attempt's swing, the joint bounds. F is one RK4 step of 10 ms with the torque held, the CasADi
function of :func:`brachiation_cosim.analysis.energy_reference.casadi_rk4_step` (from the SymPy
equations of :mod:`brachiation_cosim.equations`, the same model as the controller's C
kernels to rounding). The box is the QP's: the blocked moves v, each bounded by the
intersection over its block of ``[-tau_max - ubar, tau_max - ubar]`` and
``[-trust_region, trust_region]``. The Gauss-Newton step minimises the same cost linearised
along the rollout, plus the damping ``damping * |v|^2``; IPOPT minimises the cost itself
(no damping: the step's damping only regularises the linearisation).

Solver: ``casadi.nlpsol`` over SX (exact Hessian), one NLP per horizon length and structure
(guard or clearance stages, blocking). Those of the first swings are built once per process
and kept: the controller builds the horizons its swings meet within the run's stop time when
it is made (the 89 of a 0.9 s swing: ~80 s and ~5 GB, measured; an NLP over SX runs about
twice as fast per IPOPT iteration as the same NLP over MX, which would build in a fifth of
the time). A new attempt's swing (after a miss, at the bent spacings) builds each of its NLPs
in the sample that first needs it (seconds each), and only the last
:data:`RETRY_NLP_CACHE` are kept; ``nlp_builds_in_loop`` counts them. IPOPT options:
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
from functools import cache, lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..model import RobotParameters
from .base import Measurement
from .grasp_window import PRESETS as _GRASP_WINDOW_PRESETS
from .grasp_window import (
    GraspWindowController,
    GraspWindowSettings,
    _SwingProblem,
)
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

    def build(self, model_params: RobotParameters, run: Any) -> GraspWindowNMPC:
        """The controller for a run with this configuration (its NLPs built for the samples
        that the run's stop time lets its first swings reach)."""
        return GraspWindowNMPC(
            model_params,
            self,
            target_dx=run.target_distance,
            start_state=np.asarray(run.initial_state, dtype=float),
            actuation_delay=getattr(run, "actuation_delay", "none"),
            transfers=max(int(getattr(run, "cycles", 1)), 1),
            prebuild_samples=int(math.ceil(float(run.stop_time) / self.sample_time)) + 1,
        )


PRESETS = {
    "grasp_window_nmpc": {
        **{k: v for k, v in _GRASP_WINDOW_PRESETS["grasp_window"].items() if k != "grasp_window"},
        "controller": "grasp_window_nmpc",
        "grasp_window_nmpc": {},
    },
}


#: The NLPs of a new attempt's swing kept at once (each is built in the sample that first
#: needs it; those of a ~1.6 s swing take ~200 MB each).
RETRY_NLP_CACHE = 4


@dataclass(frozen=True)
class _Structure:
    """What fixes the NLP of one sample: the horizon and where its cost terms lie.

    Stages are 1..n (stage j is the state after j torques); ``segment`` is the approach
    segment's first stage, ``guard`` and ``clearance`` half-open stage ranges, ``starts`` the
    first torque of each block move.
    """

    n: int
    sample_time: float
    segment: int
    guard: tuple[int, int]
    clearance: tuple[int, int]
    starts: tuple[int, ...]
    tol: float
    max_iter: int
    grasp: int = 0  # the stage of a new attempt's pull to the planned grasp (0: none)

    @property
    def moves(self) -> NDArray:
        """The block move of each torque, shape (n,)."""
        starts = np.asarray(self.starts)
        return np.repeat(np.arange(starts.size), np.diff(np.append(starts, self.n)))


def _structure(
    problem: _SwingProblem, n: int, blocked: bool, settings: GraspWindowNMPCSettings
) -> _Structure:
    """The structure of ``problem``'s NLP for a horizon of ``n`` torques, from the problem's
    own helpers (where the step puts the segment, the guard, the clearance, the blocks)."""
    s = problem.settings
    first = max(n - s.approach_samples, 1)
    clearance = problem._clearance_stages(first)
    starts = problem._blocking(n)[0] if blocked else np.arange(n)
    return _Structure(
        n=n,
        sample_time=float(s.sample_time),
        segment=first,
        guard=(problem._guard_start(first), first),
        clearance=(int(clearance[0]), int(clearance[-1]) + 1) if clearance.size else (1, 1),
        starts=tuple(int(i) for i in starts),
        tol=float(settings.tol),
        max_iter=int(settings.max_iter),
        grasp=problem._grasp_stage(n) or 0,
    )


#: Scalars of the NLP's parameter vector after x0, ubar, the model and the references.
_SCALARS = ("torque_weight", "power_weight", "weight_height", "guard_height", "clear_height",
            "joint_bound")


@dataclass(frozen=True)
class _NLP:
    """The NLP of one structure: IPOPT's solver, and its objective as a function (w, p) -> f
    of the same variables and parameters."""

    solver: Any
    objective: Any


def _build_nlp(structure: _Structure) -> _NLP:
    """The NLP of one structure (see the module docstring).

    Variables w: the nodes x_0..x_n (column-major, 6 (n + 1)) and the block moves v (m).
    Parameters p: x0 (6), ubar (n), the physical parameters (8), the segment's references
    (4 per stage, stage by stage), its four weights, :data:`_SCALARS`, then the planned grasp
    state (6) and its weights (6) of a new attempt's pull (``structure.grasp``).
    """
    import casadi as ca

    from ..analysis.energy_reference import casadi_gripper, casadi_rk4_step

    n, first = structure.n, structure.segment
    n_ref = n + 1 - first
    m = len(structure.starts)
    step = casadi_rk4_step(structure.sample_time)
    gripper = casadi_gripper()
    X = ca.SX.sym("X", 6, n + 1)
    V = ca.SX.sym("V", m)
    P = ca.SX.sym("P", 6 + n + 8 + 4 * n_ref + 4 + len(_SCALARS) + 12)
    x0, ubar, phys = P[:6], P[6 : 6 + n], P[6 + n : 14 + n]
    refs = ca.reshape(P[14 + n : 14 + n + 4 * n_ref], 4, n_ref)
    weights = P[14 + n + 4 * n_ref : 18 + n + 4 * n_ref]
    torque_w, power_w, weight_h, guard_h, clear_h, bound = (
        P[18 + n + 4 * n_ref + i] for i in range(len(_SCALARS))
    )
    u = ubar + V[[int(c) for c in structure.moves]]
    nodes = X[:, 1:]
    defects = nodes - step.map(n)(X[:, :n], u.T, phys)
    z = gripper.map(n)(nodes, phys)  # column j - 1: stage j
    cost = ca.sum2((torque_w + power_w * X[4, :n] ** 2) * u.T ** 2)
    cost += ca.dot(weights, ca.sum2((z[:, first - 1 :] - refs) ** 2))
    for (begin, end), height in ((structure.guard, guard_h), (structure.clearance, clear_h)):
        if end > begin:
            cost += weight_h * ca.sumsqr(ca.fmax(z[1, begin - 1 : end - 1] - height, 0))
    if structure.grasp:
        tail = 18 + n + 4 * n_ref + len(_SCALARS)
        grasp_ref, grasp_w = P[tail : tail + 6], P[tail + 6 : tail + 12]
        cost += ca.dot(grasp_w, (X[:, structure.grasp] - grasp_ref) ** 2)
    theta = nodes[:3, :]
    cost += weight_h * (
        ca.sumsqr(ca.fmax(theta - bound, 0)) + ca.sumsqr(ca.fmax(-theta - bound, 0))
    )
    options = {
        "ipopt": {**IPOPT_OPTIONS, "tol": structure.tol, "max_iter": structure.max_iter},
        "print_time": False,
    }
    w = ca.vertcat(ca.vec(X), V)
    problem = {"x": w, "p": P, "f": cost, "g": ca.vertcat(X[:, 0] - x0, ca.vec(defects))}
    return _NLP(
        solver=ca.nlpsol(f"grasp_window_nlp_{n}", "ipopt", problem, options),
        objective=ca.Function(f"grasp_window_cost_{n}", [w, P], [cost]),
    )


def nlp_parameters(
    problem: _SwingProblem, x0: NDArray, torques: NDArray, states: NDArray
) -> NDArray:
    """The NLP's parameters (see :func:`_nlp`) for ``problem`` at the state ``x0`` (6,) with
    the shifted plan ``torques`` (n,) and its rollout ``states`` (6, n + 1), from which the
    segment's references are taken as the Gauss-Newton step takes them."""
    s = problem.settings
    n = torques.size
    first = max(n - s.approach_samples, 1)
    refs = problem._references(n, np.arange(first, n + 1), states)
    scalars = (
        s.torque_weight, s.power_weight, s.weight_height, problem.guard_height,
        problem.guard_height - s.retry_clearance, problem.joint_bound,
    )
    grasp = (
        np.zeros(12) if problem.grasp_state is None
        else np.concatenate([problem.grasp_state[1], problem._grasp_weights])
    )
    return np.concatenate([
        x0, torques, np.asarray(problem.params.physical, dtype=float), refs.ravel(),
        problem.weights, scalars, grasp,
    ])


#: The NLPs of the first swings, built once per process and kept (the horizons of a 0.9 s
#: swing: 89 NLPs, ~80 s and ~5 GB).
_nlp = cache(_build_nlp)
#: Those of a new attempt's swing (guard from the start), the last few kept.
_retry_nlp = lru_cache(maxsize=RETRY_NLP_CACHE)(_build_nlp)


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
    """A :class:`~.grasp_window._SwingProblem` whose online step IPOPT solves to convergence.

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
        structure = _structure(self, n, blocked, owner.settings)
        nlps = _retry_nlp if self.guard_from_start else _nlp
        misses = nlps.cache_info().misses
        solver = nlps(structure).solver
        owner.nlp_builds_in_loop += nlps.cache_info().misses - misses
        states = self.rollout(x0, torques)
        parameters = nlp_parameters(self, x0, torques, states)
        starts = np.asarray(structure.starts)
        limit = self.params.tau_max
        lower = np.maximum.reduceat(np.maximum(-limit - torques, -trust_region), starts)
        upper = np.minimum.reduceat(np.minimum(limit - torques, trust_region), starts)
        n_nodes = 6 * (n + 1)
        arguments: dict[str, Any] = {
            "x0": np.concatenate([states.T.ravel(), np.zeros(starts.size)]),
            "p": parameters,
            "lbx": np.concatenate([np.full(n_nodes, -np.inf), lower]),
            "ubx": np.concatenate([np.full(n_nodes, np.inf), upper]),
            "lbg": 0.0, "ubg": 0.0,
        }
        if self._multipliers is not None:
            # The previous horizon's defects, shifted by one stage (its last repeated while
            # the horizon floats at min_horizon).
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
            new = np.clip(torques + w[n_nodes:][structure.moves], -limit, limit)
            nodes = w[:n_nodes].reshape(n + 1, 6)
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
                _nlp(_structure(self._problem, max(n - k, s.min_horizon), blocked, s))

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
    """A plain :class:`~.grasp_window._SwingProblem` with the attributes of ``problem`` (its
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

    Each swing's problem is copied once as a plain :class:`~.grasp_window._SwingProblem` and
    stepped sample after sample, as the controller steps it (so its ProxSuite QPs are built
    and reused as in the loop).

    Returns
    -------
    dict of ndarray, one entry a sample
        ``gauss_newton_s`` and ``ipopt_s`` (the whole step, s), ``gauss_newton_cost`` and
        ``ipopt_cost`` (:meth:`~.grasp_window._SwingProblem.cost` of each answer),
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
