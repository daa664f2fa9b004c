"""Three linearizations of the plant compared along a trajectory.

1. *analytic*: the Jacobians of the Python model (:func:`brachiation_cosim.model.linearize`,
   chain rule through the generated partial derivatives);
2. *directional*: the FMU's own ``fmi2GetDirectionalDerivative`` in Model Exchange, one call
   per seed direction (each state and the input);
3. *finite differences*: central differences of the FMU's ``fmi2GetDerivatives``.

Central-difference step: ``h_i = eps^(1/3) * max(|z_i|, 1)`` (about 6e-6 rad, rad/s or N m),
which balances the truncation error ``h^2 f'''/6`` against the rounding error ``eps f / h``:
both are of order ``eps^(2/3)``, about 4e-11 relative, far below the 1e-6 the comparison asks.

Disagreement metric: at each sample, ``max |J_a - J_b| / max(max |J_a|, tiny)`` over the entries
of ``[f_x, f_u]`` (one relative number per sample and pair), then the maximum over samples.
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import FMUError
from ..model import STATE_NAMES, RobotParameters, linearize, state_derivative
from .trajectory import Trajectory

__all__ = [
    "STATE_NAMES",
    "FD_RELATIVE_STEP",
    "FmuLinearizer",
    "central_differences",
    "relative_disagreement",
    "LinearizationComparison",
    "compare_linearizations",
]

PARAMETER_NAMES = ("m1", "m2", "m3", "l", "g", "fv1", "fv2", "fv3", "tau_max")
FD_RELATIVE_STEP = np.finfo(float).eps ** (1 / 3)


def central_differences(function, x: ArrayLike, u: float) -> tuple[NDArray, NDArray]:
    """Central differences of ``function(x, u) -> xdot`` in x and u.

    Returns ``(f_x, f_u)`` of shapes (6, 6) and (6, 1), step as in the module docstring.
    """
    x = np.asarray(x, dtype=float)
    point = np.concatenate([x, [u]])
    columns = []
    for i in range(point.size):
        step = FD_RELATIVE_STEP * max(abs(point[i]), 1.0)
        plus, minus = point.copy(), point.copy()
        plus[i] += step
        minus[i] -= step
        # (plus - minus) is the step actually taken in floating point, not the nominal one.
        delta = plus[i] - minus[i]
        forward = np.asarray(function(plus[:-1], plus[-1]))
        backward = np.asarray(function(minus[:-1], minus[-1]))
        columns.append((forward - backward) / delta)
    jacobian = np.stack(columns, axis=1)
    return jacobian[:, :-1], jacobian[:, -1:]


class FmuLinearizer:
    """The FMU's Model Exchange interface, opened once, as a derivative/Jacobian evaluator.

    Use as a context manager. Value references are looked up by name in the model
    description (states ``theta1..3``, ``omega1..3``, their derivatives, input ``u``,
    parameters ``m1 m2 m3 l g fv1 fv2 fv3 tau_max``); the parameters are set before
    initialization.

    Parameters
    ----------
    fmu_path : path
        BrachiationRobot.fmu (FMI 2.0 with Model Exchange and providesDirectionalDerivative).
    params : RobotParameters
    """

    def __init__(self, fmu_path: str | Path, params: RobotParameters) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Model

        self.fmu_path = Path(fmu_path)
        if not self.fmu_path.is_file():
            raise FMUError(f"{self.fmu_path}: no such FMU")
        description = read_model_description(str(self.fmu_path))
        if description.modelExchange is None:
            raise FMUError(f"{self.fmu_path}: the FMU has no Model Exchange interface")
        self.provides_directional = bool(
            getattr(description.modelExchange, "providesDirectionalDerivative", False)
        )
        by_name = {variable.name: variable for variable in description.modelVariables}
        missing = [n for n in (*STATE_NAMES, "u", *PARAMETER_NAMES) if n not in by_name]
        if missing:
            raise FMUError(f"{self.fmu_path}: model variables missing: {', '.join(missing)}")
        # The order of the continuous states is the order of <Derivatives>.
        derivative_of = {d.variable.derivative.name: d.variable for d in description.derivatives}
        self.fmu_state_order = [d.variable.derivative.name for d in description.derivatives]
        if sorted(self.fmu_state_order) != sorted(STATE_NAMES):
            raise FMUError(f"{self.fmu_path}: unexpected states {self.fmu_state_order}")
        self._perm = np.array([self.fmu_state_order.index(n) for n in STATE_NAMES])
        self.state_refs = [by_name[n].valueReference for n in STATE_NAMES]
        self.derivative_refs = [derivative_of[n].valueReference for n in STATE_NAMES]
        self.input_ref = by_name["u"].valueReference
        self._tmp = tempfile.mkdtemp(prefix="brachiation_analysis_")
        unzipped = extract(str(self.fmu_path), unzipdir=self._tmp)
        self._fmu = FMU2Model(
            guid=description.guid,
            unzipDirectory=unzipped,
            modelIdentifier=description.modelExchange.modelIdentifier,
            instanceName="analysis",
        )
        self._fmu.instantiate()
        self._fmu.setupExperiment(startTime=0.0)
        values = params.as_dict()
        self._fmu.setReal(
            [by_name[n].valueReference for n in PARAMETER_NAMES],
            [float(values[n]) for n in PARAMETER_NAMES],
        )
        self._fmu.enterInitializationMode()
        self._fmu.exitInitializationMode()
        # No events in this model, but the ME state machine wants the event iteration done.
        while True:
            info = self._fmu.newDiscreteStates()
            if not info[0]:  # newDiscreteStatesNeeded
                break
        self._fmu.enterContinuousTimeMode()
        self._x = np.zeros(6)
        self._dx = np.zeros(6)
        self._pointer = ctypes.POINTER(ctypes.c_double)

    def _set(self, x: NDArray, u: float) -> None:
        self._x[self._perm] = x
        self._fmu.setContinuousStates(self._x.ctypes.data_as(self._pointer), 6)
        self._fmu.setReal([self.input_ref], [float(u)])

    def derivatives(self, x: ArrayLike, u: float) -> NDArray:
        """``fmi2GetDerivatives`` at (x, u), reordered to theta1..3, omega1..3."""
        self._set(np.asarray(x, dtype=float), u)
        self._fmu.getDerivatives(self._dx.ctypes.data_as(self._pointer), 6)
        return self._dx[self._perm].copy()

    def directional(self, x: ArrayLike, u: float) -> tuple[NDArray, NDArray]:
        """``(f_x, f_u)`` from ``fmi2GetDirectionalDerivative``, one seed per column."""
        if not self.provides_directional:
            raise FMUError(f"{self.fmu_path}: providesDirectionalDerivative is false")
        self._set(np.asarray(x, dtype=float), u)
        known = [*self.state_refs, self.input_ref]
        columns = []
        for i in range(len(known)):
            seed = [0.0] * len(known)
            seed[i] = 1.0
            columns.append(self._fmu.getDirectionalDerivative(self.derivative_refs, known, seed))
        jacobian = np.array(columns).T
        return jacobian[:, :6], jacobian[:, 6:]

    def finite_differences(self, x: ArrayLike, u: float) -> tuple[NDArray, NDArray]:
        """``(f_x, f_u)`` by :func:`central_differences` of :meth:`derivatives`."""
        return central_differences(self.derivatives, x, u)

    def close(self) -> None:
        try:
            self._fmu.terminate()
            self._fmu.freeInstance()
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> FmuLinearizer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def relative_disagreement(jac_a: tuple[NDArray, NDArray], jac_b: tuple[NDArray, NDArray]) -> float:
    """``max |[f_x, f_u]_a - [f_x, f_u]_b| / max |[f_x, f_u]_a|`` for one sample."""
    a = np.hstack(jac_a)
    b = np.hstack(jac_b)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), np.finfo(float).tiny))


@dataclass(frozen=True)
class LinearizationComparison:
    """Largest relative disagreement of each pair of linearizations over a trajectory.

    Attributes
    ----------
    methods : tuple of str
        The linearizations compared.
    max_disagreement : dict
        ``"a vs b" -> (largest relative disagreement, time of it in s)``.
    per_sample : dict
        ``"a vs b" -> ndarray`` of the per-sample relative disagreement.
    time : ndarray
        The sample times compared, s.
    note : str
        Which source the finite differences went through and why.
    """

    methods: tuple[str, ...]
    max_disagreement: dict[str, tuple[float, float]]
    per_sample: dict[str, NDArray]
    time: NDArray
    note: str

    def as_dict(self) -> dict:
        return {
            "methods": list(self.methods),
            "note": self.note,
            "samples_compared": int(len(self.time)),
            "max_relative_disagreement": {
                key: {"value": value, "time_s": when}
                for key, (value, when) in self.max_disagreement.items()
            },
        }


def compare_linearizations(
    trajectory: Trajectory,
    params: RobotParameters,
    fmu_path: str | Path | None = None,
    max_samples: int = 100,
) -> LinearizationComparison:
    """Compare the analytic, FMU-directional and FMU finite-difference Jacobians.

    Parameters
    ----------
    trajectory : Trajectory
    params : RobotParameters
        Parameters of both the Python model and the FMU (set before its initialization).
    fmu_path : path or None
        The FMU; without one only the analytic Jacobians and central differences of the
        Python model are compared (and the note says so).
    max_samples : int
        At most this many samples, evenly spread over the trajectory (each costs 7
        directional-derivative calls and 14 derivative calls; 100 keeps it well under a second).
    """
    count = min(max_samples, len(trajectory))
    indices = np.unique(np.linspace(0, len(trajectory) - 1, count).round().astype(int))
    results: dict[str, list[tuple[NDArray, NDArray]]] = {}
    analytic = []
    for index in indices:
        p = trajectory.parameters_at(index, params)
        _, f_x, f_u = linearize(trajectory.states[index], trajectory.inputs[index], p)
        analytic.append((f_x, f_u))
    results["analytic"] = analytic
    if fmu_path is not None:
        directional, differences = [], []
        # One FMU instance per parameter set (the support arm can change the labelling).
        arms = sorted({int(trajectory.support_arm[i]) for i in indices})
        by_arm: dict[int, dict[int, tuple]] = {}
        for arm in arms:
            chosen = [i for i in indices if int(trajectory.support_arm[i]) == arm]
            with FmuLinearizer(fmu_path, trajectory.parameters_at(chosen[0], params)) as fmu:
                by_arm[arm] = {
                    i: (
                        fmu.directional(trajectory.states[i], trajectory.inputs[i]),
                        fmu.finite_differences(trajectory.states[i], trajectory.inputs[i]),
                    )
                    for i in chosen
                }
        for index in indices:
            d, fd = by_arm[int(trajectory.support_arm[index])][int(index)]
            directional.append(d)
            differences.append(fd)
        results["FMU directional"] = directional
        results["FMU central differences"] = differences
        note = "finite differences through the FMU's fmi2GetDerivatives"
    else:
        differences = []
        for index in indices:
            p = trajectory.parameters_at(index, params)
            differences.append(
                central_differences(
                    lambda x, u, p=p: state_derivative(x, u, p),
                    trajectory.states[index],
                    trajectory.inputs[index],
                )
            )
        results["Python-model central differences"] = differences
        note = "no FMU given: finite differences through the Python model instead"
    methods = tuple(results)
    per_sample, worst = {}, {}
    for a_i in range(len(methods)):
        for b_i in range(a_i + 1, len(methods)):
            a, b = methods[a_i], methods[b_i]
            pairs = zip(results[a], results[b], strict=True)
            values = np.array([relative_disagreement(ja, jb) for ja, jb in pairs])
            key = f"{a} vs {b}"
            per_sample[key] = values
            where = int(np.argmax(values))
            worst[key] = (float(values[where]), float(trajectory.time[indices[where]]))
    return LinearizationComparison(methods, worst, per_sample, trajectory.time[indices], note)
