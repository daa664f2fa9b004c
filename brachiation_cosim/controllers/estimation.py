"""Learning the plant in the loop: a Kalman estimate of the robot's physical parameters.

The controller's model differs from the plant in its masses, its link length and its
friction. All three can be seen in the measured motion: over a window of ``window`` samples
the model, started from the measured state at the window's start and driven by the torques
actually applied, predicts the measured state at its end; the prediction error is, to first
order, linear in the parameter error. :class:`ParameterEstimator` treats the parameters as
constant random variables with a Gaussian prior (:data:`PRIOR_STD_FRACTION`, the spread the
project's robustness campaigns draw from) and updates them with each window's prediction
error as a linear measurement (an extended Kalman filter on a constant state), the
Jacobians by forward differences through the same RK4 rollout the controller plans with.
The windows do not overlap, so their measurement errors are independent.

The link length matters most for the grasp: the controller measures joint angles only, and
with an arm 2 % longer than its model the gripper closes ~2 cm from where the model puts it.
Its dynamic signature (the pendulum rates scale as sqrt(g / l)) makes it observable.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from .. import model, native
from ..model import RobotParameters
from .discrete_model import rollout_with_feedback

__all__ = [
    "ESTIMATED_PARAMETERS", "PRIOR_STD_FRACTION", "JointEstimator", "ParameterEstimator",
    "parameter_prior",
]

#: The parameters estimated, in the order of the estimate vector.
ESTIMATED_PARAMETERS = ("m1", "m2", "m3", "l", "fv1", "fv2", "fv3")
#: Prior standard deviation of each parameter, as a fraction of its nominal value: masses
#: within +-10 % (uniform: std 5.8 %), length within +-5 % (2.9 %), friction from 0 to 3
#: times the nominal (std 87 % of the nominal, taken as 100 %).
PRIOR_STD_FRACTION = {"m1": 0.058, "m2": 0.058, "m3": 0.058, "l": 0.029, "fv1": 1.0,
                      "fv2": 1.0, "fv3": 1.0}
#: Each estimate stays within this factor of its nominal value (a guard against a poorly
#: excited window pushing a mass or the length to nonsense).
ESTIMATE_BOUNDS = (0.5, 4.0)
#: The order of ESTIMATED_PARAMETERS after a grasp: the holding and the free arm swap roles.
_SWAPPED = tuple(
    ESTIMATED_PARAMETERS.index({"m1": "m3", "m3": "m1", "fv1": "fv3", "fv3": "fv1"}.get(n, n))
    for n in ESTIMATED_PARAMETERS
)


def _swap_roles(estimator: ParameterEstimator | JointEstimator, offset: int) -> None:
    """Reorder an estimator's parameters (after ``offset`` leading states) for the arms'
    swapped roles: mean, covariance, prior scale and bounds."""
    swapped = np.array(_SWAPPED)
    order = np.r_[np.arange(offset), offset + swapped]
    estimator.mean = estimator.mean[order]
    estimator.covariance = estimator.covariance[np.ix_(order, order)]
    estimator._scale = estimator._scale[swapped]
    estimator._lower = estimator._lower[swapped]
    estimator._upper = estimator._upper[swapped]


#: Relative step of the forward differences of the prediction in the parameters.
DIFFERENCE_STEP = 1e-6
#: Where each estimated parameter sits in ``RobotParameters.physical``.
_PHYSICAL_INDEX = np.array(
    [model.PHYSICAL_NAMES.index(name) for name in ESTIMATED_PARAMETERS]
)


def parameter_prior(nominal: RobotParameters) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Prior of :data:`ESTIMATED_PARAMETERS` around ``nominal``: mean, standard deviation
    (:data:`PRIOR_STD_FRACTION`) and the bounds of the estimate (:data:`ESTIMATE_BOUNDS`;
    friction down to 0)."""
    values = np.array([getattr(nominal, name) for name in ESTIMATED_PARAMETERS])
    std = np.array([
        max(abs(v), 1e-3) * PRIOR_STD_FRACTION[name]
        for name, v in zip(ESTIMATED_PARAMETERS, values, strict=True)
    ])
    lower = ESTIMATE_BOUNDS[0] * np.maximum(values, 1e-3)
    upper = ESTIMATE_BOUNDS[1] * np.maximum(values, 1e-3)
    lower[4:] = 0.0  # friction may vanish
    return values, std, lower, upper


