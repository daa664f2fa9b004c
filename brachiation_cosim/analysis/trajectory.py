"""Trajectories for the analysis: read and validate ``trajectory.csv``, or produce one.

A trajectory is what ``brachiation-cosim run`` writes: one row per sample, the state measured
at ``time`` in the current support frame and the torque ``u`` held from ``time`` to the next
sample. The analysis needs the columns :data:`REQUIRED_COLUMNS`; others are ignored, except
``support_arm`` (1 or 3), which, when present, swaps m1 and m3 after a change of support
(the support-frame model's arm 1 is the physical arm that holds the line).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from ..errors import AnalysisError, ConfigError, FMUError
from ..model import PAPER_START_STATE, RobotParameters, state_derivative

__all__ = [
    "REQUIRED_COLUMNS",
    "Trajectory",
    "load_trajectory",
    "free_swing_trajectory",
    "preset_trajectory",
]

REQUIRED_COLUMNS = ("time", "theta1", "theta2", "theta3", "omega1", "omega2", "omega3", "u")
#: Largest relative deviation of a time step from the median step accepted as "uniform
#: sampling"; CSV round-off of the time column is far below it, a dropped sample far above.
SAMPLE_TIME_TOLERANCE = 1e-3
#: The fewest samples a trajectory may have: the comparisons need a few, the Gramian two.
MIN_SAMPLES = 3


@dataclass(frozen=True)
class Trajectory:
    """A sampled trajectory.

    Attributes
    ----------
    time : ndarray, shape (K,)
        Sample times, s.
    states : ndarray, shape (K, 6)
        theta1..3 (rad), omega1..3 (rad/s) in the support frame.
    inputs : ndarray, shape (K,)
        Torque at joint 2 from each sample to the next, N m.
    sample_time : float
        T, s (the median time step).
    source : str
        Where it came from (a file, a preset run, the free-swing fallback).
    support_arm : ndarray of int, shape (K,)
        Physical arm holding the line (all 1 when the CSV does not say).
    params : RobotParameters or None
        The model parameters the trajectory was produced with, when known (a preset run:
        the controller's nominal model); None means "use the defaults".
    """

    time: NDArray
    states: NDArray
    inputs: NDArray
    sample_time: float
    source: str
    support_arm: NDArray
    params: RobotParameters | None = None

    def __len__(self) -> int:
        return len(self.time)

    def parameters_at(self, index: int, params: RobotParameters) -> RobotParameters:
        """Parameters of the support-frame model at a sample (m1, m3 swapped on arm 3)."""
        if int(self.support_arm[index]) == 3:
            return params.with_values(m1=params.m3, m3=params.m1)
        return params


def _check_times(time: NDArray, origin: str) -> float:
    steps = np.diff(time)
    if np.any(steps <= 0):
        row = int(np.argmax(steps <= 0)) + 2
        raise ConfigError(f"{origin}: column 'time' is not strictly increasing (data row {row})")
    sample_time = float(np.median(steps))
    deviation = np.abs(steps - sample_time) / sample_time
    if deviation.max() > SAMPLE_TIME_TOLERANCE:
        row = int(np.argmax(deviation)) + 2
        raise ConfigError(
            f"{origin}: column 'time' is not uniformly sampled (step at data row {row} is "
            f"{steps[row - 2]:.6g} s, median {sample_time:.6g} s)"
        )
    return sample_time


def load_trajectory(path: str | Path) -> Trajectory:
    """Read and validate a ``trajectory.csv`` (of ``run``, or of ``simulate``, whose torque
    column is ``u_applied``).

    Raises
    ------
    ConfigError
        One line naming the file and the culprit: missing file, no header, missing columns
        (all of them named), non-numeric or non-finite values (column and row), too few rows,
        time not strictly increasing or not uniformly sampled.
    """
    path = Path(path)
    origin = str(path)
    if not path.is_file():
        raise ConfigError(f"{origin}: no such trajectory file")
    try:
        with path.open(newline="") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"{origin}: cannot read as CSV ({exc})") from None
    rows = [row for row in rows if row and any(cell.strip() for cell in row)]
    if not rows:
        expected = ", ".join(REQUIRED_COLUMNS)
        raise ConfigError(f"{origin}: empty file, expected a CSV header with {expected}")
    header = [cell.strip() for cell in rows[0]]
    if "u" not in header and "u_applied" in header:
        # `brachiation-cosim simulate --out` records the torque the FMU applied as u_applied.
        header[header.index("u_applied")] = "u"
    missing = [name for name in REQUIRED_COLUMNS if name not in header]
    if missing:
        raise ConfigError(f"{origin}: missing column(s) {', '.join(missing)}")
    wanted = list(REQUIRED_COLUMNS) + (["support_arm"] if "support_arm" in header else [])
    index = {name: header.index(name) for name in wanted}
    data = np.empty((len(rows) - 1, len(wanted)))
    for r, row in enumerate(rows[1:]):
        for c, name in enumerate(wanted):
            try:
                value = float(row[index[name]])
            except (IndexError, ValueError):
                cell = row[index[name]] if index[name] < len(row) else "<missing>"
                raise ConfigError(
                    f"{origin}: column '{name}' data row {r + 1}: not a number ({cell!r})"
                ) from None
            if not math.isfinite(value):
                raise ConfigError(f"{origin}: column '{name}' data row {r + 1}: not finite")
            data[r, c] = value
    if len(data) < MIN_SAMPLES:
        raise ConfigError(f"{origin}: {len(data)} data row(s), need at least {MIN_SAMPLES}")
    time = data[:, 0]
    sample_time = _check_times(time, origin)
    if "support_arm" in index:
        support = data[:, len(REQUIRED_COLUMNS)].astype(int)
        if not np.all(np.isin(support, (1, 3))):
            raise ConfigError(f"{origin}: column 'support_arm' must hold 1 or 3")
    else:
        support = np.ones(len(time), dtype=int)
    return Trajectory(time, data[:, 1:7], data[:, 7], sample_time, origin, support)


def free_swing_trajectory(
    params: RobotParameters | None = None,
    sample_time: float = 0.01,
    stop_time: float = 3.0,
    initial_state: NDArray | None = None,
) -> Trajectory:
    """The open-loop free swing (u = 0) from the paper's start pose, sampled every T.

    Integrated with scipy's DOP853 at rtol = atol = 1e-10 (far below anything the comparisons
    resolve); grasps are not modelled, the free arm simply swings through the support line.
    """
    params = params or RobotParameters()
    x0 = PAPER_START_STATE if initial_state is None else np.asarray(initial_state, dtype=float)
    n_samples = int(round(stop_time / sample_time)) + 1
    time = np.arange(n_samples) * sample_time
    solution = solve_ivp(
        lambda _t, x: state_derivative(x, 0.0, params),
        (0.0, time[-1]),
        x0,
        method="DOP853",
        t_eval=time,
        rtol=1e-10,
        atol=1e-10,
    )
    if not solution.success:  # pragma: no cover - the free swing is smooth
        raise AnalysisError(f"free swing integration failed: {solution.message}")
    return Trajectory(
        time,
        solution.y.T.copy(),
        np.zeros(n_samples),
        sample_time,
        "open-loop free swing (u = 0) from theta = ("
        + ", ".join(f"{v:.4g}" for v in x0[:3])
        + f") rad, {stop_time:g} s at T = {sample_time:g} s",
        np.ones(n_samples, dtype=int),
    )


def preset_trajectory(name: str) -> Trajectory:
    """A closed-loop trajectory of a run preset (through the co-simulation), or the free swing.

    Uses the co-simulation's public API (:func:`brachiation_cosim.run.execute` on
    :func:`brachiation_cosim.config.resolve_config`, i.e. ``run_closed_loop`` with the plant
    FMU); the name ``free-swing`` gives :func:`free_swing_trajectory`. When the co-simulation
    is not installed or the FMU cannot be built, the free swing is used instead and the
    trajectory's ``source`` says so.

    Raises
    ------
    ConfigError
        The preset name is unknown.
    """
    if name == "free-swing":
        return free_swing_trajectory()
    try:
        from ..config import available_presets, resolve_config
        from ..run import execute
    except ImportError as exc:
        return _fallback(f"preset {name!r} unavailable ({exc})")
    presets = available_presets()
    if name not in presets:
        known = ", ".join([*presets, "free-swing"])
        raise ConfigError(f"--preset: unknown preset {name!r} (known: {known})")
    config = resolve_config(preset=name)
    try:
        result, _ = execute(config, out_dir=None)
    except (FMUError, ImportError) as exc:  # no FMU module yet, or no C compiler
        return _fallback(f"preset {name!r} could not run ({' '.join(str(exc).split())})")
    return Trajectory(
        np.asarray(result.time, dtype=float),
        np.asarray(result.state, dtype=float),
        np.asarray(result.u, dtype=float),
        float(result.sample_time),
        f"closed-loop co-simulation of preset {name!r} ({config.controller}, "
        f"{config.stop_time:g} s)",
        np.asarray(result.support_arm, dtype=int),
        config.model,
    )


def _fallback(reason: str) -> Trajectory:
    swing = free_swing_trajectory()
    return replace(swing, source=f"{reason}; instead: {swing.source}")
