"""The minimum-energy reference transfer: optimal control of one swing with CasADi + IPOPT.

The controller's motor energy per transfer means little on its own; this module computes the
least energy any torque history needs for the same transfer under the same grasp criterion,
so that the ratio of the two can be reported.

How it is computed
------------------
- **Dynamics**: the exact model of :mod:`brachiation_cosim.equations` (D, H + G + F_v omega,
  friction included). The SymPy expressions are turned into CasADi SX expressions with
  ``sympy.lambdify`` and a module mapping (``sin``/``cos`` -> ``casadi.sin``/``casadi.cos``),
  built once per process on first use; ``D theta_dd = P u - bias`` is solved by cofactors, the
  same algebra as :func:`brachiation_cosim.model.joint_accelerations`. No copy of the
  equations is written by hand, and a test checks the result against
  :func:`brachiation_cosim.model.state_derivative` to 1e-12.
- **Transcription**: multiple shooting on the controller's grid (``sample_time``, 10 ms), the
  torque piecewise constant (held over each sample, as the co-simulation applies it), one
  classical RK4 step per sample by default (``substeps=1``): the step the project's planner
  uses at 10 ms. Its error is far inside the grasp tolerances: re-simulated with
  ``solve_ivp`` (DOP853, rtol 1e-11) under the same held torques, the optimal transfers end
  within 5e-6 m and 3e-5 m/s of the RK4 prediction (states within 2.4e-4), and two sub-steps
  change the energies by < 1e-5 relative.
- **Start**: by default the two-rung pose at rest for the spacing
  (:func:`brachiation_cosim.model.rungs_start_state`; the paper's (-pi, 0, 0) at 2 l).
- **Grasp criterion at the end time** (the project's success test and the FMU's capture):
  the gripper at the capture height ``y = -capture_tolerance`` (the FMU closes the gripper
  when it rises through it), ``hypot(x - target_dx, y) <= success_distance_m`` (an
  inequality on the distance the co-simulation reports, not an exact hit), speed
  ``<= success_speed_m_s``, moving upward (``vy >= 0``).
- **Path constraints**: ``|u| <= tau_max``; ``|theta_i| <= pi`` at every sample; the gripper
  never above the line (``y <= 0``), armed by ``arm_time`` (``y <= -2 capture_tolerance`` at
  that sample: the FMU arms its capture only after the gripper has been that low, and at
  2 l it starts on the line) and below the capture height (``y <= -capture_tolerance``) at
  every sample from then until the last, so the real FMU would not grasp early. These hold
  at the samples; the re-simulation in the tests shows the exact path staying >= 0.1 mm
  below the capture height between them too.
- **Objectives**: ``"torque_squared"``: ``sum h u_k^2`` (= the integral of u^2, u held).
  ``"energy"``: the motor energy exactly as :func:`brachiation_cosim.results.
  motor_energy_per_step` measures it, the trapezoid of ``|u omega2|`` over each step with u
  held, ``sum h/2 (|u_k w2_k| + |u_k w2_{k+1}|)``, made smooth with slack variables
  (``u w2 = p+ - p-``, ``p+, p- >= 0``, minimise ``h/2`` times their sum), plus
  ``ENERGY_REGULARISATION * sum h u_k^2`` with the weight 1e-4 J/(N^2 m^2 s). It is there
  because a torque on a joint that does not move costs nothing in this measure, so the
  optimum is not unique without it; the energies change by < 0.05 % between weights 1e-6
  and 1e-3.
- **Initial guess**: ``torque_squared`` starts from the free swing (u = 0, an RK4 rollout)
  cut at its closest approach to the target and time-scaled onto the duration; ``energy``
  is warm-started from the ``torque_squared`` solution.
- **Solver**: IPOPT through ``casadi.nlpsol`` (the MX graph over the mapped RK4 step,
  expanded to SX) with exact Hessians, its default linear solver (MUMPS, shipped in the
  casadi wheel), ``tol = 1e-8``, ``constr_viol_tol = 1e-9`` (the shooting defects, rad and
  rad/s), ``max_iter = 500``, ``print_level = 0``. A result counts as converged when IPOPT
  reports success and every constraint holds to 1e-6. The problem is not convex: the
  answer is a local minimum, an upper bound on the least energy of this formulation.
- **Duration**: fixed (``duration``, 1.0 s by default, the swing the controllers plan at
  2 l). A free final time would give the true minimum over durations;
  :func:`minimum_energy_over_durations` scans a few fixed durations (0.8-1.2 s) instead and
  keeps the best. Beyond 1.2 s the solves fail (IPOPT reports local infeasibility or runs
  out of iterations at 1.3-1.4 s from the 2 l, 1.8 l and 1.6 l starts).
- **Cache**: each result is stored as JSON under ``<cache>/energy_reference/`` (``<cache>``
  as for the FMU, :func:`brachiation_cosim.fmu._cache_dir`) keyed by a SHA-256 of every input
  (parameters, target, start, settings, the source of ``equations.py``, this module's
  formulation version and the casadi version); writes are atomic (temporary file +
  ``os.replace``), so parallel processes can share the cache. A cache hit takes ~3 ms and
  neither derives the SymPy model nor builds a solver.

What these minima come to on the nominal plant and on single model errors, and how long
IPOPT takes: docs/grasp_window_controller.md, "The energy reference".
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import model
from ..model import RobotParameters

__all__ = [
    "ENERGY_REGULARISATION",
    "EnergyReference",
    "casadi_dynamics",
    "casadi_gripper",
    "casadi_rk4_step",
    "minimum_energy_transfer",
    "minimum_energy_over_durations",
    "reference_energy_J",
    "reference_metrics",
    "cache_directory",
]

Objective = Literal["energy", "torque_squared"]

#: Weight of the sum h u^2 added to the energy objective, J/(N^2 m^2 s): small against the
#: smallest minimum energy found (~4e-3 J at 2 l), large enough to make the optimum unique.
ENERGY_REGULARISATION = 1e-4
#: Bumped whenever the optimal-control problem changes, so cached results are not reused.
FORMULATION_VERSION = 2
#: IPOPT options (print_level 0; tolerances stated in the module docstring).
IPOPT_OPTIONS: dict[str, Any] = {
    "tol": 1e-8,
    "constr_viol_tol": 1e-9,
    # Converged solves take 15-160 iterations; the cap bounds a hopeless solve to ~15 s.
    "max_iter": 500,
    "print_level": 0,
}
_SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class EnergyReference:
    """One optimal transfer (all SI units).

    Attributes
    ----------
    objective : str
        ``"energy"`` or ``"torque_squared"``.
    converged : bool
        IPOPT reported success (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``) and the
        solution satisfies the constraints to 1e-6.
    energy_J : float
        Motor energy, the trapezoid of ``|u omega2|`` per step with u held, J (the measure of
        :func:`brachiation_cosim.results.motor_energy_per_step`).
    torque_squared_N2m2s : float
        ``sum h u_k^2``, N^2 m^2 s.
    peak_torque_Nm : float
        max |u|, N m.
    torque : ndarray, shape (N,)
        Torque held over each sample, N m.
    times : ndarray, shape (N + 1,)
        Sample times, s.
    states : ndarray, shape (N + 1, 6)
        Shooting nodes (rad, rad/s), the RK4 prediction of the trajectory.
    final_distance_m, final_speed_m_s : float
        ``hypot(x - target_dx, y)`` and the gripper speed at the end time, m and m/s.
    final_gripper_position, final_gripper_velocity : tuple of float
        (x, y) in m and (vx, vy) in m/s at the end time.
    max_constraint_violation : float
        Largest violation of any constraint at the solution (IPOPT's scaled measure is not
        used: this is in the constraints' own units).
    status : str
        IPOPT's return status.
    iterations : int
        IPOPT iterations.
    wall_time_s : float
        Time of the IPOPT solve, s (of the original solve, also for a cached result).
    cached : bool
        The result was read from the disk cache (no solve in this call).
    settings : dict
        Every input of the problem (parameters, target, start state, durations, tolerances,
        solver options): what the cache key is computed from.
    message : str
        Why the solve is not usable, when ``converged`` is false; else ``""``.
    """

    objective: str
    converged: bool
    energy_J: float
    torque_squared_N2m2s: float
    peak_torque_Nm: float
    torque: NDArray = field(compare=False, repr=False)
    times: NDArray = field(compare=False, repr=False)
    states: NDArray = field(compare=False, repr=False)
    final_distance_m: float
    final_speed_m_s: float
    final_gripper_position: tuple[float, float]
    final_gripper_velocity: tuple[float, float]
    max_constraint_violation: float
    status: str
    iterations: int
    wall_time_s: float
    cached: bool
    settings: dict[str, Any] = field(compare=False, repr=False)
    message: str = ""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dictionary (the cache file's content)."""
        data = asdict(self)
        for name in ("torque", "times", "states"):
            data[name] = np.asarray(getattr(self, name)).tolist()
        data["final_gripper_position"] = list(self.final_gripper_position)
        data["final_gripper_velocity"] = list(self.final_gripper_velocity)
        data.pop("cached")
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any], *, cached: bool) -> EnergyReference:
        data = dict(data)
        data["torque"] = np.asarray(data["torque"], dtype=float)
        data["times"] = np.asarray(data["times"], dtype=float)
        data["states"] = np.asarray(data["states"], dtype=float).reshape(-1, 6)
        data["final_gripper_position"] = tuple(data["final_gripper_position"])
        data["final_gripper_velocity"] = tuple(data["final_gripper_velocity"])
        return cls(**data, cached=cached)


