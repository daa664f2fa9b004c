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

from ..model import RobotParameters
from .swing_planner import rollout_with_feedback

__all__ = ["ESTIMATED_PARAMETERS", "PRIOR_STD_FRACTION", "ParameterEstimator"]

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
#: Relative step of the forward differences of the prediction in the parameters.
DIFFERENCE_STEP = 1e-6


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
        values = np.array([getattr(nominal, name) for name in ESTIMATED_PARAMETERS])
        self._scale = np.array([
            max(abs(v), 1e-3) * PRIOR_STD_FRACTION[name]
            for name, v in zip(ESTIMATED_PARAMETERS, values, strict=True)
        ])
        self.mean = values.copy()
        self.covariance = np.diag(self._scale**2)
        self._lower = ESTIMATE_BOUNDS[0] * np.maximum(values, 1e-3)
        self._upper = ESTIMATE_BOUNDS[1] * np.maximum(values, 1e-3)
        self._lower[4:] = 0.0  # friction may vanish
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
