"""What the co-simulation master hands a controller, and what it expects back."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Measurement:
    """What the controller measures at a sample.

    Attributes
    ----------
    time : float
        Simulation time, s.
    state : ndarray, shape (6,)
        theta1..3 (rad) and omega1..3 (rad/s) in the current support frame (arm 1 holds the
        line at the pivot), possibly with measurement noise added by the master.
    pivot_x : float
        World x of the holding gripper, m (0 until the first grasp).
    grasp_count : int
        Grasps so far.
    support_arm : int
        Physical arm (1 or 3, numbering at t = 0) that holds the line.
    previous_actuation : float or None
        When the previous torque reached the motor, s after the previous sample, as the
        actuator reports it (``actuation_delay = "measured"``: the previous torque before it
        stayed on until then); None if not reported.
    """

    time: float
    state: NDArray[np.float64]
    pivot_x: float = 0.0
    grasp_count: int = 0
    support_arm: int = 1
    previous_actuation: float | None = None


@dataclass
class ControllerStats:
    """Per-sample bookkeeping a controller keeps for metrics.json."""

    solve_times_s: list[float] = field(default_factory=list)
    qp_failures: int = 0
    fallbacks: int = 0


class Controller(Protocol):
    """An external controller in the co-simulation loop.

    The master calls :meth:`reset` once with the first measurement, then :meth:`compute` once
    per sample period ``sample_time``; the returned torque (N m) is held until the next sample.
    A controller must never return NaN or a value outside its torque limit.

    Three members are optional. The master looks for ``catch_up`` before each :meth:`compute`
    and for the other two after it:

    * ``catch_up(measurement)``: wait for work the controller runs beside the loop (a planner
      process) until that work has had the real time that has passed. The co-simulation runs
      faster than real time, and a real loop would sleep between its samples while such work
      goes on; this time is not computing time (not in the deadline, not in the delay);

    * ``gripper_open`` (bool): True holds the free gripper open over the coming step (a run
      with grip on closes it otherwise when it comes up to the line);
    * ``after_answer()``: work deferred until the torque is out. The master calls it right
      after applying the torque, in the same sample; its time counts towards the sample's
      computing time (the deadline), not towards the torque's delay.
    """

    sample_time: float
    stats: ControllerStats

    def reset(self, measurement: Measurement) -> None: ...

    def compute(self, measurement: Measurement) -> float: ...