# --------------------------------------------------------------------------- CasADi model


def _casadi():
    """Import casadi on first use (a run that never asks for a reference does not load it)."""
    import casadi

    return casadi


@lru_cache(maxsize=1)
def _casadi_model():
    """CasADi functions of the model, from the SymPy expressions of :mod:`..equations`.

    Returns ``(dynamics, gripper)``: ``dynamics(x[6], u, p[8]) -> xdot[6]`` and
    ``gripper(x[6], p[8]) -> [x, y, vx, vy]``, with ``p`` = (m1, m2, m3, l, g, fv1..3).
    Deriving the SymPy model takes a few seconds; it happens once per process.
    """
    import sympy as sp

    from ..equations import derive

    ca = _casadi()
    e = derive()
    s = e.symbols
    args = [*s.theta, *s.omega, s.u, *s.parameters]
    # The expressions use only sin, cos, powers and rationals (derive() simplifies them);
    # lambdify prints the names of this mapping, and "math" supplies constants such as pi.
    modules = [{"sin": ca.sin, "cos": ca.cos, "sqrt": ca.sqrt}, "math"]

    def to_casadi(matrix) -> Any:
        return sp.lambdify(args, list(matrix), modules=modules, cse=True)

    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 8)
    values = [x[i] for i in range(6)] + [u] + [p[i] for i in range(8)]
    (a, b, c, _, e_, f, _, _, i) = to_casadi(e.mass_matrix)(*values)
    r0, r1, r2 = (-v for v in to_casadi(e.bias)(*values))
    r1 = r1 + u
    # D is symmetric positive definite: its adjugate, as in model.joint_accelerations.
    c00, c01, c02 = e_ * i - f * f, c * f - b * i, b * f - c * e_
    c11, c12, c22 = a * i - c * c, b * c - a * f, a * e_ - b * b
    det = a * c00 + b * c01 + c * c02
    acc = ca.vertcat(
        (c00 * r0 + c01 * r1 + c02 * r2) / det,
        (c01 * r0 + c11 * r1 + c12 * r2) / det,
        (c02 * r0 + c12 * r1 + c22 * r2) / det,
    )
    xdot = ca.vertcat(x[3:], acc)
    dynamics = ca.Function("dynamics", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
    position = to_casadi(e.gripper_position)(*values)
    velocity = to_casadi(e.gripper_velocity)(*values)
    gripper = ca.Function(
        "gripper", [x, p], [ca.vertcat(*position, *velocity)], ["x", "p"], ["gripper"]
    )
    return dynamics, gripper


def casadi_dynamics():
    """``casadi.Function`` f(x[6], u, p[8]) -> xdot[6], the model of eq. 1-3.

    ``p`` is :attr:`RobotParameters.physical` (m1, m2, m3, l, g, fv1, fv2, fv3).
    """
    return _casadi_model()[0]


def casadi_gripper():
    """``casadi.Function`` g(x[6], p[8]) -> [x, y, vx, vy] of the free gripper, m and m/s.

    In the support frame (the pivot at the origin, y up); ``p`` as for
    :func:`casadi_dynamics`.
    """
    return _casadi_model()[1]


@lru_cache(maxsize=8)
def casadi_rk4_step(h: float, substeps: int = 1):
    """``casadi.Function`` of ``substeps`` RK4 steps over ``h`` s with u held: (x, u, p) -> x+.

    Parameters
    ----------
    h : float
        Sample time, s.
    substeps : int
        RK4 steps per sample (each of ``h / substeps``).
    """
    ca = _casadi()
    f = casadi_dynamics()
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 8)
    dt = h / substeps
    xk = x
    for _ in range(substeps):
        k1 = f(xk, u, p)
        k2 = f(xk + 0.5 * dt * k1, u, p)
        k3 = f(xk + 0.5 * dt * k2, u, p)
        k4 = f(xk + dt * k3, u, p)
        xk = xk + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("rk4", [x, u, p], [xk], ["x", "u", "p"], ["x_next"])