class ParameterEstimator:
    """Extended Kalman filter on the constant parameters (see the module docstring).

    Parameters
    ----------
    nominal : RobotParameters
        The model the controller starts from (the prior mean).
    sample_time : float
        T, s.
    window : int
        Samples per prediction window (>= 1).
    angle_std, rate_std : float
        Standard deviations of the measurement noise on the angles (rad) and rates (rad/s)
        that the filter assumes; floors keep the noise-free case well conditioned.
    """

    #: Smallest assumed noise on angles (rad) and rates (rad/s): the model's own RK4 error
    #: over a window is of this order.
    NOISE_FLOOR = (1e-6, 1e-4)

    def __init__(
        self,
        nominal: RobotParameters,
        sample_time: float,
        window: int = 10,
        angle_std: float = 1e-3,
        rate_std: float = 1e-2,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.nominal = nominal
        self.sample_time = float(sample_time)
        self.window = int(window)
        values, self._scale, self._lower, self._upper = parameter_prior(nominal)
        self.mean = values.copy()
        self.covariance = np.diag(self._scale**2)
        angle = max(angle_std, self.NOISE_FLOOR[0])
        rate = max(rate_std, self.NOISE_FLOOR[1])
        # Both ends of a window are measured: the error of the end, and that of the start
        # carried through the window (to first order the same size).
        self._noise = np.diag(2.0 * np.r_[np.full(3, angle**2), np.full(3, rate**2)])
        self.updates = 0
        self.samples = 0  # measurements observed
        #: The estimate after each update: time since the start (s), means and std.
        self.history: list[dict] = []
        self.restart()

    def swap_arms(self) -> None:
        """After a grasp: the arms swap roles (m1 with m3, fv1 with fv3); a new window."""
        _swap_roles(self, 0)
        self.restart()

    def restart(self) -> None:
        """Start a new window (after a grasp: the support frame changes)."""
        self._start: NDArray | None = None
        self._torques: list[float] = []

    def parameters(self) -> RobotParameters:
        """The current estimate as RobotParameters (the others as in the nominal model)."""
        values = dict(zip(ESTIMATED_PARAMETERS, self.mean.tolist(), strict=True))
        return replace(self.nominal, **values)

    def _predict(self, start: NDArray, torques: NDArray, values: NDArray) -> NDArray:
        params = replace(
            self.nominal, **dict(zip(ESTIMATED_PARAMETERS, values.tolist(), strict=True))
        )
        n = torques.size
        states, _ = rollout_with_feedback(
            start, np.zeros((6, n + 1)), torques, np.zeros((n, 1, 6)), self.sample_time,
            math.inf, params,
        )
        return states[:, -1]

    def observe(self, state: NDArray, applied_torque: float) -> bool:
        """Record a measurement and the torque applied over the step that follows it.

        Returns True when a window closed and the estimate was updated.
        """
        state = np.asarray(state, dtype=float)
        self.samples += 1
        if self._start is None:
            self._start = state.copy()
            self._torques = [float(applied_torque)]
            return False
        if len(self._torques) < self.window:
            self._torques.append(float(applied_torque))
            return False
        # The window ends here: this measurement closes it and opens the next.
        updated = self._update(self._start, np.array(self._torques), state)
        self._start = state.copy()
        self._torques = [float(applied_torque)]
        return updated

    def _update(self, start: NDArray, torques: NDArray, end: NDArray) -> bool:
        predicted = self._predict(start, torques, self.mean)
        residual = end - predicted
        if not np.all(np.isfinite(residual)):
            return False
        jacobian = np.empty((6, self.mean.size))
        for j in range(self.mean.size):
            step = DIFFERENCE_STEP * self._scale[j] / PRIOR_STD_FRACTION[ESTIMATED_PARAMETERS[j]]
            shifted = self.mean.copy()
            shifted[j] += step
            jacobian[:, j] = (self._predict(start, torques, shifted) - predicted) / step
        innovation_cov = jacobian @ self.covariance @ jacobian.T + self._noise
        gain = np.linalg.solve(innovation_cov, jacobian @ self.covariance).T
        self.mean = np.clip(self.mean + gain @ residual, self._lower, self._upper)
        self.covariance = (np.eye(self.mean.size) - gain @ jacobian) @ self.covariance
        self.covariance = 0.5 * (self.covariance + self.covariance.T)
        self.updates += 1
        self.history.append({
            "time_s": (self.samples - 1) * self.sample_time,
            "parameters": dict(zip(ESTIMATED_PARAMETERS, self.mean.tolist(), strict=True)),
            "std": self.standard_deviations(),
        })
        return True

    def standard_deviations(self) -> dict[str, float]:
        """The posterior standard deviation of each parameter."""
        return dict(
            zip(ESTIMATED_PARAMETERS, np.sqrt(np.diag(self.covariance)).tolist(), strict=True)
        )



@native.accelerated(native.joint_update)
def _joint_update(
    mean: NDArray,
    covariance: NDArray,
    measured: NDArray,
    torque: float,
    sample_time: float,
    nominal: RobotParameters,
    process: NDArray,
    measurement: NDArray,
    lower: NDArray,
    upper: NDArray,
    physical_index: NDArray,
    difference_step: float,
    held_torque: float = 0.0,
    held_time: float = 0.0,
) -> tuple[NDArray, NDArray]:
    """One prediction and correction of :class:`JointEstimator`'s filter: the new mean (13,)
    and covariance (13, 13).

    ``mean`` is (x, p): the joint state (rad, rad/s) and the parameters
    :data:`ESTIMATED_PARAMETERS` (their places in ``RobotParameters.physical``:
    ``physical_index``), the others those of ``nominal``. The model predicts x
    over ``sample_time`` s under ``torque`` (N m), after ``held_torque`` for the first
    ``held_time`` s if that is > 0 (a torque written when it was computed; all along if it
    is >= ``sample_time``), one RK4 step for each part: the mean torque over the sample is
    off by ~1e-4 rad per N m of change and ms of delay (measured). Its Jacobian in x is
    exact, in p forward differences of relative step ``difference_step``; ``process``
    (13, 13) is the noise added per sample. The measured state (6,) with noise
    ``measurement`` (6, 6) corrects both, the parameters clipped to ``[lower, upper]``.
    Runs as the C kernel :func:`brachiation_cosim.native.joint_update` when available (the
    same to rounding).
    """
    from .discrete_model import rk4_step_per_parameters, rk4_step_with_jacobians

    if held_time >= sample_time:  # held over the whole sample
        torque, held_time = held_torque, 0.0
    params = _estimated(nominal, mean[6:])
    x = mean[:6, None]
    u = np.array([float(torque)])
    split = held_time > 0.0
    jac = np.eye(13)
    if split:
        held, a_held, _ = rk4_step_with_jacobians(x, np.array([float(held_torque)]),
                                                  held_time, params)
        nxt, a_rest, _ = rk4_step_with_jacobians(held, u, sample_time - held_time, params)
        jac[:6, :6] = a_rest[0] @ a_held[0]
    else:
        nxt, a, _ = rk4_step_with_jacobians(x, u, sample_time, params)
        jac[:6, :6] = a[0]
    # The parameter columns by forward differences, all in one call: the first set is
    # the estimate itself, so that both ends of each difference round alike.
    steps = difference_step * np.maximum(np.abs(mean[6:]), 1e-2)
    sets = np.tile(np.asarray(params.physical, dtype=float), (1 + steps.size, 1))
    sets[1 + np.arange(steps.size), physical_index] += steps
    if split:
        held_ends = rk4_step_per_parameters(x[:, 0], float(held_torque), held_time, sets)
        ends = np.column_stack([
            rk4_step_per_parameters(held_ends[:, j], float(u[0]), sample_time - held_time,
                                    sets[j:j + 1])[:, 0]
            for j in range(sets.shape[0])
        ])
    else:
        ends = rk4_step_per_parameters(x[:, 0], float(u[0]), sample_time, sets)
    jac[:6, 6:] = (ends[:, 1:] - ends[:, :1]) / steps
    mean = np.r_[nxt[:, 0], mean[6:]]
    return _joint_correct(
        mean, jac @ covariance @ jac.T + process, measured, measurement, lower, upper
    )


def _joint_correct(
    mean: NDArray, cov: NDArray, measured: NDArray, measurement: NDArray, lower: NDArray,
    upper: NDArray,
) -> tuple[NDArray, NDArray]:
    """The correction of :class:`JointEstimator`'s filter by a measurement of the six
    states: the predicted ``mean`` (13,) and ``cov`` (13, 13) corrected by ``measured``
    (6,) with noise ``measurement`` (6, 6), the parameters clipped to ``[lower, upper]``."""
    innovation = measured - mean[:6]
    gain = np.linalg.solve(cov[:6, :6] + measurement, cov[:6, :]).T
    mean = mean + gain @ innovation
    mean[6:] = np.clip(mean[6:], lower, upper)
    cov = cov - gain @ cov[:6, :]
    return mean, 0.5 * (cov + cov.T)


def _estimated(nominal: RobotParameters, values: NDArray) -> RobotParameters:
    """``nominal`` with the filter's estimate of :data:`ESTIMATED_PARAMETERS` (its
    frictions may be negative: :meth:`RobotParameters.with_estimate`)."""
    return nominal.with_estimate(**dict(zip(ESTIMATED_PARAMETERS, values.tolist(), strict=True)))


@native.accelerated(native.through_grasp)
def _through_grasp(
    x: NDArray, torque: float, sample_time: float, params: RobotParameters,
    capture_time: float,
) -> NDArray:
    """The state at the end of a sample in which the free gripper was captured
    ``capture_time`` s into it, in the new support frame (rad, rad/s): the model (RK4,
    ``torque`` N m held) runs from ``x`` to the capture, the impact
    (:func:`model.grasp_transition`) maps the state into the new frame, and the model runs
    on for the rest of the sample. Runs as the C kernel
    :func:`brachiation_cosim.native.through_grasp` when available (the same to rounding):
    :meth:`JointEstimator.through_grasp` evaluates it ~18 times."""
    from .discrete_model import rk4_step_with_jacobians

    def step(state: NDArray, h: float, parameters: RobotParameters) -> NDArray:
        if h <= 0.0:
            return state
        return rk4_step_with_jacobians(state[:, None], np.array([torque]), h,
                                       parameters)[0][:, 0]

    after, new_params, _ = model.grasp_transition(step(x, capture_time, params), params)
    return step(after, sample_time - capture_time, new_params)


@native.accelerated(native.through_grasp_many)
def _through_grasp_many(
    x: NDArray, torque: float, sample_time: float, physicals: NDArray, capture_times: NDArray,
) -> NDArray:
    """:func:`_through_grasp` of k cases (states x (k, 6), models as ``physical`` rows
    (k, 8), capture times (k,)), the torque and sample time shared: shape (k, 6). Runs as
    the C kernel :func:`brachiation_cosim.native.through_grasp_many` (one call for the
    capture-time search, one for the Jacobian) when available."""
    out = np.empty((len(x), 6))
    for k, (state, physical, tau) in enumerate(zip(x, physicals, capture_times, strict=True)):
        params = RobotParameters().with_estimate(
            **dict(zip(model.PHYSICAL_NAMES, np.asarray(physical).tolist(), strict=True))
        )
        out[k] = _through_grasp.numpy(np.asarray(state, dtype=float), torque, sample_time,
                                      params, float(tau))
    return out


#: The parameters whose uncertainty :meth:`JointEstimator.through_grasp` carries through the
#: impact.
_IMPACT_PARAMETERS = ("m1", "m2", "m3", "l")
_IMPACT_INDEX = np.array([ESTIMATED_PARAMETERS.index(n) for n in _IMPACT_PARAMETERS])


@native.accelerated(native.joint_through_grasp)
def _joint_through_grasp(
    mean: NDArray,
    covariance: NDArray,
    measured: NDArray,
    torque: float,
    sample_time: float,
    nominal: RobotParameters,
    process: NDArray,
    measurement: NDArray,
    lower: NDArray,
    upper: NDArray,
    physical_index: NDArray,
    impact_index: NDArray,
    swapped: NDArray,
    difference_step: float,
) -> tuple[NDArray, NDArray]:
    """The arithmetic of :meth:`JointEstimator.through_grasp`: from the filter (``mean``,
    ``covariance``) before a sample with a grasp under ``torque``, the prediction through it
    (:func:`_through_grasp_many` under the estimate, ``nominal.physical`` with ``mean[6:]`` at
    ``physical_index``) at the capture time that fits ``measured`` best, its Jacobian by
    forward differences in the states and in the parameters at ``impact_index``, the
    parameters reordered by ``swapped`` (the arms' roles), and the correction by
    ``measured`` (:func:`_joint_correct`, the parameters within ``lower``, ``upper``, in the
    new order). Runs as the C kernel :func:`brachiation_cosim.native.joint_through_grasp`
    when available (the same to rounding)."""
    t = sample_time
    torque = float(torque)

    measured = np.asarray(measured, dtype=float)
    weights = 1.0 / np.diag(measurement)

    # The estimate as a model (``physical``), and each prediction through the grasp by
    # the batch: one kernel call per group of cases instead of one per case.
    estimate = np.array(nominal.physical)
    estimate[physical_index] = mean[6:]

    def predicted(states: NDArray, physicals: NDArray, taus: NDArray) -> NDArray:
        return _through_grasp_many(states, torque, t, physicals, taus)

    def misfits(taus: NDArray) -> NDArray:
        count = taus.size
        ends = predicted(np.repeat(mean[None, :6], count, axis=0),
                         np.repeat(estimate[None, :], count, axis=0), taus)
        seen.update(zip(taus.tolist(), ends, strict=True))
        errors = ends - measured
        errors[:, :3] -= 2.0 * math.pi * np.round(errors[:, :3] / (2.0 * math.pi))
        return (errors * errors) @ weights

    seen: dict[float, NDArray] = {}
    # The capture time within the sample: the one whose prediction fits the measurement
    # best. The impact changes the joints' accelerations, so the rates after it tell the
    # time (to a fraction of a millisecond); the filter's own height, a few tenths of a
    # millimetre off, could put the capture outside the sample. Over one sample the
    # prediction is nearly linear in that time and the misfit (a chi-square) a
    # parabola: fitted on four times, then on three around its minimum.
    grid = np.linspace(0.0, t, 4)
    tau, _ = _parabola_minimum(grid, misfits(grid), t)
    delta = 0.1 * t
    near = np.clip(np.array([tau - delta, tau, tau + delta]), 0.0, t)
    if near[0] == near[1] or near[1] == near[2]:  # at an end of the sample
        near = np.array([near[0], 0.5 * (near[0] + near[2]), near[2]])
    tau, curvature = _parabola_minimum(near, misfits(near), t)
    # That time's uncertainty (the misfit rises by 1 at one standard deviation), and the
    # prediction's sensitivity to it: the state after the grasp is no better known.
    tau_variance = min(1.0 / curvature if curvature > 0.0 else math.inf, (0.5 * t) ** 2)
    by_tau = (seen[float(near[2])] - seen[float(near[0])]) / (near[2] - near[0])
    # The prediction at that time and its Jacobian by forward differences in the state
    # and in the masses and the length (the impact's inertia); the frictions act over
    # one sample only and are left out. Row 0 is the centre, then one row per column.
    columns = (*range(6), *(6 + int(p) for p in impact_index))
    steps = np.r_[np.full(6, 1e-7), difference_step * np.maximum(np.abs(mean[6:]), 1e-2)]
    starts = np.repeat(mean[None, :6], len(columns) + 1, axis=0)
    models = np.repeat(estimate[None, :], len(columns) + 1, axis=0)
    for row, i in enumerate(columns, start=1):
        if i < 6:
            starts[row, i] += steps[i]
        else:
            moved = mean[6:].copy()
            moved[i - 6] += steps[i]
            models[row, physical_index] = moved
    ends = predicted(starts, models, np.full(len(columns) + 1, tau))
    centre = ends[0].copy()
    jac = np.eye(13)
    for row, i in enumerate(columns, start=1):
        jac[:6, i] = (ends[row] - centre) / steps[i]
    # The angles on the measurement's side of each 2 pi cut.
    centre[:3] += 2.0 * math.pi * np.round((measured[:3] - centre[:3]) / (2.0 * math.pi))
    predicted_mean = np.r_[centre, mean[6:]]
    predicted_covariance = jac @ covariance @ jac.T + process
    predicted_covariance[:6, :6] += tau_variance * np.outer(by_tau, by_tau)
    # The arms swap roles: the parameters in their new order.
    order = np.r_[np.arange(6), 6 + np.asarray(swapped)]
    return _joint_correct(
        predicted_mean[order], predicted_covariance[np.ix_(order, order)], measured,
        measurement, lower, upper,
    )


def _parabola_minimum(
    times: NDArray, costs: list[float], sample_time: float
) -> tuple[float, float]:
    """The minimum of the least-squares parabola a t^2 + b t + c through (``times``,
    ``costs``), kept within [0, ``sample_time``] (the least of the costs if it opens
    downwards), and its a."""
    # The normal equations of the 3 coefficients in the time centred on the points, in
    # plain floats (np.polyfit's SVD costs ~3x as much, on the sample after a grasp).
    ts = [float(v) for v in times]
    ys = [float(v) for v in costs]
    centre = sum(ts) / len(ts)
    d = [v - centre for v in ts]
    s1, s2 = sum(d), sum(v * v for v in d)
    s3, s4 = sum(v**3 for v in d), sum(v**4 for v in d)
    y0, y1 = sum(ys), sum(v * y for v, y in zip(d, ys, strict=True))
    y2 = sum(v * v * y for v, y in zip(d, ys, strict=True))
    # [[s4 s3 s2] [s3 s2 s1] [s2 s1 k]] (a, b, c) = (y2, y1, y0), by Cramer's rule.
    k = float(len(ts))
    det = s4 * (s2 * k - s1 * s1) - s3 * (s3 * k - s1 * s2) + s2 * (s3 * s1 - s2 * s2)
    a = (y2 * (s2 * k - s1 * s1) - s3 * (y1 * k - s1 * y0) + s2 * (y1 * s1 - s2 * y0)) / det
    b = (s4 * (y1 * k - s1 * y0) - y2 * (s3 * k - s1 * s2) + s2 * (s3 * y0 - y1 * s2)) / det
    # Back to the time itself: a (t - c)^2 + b (t - c) + ... has the slope b - 2 a c at 0.
    curvature, slope = a, b - 2.0 * a * centre
    if curvature <= 0.0:
        return ts[ys.index(min(ys))], curvature
    return min(max(-slope / (2.0 * curvature), 0.0), sample_time), curvature


class JointEstimator:
    """Extended Kalman filter of the state and the parameters together, from a known start.

    The augmented state is ``(x, p)``: the six joint states and the seven parameters of
    :data:`ESTIMATED_PARAMETERS`. Each sample the model (RK4 over the sample, the applied
    torque held) predicts x; the parameters are constant. Its Jacobian in x is exact
    (``rk4_step_with_jacobians``), in p forward differences. Every measurement of the six
    states corrects both. Unlike :class:`ParameterEstimator`, whose windows start from a
    measured (noisy) state, it uses the start the swing leaves from (at rest on the rungs,
    known) and every sample once, which is what the Cramér-Rao bound of
    :mod:`brachiation_cosim.analysis.capture_limits` assumes. Through a grasp it predicts
    across the impact and into the new support frame (:meth:`through_grasp`), so that the
    next swing starts with what the filter knew, not with one noisy measurement.

    Parameters
    ----------
    nominal : RobotParameters
        Prior mean of the parameters (prior spread :data:`PRIOR_STD_FRACTION`).
    sample_time : float
        T, s.
    angle_std, rate_std : float
        Measurement noise on the angles (rad) and rates (rad/s).
    acceleration_std : float
        Process noise on the joint accelerations, rad/s^2 (what the parameters do not
        explain: the FMU's integrator, unmodelled effects).
    record_every : int
        Samples between two entries of :attr:`history`.
    """

    def __init__(
        self,
        nominal: RobotParameters,
        sample_time: float,
        angle_std: float = 1e-3,
        rate_std: float = 1e-2,
        acceleration_std: float = 0.05,
        record_every: int = 10,
    ) -> None:
        self.nominal = nominal
        self.sample_time = float(sample_time)
        values, self._scale, self._lower, self._upper = parameter_prior(nominal)
        # The frictions' estimates may pass below zero, down to minus their nominal values.
        # Clipped at zero, the mean leaves its covariance behind, and on a plant with
        # little friction (the campaigns draw it x0-3) the masses and the length take up
        # the difference: at 2 l, with no friction, their errors at the end of the first
        # swing were 7-15 of their standard deviations (RMS over noise seeds), against ~1
        # with the estimate free. parameters() hands the planner no negative friction.
        self._lower[4:] = -values[4:]
        angle = max(angle_std, ParameterEstimator.NOISE_FLOOR[0])
        rate = max(rate_std, ParameterEstimator.NOISE_FLOOR[1])
        self._measurement = np.diag(np.r_[np.full(3, angle**2), np.full(3, rate**2)])
        self._process = np.zeros((13, 13))
        self.set_process_noise(acceleration_std)
        self.record_every = int(record_every)
        self.mean = np.r_[np.zeros(6), values]
        self.covariance = np.zeros((13, 13))
        self.covariance[6:, 6:] = np.diag(self._scale**2)
        self.samples = 0
        self.updates = 0
        self.history: list[dict] = []
        self._started = False

    def set_process_noise(self, acceleration_std: float) -> None:
        """Set the process noise on the joint accelerations, rad/s^2 (from the next
        sample)."""
        t = self.sample_time
        lever = np.r_[np.full(3, 0.5 * t * t), np.full(3, t)]
        # Diagonal: each angle and rate gets its lever's share of the acceleration noise.
        self._process[:6, :6] = np.diag(acceleration_std**2 * (lever * lever))

    def start(self, state: NDArray, known: bool = True) -> None:
        """Begin from ``state``: exactly known (``known``) or as one measurement."""
        self.mean[:6] = np.asarray(state, dtype=float)
        self.covariance[:6, :] = 0.0
        self.covariance[:, :6] = 0.0
        if not known:
            self.covariance[:6, :6] = self._measurement
        self._started = True

    def through_grasp(self, measured: NDArray, applied_torque: float) -> NDArray:
        """After a sample in which the free gripper was captured: predict through the
        grasp (:func:`_through_grasp`, its Jacobian in the state, the masses and the length
        by forward differences), swap the arms' roles, and correct with ``measured``, the first
        measurement in the new support frame. The filter keeps what it knew of the state:
        restarted from that one measurement instead, the new swing begins with the
        measurement's error (~1e-3 rad, up to a millimetre at the gripper), and later
        transfers cross the line too fast where the first does not (measured at 1.8 l).
        Returns the filtered state."""
        swapped = np.array(_SWAPPED)
        lower, upper = self._lower[swapped], self._upper[swapped]
        self.mean, self.covariance = _joint_through_grasp(
            self.mean, self.covariance, np.asarray(measured, dtype=float),
            float(applied_torque), self.sample_time, self.nominal, self._process,
            self._measurement, lower, upper, _PHYSICAL_INDEX, _IMPACT_INDEX, swapped,
            DIFFERENCE_STEP,
        )
        self._scale = self._scale[swapped]
        self._lower, self._upper = lower, upper
        self.samples += 1
        self.updates += 1
        return self.state

    @property
    def state(self) -> NDArray:
        """The filtered joint state (a copy)."""
        return self.mean[:6].copy()

    def parameters(self) -> RobotParameters:
        """The current parameter estimate as RobotParameters, a friction estimated below
        zero taken as zero (the filter itself keeps the estimate: see ``__init__``)."""
        values = self.mean[6:].copy()
        values[4:] = np.maximum(values[4:], 0.0)
        return replace(self.nominal, **dict(zip(ESTIMATED_PARAMETERS, values.tolist(),
                                                strict=True)))

    def standard_deviations(self) -> dict[str, float]:
        """The posterior standard deviation of each parameter."""
        std = np.sqrt(np.diag(self.covariance)[6:])
        return dict(zip(ESTIMATED_PARAMETERS, std.tolist(), strict=True))

    def update(
        self, measured: NDArray, applied_torque: float, held_torque: float = 0.0,
        held_time: float = 0.0,
    ) -> NDArray:
        """Predict over the last sample under ``applied_torque`` (N m), after
        ``held_torque`` (N m) for its first ``held_time`` s if that is > 0 (the torque before
        it, still on the motor while the controller computed), correct with the measurement;
        return the filtered state."""
        measured = np.asarray(measured, dtype=float)
        self.samples += 1
        if not self._started:
            self.start(measured, known=False)
            return self.state
        self.mean, self.covariance = _joint_update(
            self.mean, self.covariance, measured, float(applied_torque), self.sample_time,
            self.nominal, self._process, self._measurement, self._lower, self._upper,
            _PHYSICAL_INDEX, DIFFERENCE_STEP, float(held_torque), float(held_time),
        )
        self.updates += 1
        if self.samples % self.record_every == 0:
            self.history.append({
                "time_s": (self.samples - 1) * self.sample_time,
                "parameters": dict(zip(ESTIMATED_PARAMETERS, self.mean[6:].tolist(),
                                       strict=True)),
                "std": self.standard_deviations(),
            })
        return self.state