# --------------------------------------------------------------------------- settings, cache


def cache_directory() -> Path:
    """``<cache>/energy_reference``, with ``<cache>`` the FMU's cache directory."""
    from ..fmu import _cache_dir

    return _cache_dir() / "energy_reference"


@lru_cache(maxsize=1)
def _equations_digest() -> str:
    """SHA-256 of the equations' source: a changed model must not reuse cached optima."""
    from .. import equations

    return hashlib.sha256(Path(equations.__file__).read_bytes()).hexdigest()


def _cache_key(settings: dict[str, Any]) -> str:
    payload = {
        "settings": settings,
        "formulation": FORMULATION_VERSION,
        "equations": _equations_digest(),
        "casadi": _casadi().__version__,
    }
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _cache_read(key: str) -> dict[str, Any] | None:
    path = cache_directory() / f"{key}.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # missing, or unreadable: solve again (and overwrite)


def _cache_write(key: str, data: dict[str, Any]) -> None:
    directory = cache_directory()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        # A temporary file in the same directory, then an atomic rename: a parallel reader
        # sees either no file or a complete one.
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{key}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                json.dump(_jsonable(data), handle)
            os.replace(tmp, directory / f"{key}.json")
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:  # a read-only cache costs time, not correctness
        warnings.warn(f"energy reference not cached: {exc}", RuntimeWarning, stacklevel=3)


def _jsonable(value: Any) -> Any:
    """JSON has no NaN/inf: they are stored as strings and restored by :func:`_unjson`."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    return value


def _unjson(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _unjson(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_unjson(v) for v in value]
    if value in ("nan", "inf", "-inf"):
        return float(value)
    return value


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


def _settings(
    params: RobotParameters,
    target_dx: float,
    start_state: ArrayLike | None,
    duration: float,
    sample_time: float,
    objective: str,
    success_distance_m: float,
    success_speed_m_s: float,
    capture_tolerance: float,
    tau_max: float | None,
    arm_time: float,
    substeps: int,
) -> dict[str, Any]:
    """Validate the inputs and collect them (the cache key and ``EnergyReference.settings``)."""
    if not isinstance(params, RobotParameters):
        raise ValueError(f"params must be RobotParameters, got {type(params).__name__}")
    if objective not in ("energy", "torque_squared"):
        raise ValueError(f"objective must be 'energy' or 'torque_squared', got {objective!r}")
    target_dx = float(target_dx)
    reach = 2.0 * params.l
    if not (math.isfinite(target_dx) and 0.0 < target_dx <= reach * (1.0 + 1e-12)):
        raise ValueError(f"target_dx={target_dx} m must lie in (0, 2 l = {reach} m]")
    duration = _check_positive("duration", duration)
    sample_time = _check_positive("sample_time", sample_time)
    steps = round(duration / sample_time)
    if steps < 2 or abs(steps * sample_time - duration) > 1e-9 * duration:
        raise ValueError(
            f"duration={duration} s must be a multiple (>= 2) of sample_time={sample_time} s"
        )
    for name, value in (
        ("success_distance_m", success_distance_m),
        ("success_speed_m_s", success_speed_m_s),
        ("capture_tolerance", capture_tolerance),
    ):
        _check_positive(name, value)
    if capture_tolerance >= success_distance_m:
        raise ValueError(
            f"capture_tolerance={capture_tolerance} m must be below "
            f"success_distance_m={success_distance_m} m"
        )
    tau = params.tau_max if tau_max is None else _check_positive("tau_max", tau_max)
    arm_time = float(arm_time)
    if not (math.isfinite(arm_time) and sample_time <= arm_time < duration):
        raise ValueError(
            f"arm_time={arm_time} s must lie in [sample_time, duration) = "
            f"[{sample_time}, {duration})"
        )
    if not (isinstance(substeps, int | np.integer) and substeps >= 1):
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    if start_state is None:
        x0 = model.rungs_start_state(target_dx, params)
    else:
        x0 = np.asarray(start_state, dtype=float)
        if x0.shape != (6,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"start_state must be 6 finite numbers, got shape {x0.shape}")
    return {
        "params": params.as_dict(),
        "target_dx": target_dx,
        "start_state": [float(v) for v in x0],
        "duration": duration,
        "sample_time": sample_time,
        "steps": int(steps),
        "objective": objective,
        "success_distance_m": float(success_distance_m),
        "success_speed_m_s": float(success_speed_m_s),
        "capture_tolerance": float(capture_tolerance),
        "tau_max": float(tau),
        "arm_time": arm_time,
        "substeps": int(substeps),
        "energy_regularisation": ENERGY_REGULARISATION,
        "ipopt": dict(IPOPT_OPTIONS),
    }


# --------------------------------------------------------------------------- the NLP


def _free_swing(
    x0: NDArray, steps: int, h: float, substeps: int, p: Sequence[float], target_dx: float
) -> NDArray:
    """The first initial guess, shape (steps + 1, 6): the free swing (u = 0), time-scaled.

    The free swing is rolled out with RK4 for up to 2 s and cut at its closest approach to
    the target; that piece is stretched or compressed in time onto the problem's duration
    (angles resampled, rates scaled by the time factor). A fixed duration other than the free
    swing's own then starts from a path that ends near the target instead of one that has
    swung past it (from the unscaled free swing, durations of 1.3-1.4 s at 2 l failed).
    """
    step = casadi_rk4_step(h, substeps)
    params = RobotParameters(*p)
    horizon = max(steps, int(round(2.0 / h)))
    free = np.empty((horizon + 1, 6))
    free[0] = x0
    for k in range(horizon):
        free[k + 1] = np.asarray(step(free[k], 0.0, p)).ravel()
    grip = model.gripper_position(free[:, :3].T, params)
    distance = np.hypot(grip[0] - target_dx, grip[1])
    k_best = max(int(np.argmin(distance[2:])) + 2, 2)  # not the start (at 2 l on the line)
    scale = k_best / steps  # free-swing time per problem time
    source = np.linspace(0.0, k_best, steps + 1)
    states = np.column_stack(
        [np.interp(source, np.arange(horizon + 1), free[:, i]) for i in range(6)]
    )
    states[:, 3:] *= scale
    # Keep the guess inside the joint bounds (the free swing may leave them).
    states[:, :3] = np.clip(states[:, :3], -math.pi, math.pi)
    return states


@lru_cache(maxsize=16)
def _nlp_solver(steps: int, h: float, substeps: int, energy_objective: bool, k_arm: int):
    """IPOPT solver of the transfer NLP on one grid, built once per process and grid.

    The plant and the target are NLP parameters (``p`` = physical parameters + target_dx),
    the start state and every tolerance enter through the bounds, so one solver serves all
    plants, spacings and criteria of the same grid. The NLP is an MX graph over the mapped
    SX step function: CasADi differentiates one RK4 step, not ``steps`` copies of it, and
    builds the solver in ~1.5 s (writing the NLP in SX directly took ~5 s).

    Returns ``(solver, layout)`` with ``layout`` the sizes of the variable and constraint
    blocks (see :func:`_bounds`).
    """
    ca = _casadi()
    n = steps
    step = casadi_rk4_step(h, substeps)
    gripper = _casadi_model()[1]
    X = ca.MX.sym("X", 6, n + 1)  # noqa: N806 - the usual names of an OCP
    U = ca.MX.sym("U", 1, n)  # noqa: N806
    S = ca.MX.sym("S", 4, n if energy_objective else 0)  # noqa: N806
    P = ca.MX.sym("P", 9)  # noqa: N806 - m1, m2, m3, l, g, fv1..3, target_dx
    phys = ca.repmat(P[:8], 1, n)
    defects = step.map(n)(X[:, :n], U, phys) - X[:, 1:]
    grip = gripper.map(n + 1)(X, ca.repmat(P[:8], 1, n + 1))  # 4 x (n + 1)
    end = grip[:, n]
    terminal = ca.vertcat(
        end[1],  # at the capture height
        (end[0] - P[8]) ** 2 + end[1] ** 2,  # squared distance to the target
        end[2] ** 2 + end[3] ** 2,  # squared speed
        end[3],  # moving up through the capture height
    )
    g = [ca.vec(defects), grip[1, 1:n].T, terminal]
    u_squared = h * ca.sumsqr(U)
    if energy_objective:
        # u w2 at both ends of each step = p+ - p- (the trapezoid of |u w2| with u held).
        g.append(
            ca.vec(
                ca.vertcat(U * X[4, :n] - (S[0, :] - S[1, :]), U * X[4, 1:] - (S[2, :] - S[3, :]))
            )
        )
        cost = 0.5 * h * ca.sum1(ca.sum2(S)) + ENERGY_REGULARISATION * u_squared
    else:
        cost = u_squared
    w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(S))
    nlp = {"x": w, "f": cost, "g": ca.vertcat(*g), "p": P}
    # expand: evaluate the NLP as one SX graph (IPOPT's evaluations ~2-3x faster than MX's).
    options = {"ipopt": dict(IPOPT_OPTIONS), "print_time": False, "expand": True}
    solver = ca.nlpsol("energy_reference", "ipopt", nlp, options)
    return solver, {
        "n": n,
        "k_arm": k_arm,
        "slacks": S.numel(),
        "power": 2 * n if energy_objective else 0,
    }


def _bounds(settings: dict[str, Any], layout: dict[str, int]):
    """(lbx, ubx, lbg, ubg) of the NLP of :func:`_nlp_solver` for ``settings``."""
    n, k_arm = layout["n"], layout["k_arm"]
    cap, tau = settings["capture_tolerance"], settings["tau_max"]
    lbx_x = np.tile([-math.pi] * 3 + [-math.inf] * 3, (n + 1, 1))
    ubx_x = np.tile([math.pi] * 3 + [math.inf] * 3, (n + 1, 1))
    lbx_x[0] = ubx_x[0] = settings["start_state"]  # the start is fixed
    lbx = np.concatenate([lbx_x.ravel(), np.full(n, -tau), np.zeros(layout["slacks"])])
    ubx = np.concatenate([ubx_x.ravel(), np.full(n, tau), np.full(layout["slacks"], math.inf)])
    # Gripper height at samples 1..n-1: never above the line, armed at k_arm (2 cap below),
    # below the capture height from then on (else the FMU would grasp early).
    k = np.arange(1, n)
    y_upper = np.where(k < k_arm, 0.0, -cap)
    y_upper[k == k_arm] = -2.0 * cap
    lbg = np.concatenate(
        [
            np.zeros(6 * n),
            np.full(n - 1, -math.inf),
            [-cap, -math.inf, -math.inf, 0.0],
            np.zeros(layout["power"]),
        ]
    )
    ubg = np.concatenate(
        [
            np.zeros(6 * n),
            y_upper,
            [
                -cap,
                settings["success_distance_m"] ** 2,
                settings["success_speed_m_s"] ** 2,
                math.inf,
            ],
            np.zeros(layout["power"]),
        ]
    )
    return lbx, ubx, lbg, ubg


def _solve(
    settings: dict[str, Any],
    guess_states: NDArray,
    guess_torque: NDArray,
) -> EnergyReference:
    """Solve the NLP of :func:`minimum_energy_transfer` for ``settings`` from a guess."""
    params = RobotParameters(**settings["params"])
    n, h = settings["steps"], settings["sample_time"]
    tau = settings["tau_max"]
    energy_objective = settings["objective"] == "energy"
    k_arm = int(round(settings["arm_time"] / h))
    solver, layout = _nlp_solver(n, h, settings["substeps"], energy_objective, k_arm)
    lbx, ubx, lbg, ubg = _bounds(settings, layout)

    guess_states = np.array(guess_states, dtype=float)
    guess_states[0] = settings["start_state"]
    guess_states[:, :3] = np.clip(guess_states[:, :3], -math.pi, math.pi)
    guess_torque = np.clip(np.asarray(guess_torque, dtype=float), -tau, tau)
    guess = [guess_states.ravel(), guess_torque]
    if energy_objective:
        a = guess_torque * guess_states[:-1, 4]
        b = guess_torque * guess_states[1:, 4]
        # Slightly inside the bounds, as an interior-point method wants its start.
        slack = (
            np.stack([np.maximum(a, 0), np.maximum(-a, 0), np.maximum(b, 0), np.maximum(-b, 0)])
            + 1e-6
        )
        guess.append(slack.T.ravel())
    w0 = np.concatenate(guess)

    start = time.perf_counter()
    sol = solver(
        x0=w0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=[*params.physical, settings["target_dx"]]
    )
    wall = time.perf_counter() - start
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    iterations = int(stats.get("iter_count", -1))

    w_opt = np.asarray(sol["x"]).ravel()
    g_opt = np.asarray(sol["g"]).ravel()
    violation = float(
        np.max(np.concatenate([lbg - g_opt, g_opt - ubg, lbx - w_opt, w_opt - ubx, [0.0]]))
    )
    states = w_opt[: 6 * (n + 1)].reshape(n + 1, 6)
    torque = w_opt[6 * (n + 1) : 6 * (n + 1) + n]
    converged = status in _SUCCESS_STATUSES and violation <= 1e-6
    message = (
        ""
        if converged
        else (
            f"IPOPT: {status}, constraint violation {violation:.2e} after {iterations} iterations"
        )
    )
    return _result(
        settings, states, torque, status, iterations, wall, converged, violation, message
    )


def _result(
    settings: dict[str, Any],
    states: NDArray,
    torque: NDArray,
    status: str,
    iterations: int,
    wall: float,
    converged: bool,
    violation: float,
    message: str,
) -> EnergyReference:
    params = RobotParameters(**settings["params"])
    h = settings["sample_time"]
    w2 = states[:, 4]
    energy = float(np.sum(0.5 * h * (np.abs(torque * w2[:-1]) + np.abs(torque * w2[1:]))))
    end = states[-1]
    pos = model.gripper_position(end[:3], params)
    vel = model.gripper_velocity(end, params)
    return EnergyReference(
        objective=settings["objective"],
        converged=bool(converged),
        energy_J=energy,
        torque_squared_N2m2s=float(h * np.sum(torque**2)),
        peak_torque_Nm=float(np.max(np.abs(torque))),
        torque=torque,
        times=h * np.arange(settings["steps"] + 1),
        states=states,
        final_distance_m=float(math.hypot(pos[0] - settings["target_dx"], pos[1])),
        final_speed_m_s=float(math.hypot(vel[0], vel[1])),
        final_gripper_position=(float(pos[0]), float(pos[1])),
        final_gripper_velocity=(float(vel[0]), float(vel[1])),
        max_constraint_violation=float(violation),
        status=status,
        iterations=iterations,
        wall_time_s=float(wall),
        cached=False,
        settings=settings,
        message=message,
    )


# --------------------------------------------------------------------------- public API


def minimum_energy_transfer(
    params: RobotParameters,
    target_dx: float,
    *,
    start_state: ArrayLike | None = None,
    duration: float = 1.0,
    sample_time: float = 0.01,
    objective: Objective = "energy",
    success_distance_m: float = 0.01,
    success_speed_m_s: float = 0.1,
    capture_tolerance: float = 1e-3,
    tau_max: float | None = None,
    arm_time: float = 0.03,
    substeps: int = 1,
    initial_guess: EnergyReference | None = None,
    use_cache: bool = True,
) -> EnergyReference:
    """The optimal torque history of one transfer to the rung ``target_dx`` ahead.

    See the module docstring for the formulation. With ``objective="energy"`` and no
    ``initial_guess``, the ``torque_squared`` problem is solved first (or read from the cache)
    and warm-starts the energy one.

    Parameters
    ----------
    params : RobotParameters
        The plant (masses kg, length m, friction N m s/rad).
    target_dx : float
        Position of the target rung on the line, m, in (0, 2 l].
    start_state : array of 6, optional
        Start (rad, rad/s); default the two-rung pose at rest for the spacing ``target_dx``.
    duration : float
        Fixed time of the transfer, s: the grasp criterion holds at this time.
    sample_time : float
        Shooting interval and torque hold time, s; ``duration`` must be a multiple of it.
    objective : {"energy", "torque_squared"}
        Minimise the motor energy (trapezoid of |u omega2|, + ``ENERGY_REGULARISATION``
        times sum h u^2) or sum h u^2.
    success_distance_m, success_speed_m_s : float
        Grasp criterion at the end: ``hypot(x - target_dx, y)`` in m, gripper speed in m/s.
    capture_tolerance : float
        Capture height below the line, m (the FMU's parameter).
    tau_max : float, optional
        Torque bound, N m; default ``params.tau_max``.
    arm_time : float
        Time by which the gripper must be ``2 capture_tolerance`` below the line (armed), s;
        from then until the end it stays below the capture height.
    substeps : int
        RK4 steps per sample.
    initial_guess : EnergyReference, optional
        A solution on the same grid to start from (else the free swing, see above).
    use_cache : bool
        Read and write the disk cache.

    Returns
    -------
    EnergyReference
        Check ``converged`` before using the numbers.

    Raises
    ------
    ValueError
        On invalid arguments (the message names the argument).
    """
    settings = _settings(
        params,
        target_dx,
        start_state,
        duration,
        sample_time,
        objective,
        success_distance_m,
        success_speed_m_s,
        capture_tolerance,
        tau_max,
        arm_time,
        substeps,
    )
    key = _cache_key(settings)
    if use_cache and initial_guess is None:
        data = _cache_read(key)
        if data is not None:
            try:
                return EnergyReference.from_json(_unjson(data), cached=True)
            except (KeyError, TypeError, ValueError):
                pass  # a stale or damaged file: solve again and overwrite it
    if initial_guess is not None:
        if initial_guess.states.shape != (settings["steps"] + 1, 6):
            raise ValueError(
                f"initial_guess has {initial_guess.states.shape[0] - 1} steps, "
                f"the problem {settings['steps']}"
            )
        guess_states, guess_torque = initial_guess.states, initial_guess.torque
    elif objective == "energy":
        warm = minimum_energy_transfer(
            params,
            target_dx,
            start_state=settings["start_state"],
            duration=duration,
            sample_time=sample_time,
            objective="torque_squared",
            success_distance_m=success_distance_m,
            success_speed_m_s=success_speed_m_s,
            capture_tolerance=capture_tolerance,
            tau_max=tau_max,
            arm_time=arm_time,
            substeps=substeps,
            use_cache=use_cache,
        )
        guess_states, guess_torque = warm.states, warm.torque
    else:
        guess_states = _free_swing(
            np.asarray(settings["start_state"]),
            settings["steps"],
            settings["sample_time"],
            settings["substeps"],
            params.physical,
            settings["target_dx"],
        )
        guess_torque = np.zeros(settings["steps"])
    result = _solve(settings, guess_states, guess_torque)
    if use_cache:
        _cache_write(key, result.to_json())
    return result


def minimum_energy_over_durations(
    params: RobotParameters,
    target_dx: float,
    durations: Sequence[float] = (0.8, 0.9, 1.0, 1.1, 1.2),
    **kwargs: Any,
) -> EnergyReference | None:
    """The least-energy converged transfer over a few fixed durations (a coarse free time).

    Parameters
    ----------
    params, target_dx, **kwargs
        As for :func:`minimum_energy_transfer` (``duration`` is taken from ``durations``).
    durations : sequence of float
        Durations to try, s.

    Returns
    -------
    EnergyReference or None
        The converged solution of least ``energy_J``; None when none converged.
    """
    if "duration" in kwargs:
        raise ValueError("duration: pass durations=... to minimum_energy_over_durations")
    best: EnergyReference | None = None
    for duration in durations:
        result = minimum_energy_transfer(params, target_dx, duration=duration, **kwargs)
        if result.converged and (best is None or result.energy_J < best.energy_J):
            best = result
    return best


def reference_metrics(
    params: RobotParameters,
    target_dx: float,
    *,
    start_state: ArrayLike | None = None,
    durations: Sequence[float] = (1.0,),
    **kwargs: Any,
) -> dict[str, Any]:
    """The reference for metrics.json: ``energy_reference_J`` and how it was obtained.

    Solves (or reads from the cache) both objectives at each duration and keeps the
    converged solution of least energy (the energy objective's, unless it failed). For a
    run's first transfer from the two-rung start, ``metrics.update(reference_metrics(plant,
    target_dx))`` with the plant's parameters; a later transfer starts where the previous
    grasp left the robot, so pass that state (in the new support frame) as ``start_state``.

    Parameters
    ----------
    params, target_dx, start_state, **kwargs
        As for :func:`minimum_energy_transfer`.
    durations : sequence of float
        Fixed durations to try, s (default the 1.0 s of the module docstring's table).

    Returns
    -------
    dict
        ``energy_reference_J`` (J, NaN if nothing converged) and ``energy_reference``: a
        dictionary with the objective, duration, peak torque, final distance and speed,
        IPOPT status and time, and ``reason`` (why the energy is NaN, else ``""``).
    """
    best: EnergyReference | None = None
    failures: list[str] = []
    for duration in durations:
        for objective in ("torque_squared", "energy"):
            result = minimum_energy_transfer(
                params,
                target_dx,
                start_state=start_state,
                duration=duration,
                objective=objective,
                **kwargs,
            )
            if not result.converged:
                failures.append(f"{objective} at {duration} s: {result.message}")
            elif best is None or result.energy_J < best.energy_J:
                best = result
    if best is None:
        reason = "no converged solution (" + "; ".join(failures) + ")"
        return {"energy_reference_J": math.nan, "energy_reference": {"reason": reason}}
    return {
        "energy_reference_J": best.energy_J,
        "energy_reference": {
            "method": "CasADi + IPOPT, RK4 multiple shooting, fixed duration",
            "objective": best.objective,
            "duration_s": best.settings["duration"],
            "sample_time_s": best.settings["sample_time"],
            "start_state": best.settings["start_state"],
            "peak_torque_Nm": best.peak_torque_Nm,
            "torque_squared_N2m2s": best.torque_squared_N2m2s,
            "final_distance_m": best.final_distance_m,
            "final_speed_m_s": best.final_speed_m_s,
            "ipopt_status": best.status,
            "ipopt_wall_time_s": best.wall_time_s,
            "reason": "",
        },
    }


def reference_energy_J(  # noqa: N802 - J is the unit
    params: RobotParameters,
    target_dx: float,
    **kwargs: Any,
) -> float:
    """Energy of the best converged reference transfer, J, or NaN (with a warning why).

    Takes the arguments of :func:`reference_metrics`.
    """
    metrics = reference_metrics(params, target_dx, **kwargs)
    value = float(metrics["energy_reference_J"])
    if not math.isfinite(value):
        warnings.warn(
            f"energy reference: {metrics['energy_reference']['reason']}",
            RuntimeWarning,
            stacklevel=2,
        )
    return value
