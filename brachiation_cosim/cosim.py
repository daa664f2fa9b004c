"""The co-simulation master: the plant FMU (Co-Simulation, through fmpy) and an external controller.

Per communication step T (the controller's ``sample_time``): read the FMU's outputs, hand the
controller a :class:`~brachiation_cosim.controllers.base.Measurement`, set its torque as the
FMU's input ``u`` and ``doStep(T)``. The controller has its own model of the robot; the FMU's
parameters are set independently (``plant_parameters``), so plant/model mismatch can be
studied. Nothing is clipped here: the master checks that the torque is finite (a non-finite
torque is a controller bug and raises) and counts samples beyond the plant's ``tau_max`` (the
FMU itself saturates and reports ``u_applied``).

Each sample's ``compute`` is timed (``controller_time_s``, the deadline count). Work a real
loop would do while it idles between samples is kept out of that time: the controller's
optional ``catch_up`` (:class:`~brachiation_cosim.controllers.base.Controller`) and Python's
garbage collection, which is switched from automatic to explicit for the run
(:class:`_Collector`).

Example
-------
>>> from brachiation_cosim.controllers.paper_lmpc import PaperLMPC
>>> result = run_closed_loop(PaperLMPC(), stop_time=3.0)       # doctest: +SKIP
>>> result.time.shape, result.u.max()                            # doctest: +SKIP
"""

from __future__ import annotations

import ctypes
import gc
import math
import shutil
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import model, progress
from .controllers.base import Controller, ControllerStats, Measurement
from .errors import ConfigError, ControllerError, FMUError

__all__ = ["CosimResult", "FMUPlant", "GraspEvent", "run_closed_loop", "STATE_NAMES"]

STATE_NAMES = model.STATE_NAMES  # re-exported: the columns of trajectory.csv
#: Real outputs read every sample (those the FMU lacks are recorded as their default).
_REAL_OUTPUTS = STATE_NAMES + ("x_ee", "y_ee", "energy", "u_applied", "x_pivot", "impact_loss_J")
_REAL_DEFAULTS = {"x_pivot": 0.0, "impact_loss_J": 0.0}
#: The number of state components; a row of real outputs starts with the state.
_N_STATE = len(STATE_NAMES)
#: Columns of a row of real outputs (``_REAL_OUTPUTS`` order).
_OMEGA2 = _REAL_OUTPUTS.index("omega2")
_Y_EE = _REAL_OUTPUTS.index("y_ee")
_U_APPLIED = _REAL_OUTPUTS.index("u_applied")
_X_PIVOT = _REAL_OUTPUTS.index("x_pivot")
_IMPACT_LOSS = _REAL_OUTPUTS.index("impact_loss_J")
_INTEGER_OUTPUTS = ("grasp_count", "support_arm")
_INTEGER_DEFAULTS = {"grasp_count": 0, "support_arm": 1}
_GRASP_COUNT = _INTEGER_OUTPUTS.index("grasp_count")
_SUPPORT_ARM = _INTEGER_OUTPUTS.index("support_arm")
#: A torque beyond tau_max by more than this (N m) counts as a bound violation: a controller
#: that respects its bound up to its solver's tolerance (~1e-9) is not a violator.
TORQUE_VIOLATION_TOLERANCE = 1e-6
#: A joint angle beyond +-pi by more than this (rad) counts as a joint-bound violation (eq. 23);
#: the start pose lies exactly on -pi.
JOINT_VIOLATION_TOLERANCE = 1e-9
#: ``actuation_delay`` values:
#:
#: - "none" applies u(k) over the step that starts at the measurement it was computed from
#:   (computing takes no time);
#: - "one-sample" applies it one sample later, as a controller that computes for part of its
#:   period and writes its torque at the next sample (the first step gets zero torque);
#: - "measured" applies it when it is ready: the FMU is stepped to t(k) + c(k), c(k) the
#:   controller's measured computing time, with the torque still on the motor (zero at the
#:   start), and then on to t(k) + T with u(k). A torque not ready within its period
#:   (c(k) >= T) takes effect at the next sample. The run then depends on the machine's speed
#:   and load, as a real controller's would.
ACTUATION_DELAYS = ("none", "one-sample", "measured")
#: The controller's computing budget per sample, s, unless a run sets ``deadline_s``: a fifth
#: of the 10 ms period, which leaves the rest of it for the I/O, the drive and a torque that
#: arrives late (``actuation_delay = "measured"``). The metrics count the samples over it.
DEADLINE_S = 2e-3
#: Grasp-time localisation by bisection on the FMU's step (when it can save/restore its
#: state): the event time is located to this width, s.
GRASP_TIME_RESOLUTION_S = 1e-7


@dataclass(frozen=True)
class GraspEvent:
    """One grasp (transfer) during a run.

    Attributes
    ----------
    time_s : float
        Time of the grasp, s (located to GRASP_TIME_RESOLUTION_S when the FMU can save and
        restore its state, else the end of the communication step that contains it).
    target_x_m : float
        World x of the transfer's target (previous pivot + target_dx), m.
    pivot_x_m : float
        World x of the new pivot (where the gripper closed), m.
    target_distance_m : float
        Distance of the gripper from the target at the grasp, m.
    gripper_speed_m_s : float
        Gripper speed just before the impact, m/s (NaN if it could not be located).
    energy_input_J : float
        Motor energy input of this transfer, integral of |u omega2| dt since the previous grasp
        (or the start), J.
    impact_loss_J : float
        Kinetic energy lost in this grasp's impact, J.
    located : bool
        Whether the event time and the pre-impact speed were located inside the step.
    """

    time_s: float
    target_x_m: float
    pivot_x_m: float
    target_distance_m: float
    gripper_speed_m_s: float
    energy_input_J: float
    impact_loss_J: float
    located: bool


@dataclass
class CosimResult:
    """Everything a closed-loop run recorded; one row per sample (n samples).

    Row k holds the true (noise-free) plant state measured at ``time[k]``, the torque ``u[k]``
    the plant received for [time[k] + actuation_time_s[k], time[k] + T) and the torque
    ``u_command[k]`` the controller computed from the measurement at ``time[k]`` (the same
    unless the run has an ``actuation_delay``); before ``actuation_time_s[k]`` (0 unless the
    delay is "measured") the plant still received ``u[k - 1]``. ``u_applied[k]`` is what the
    FMU applied at the end of the step (saturated at its tau_max), ``motor_energy_J[k]`` the
    integral of |u omega2| over the step (trapezoid per constant-torque part; a part with a
    grasp uses the rate at its start for both ends, since the relabelled omega2 after the
    impact is not the motor's rate before it). The state at the end of the run is in
    ``final_state``/``final_time``. Angles
    (rad), rates (rad/s), positions (m, world frame for x_ee/y_ee/x_pivot), energies (J),
    torques (N m), times (s).
    """

    time: NDArray
    state: NDArray  # (n, 6) in the support frame of each sample
    measured_state: NDArray  # (n, 6) what the controller saw (with noise)
    u: NDArray
    u_applied: NDArray
    u_command: NDArray
    x_ee: NDArray
    y_ee: NDArray
    energy: NDArray
    x_pivot: NDArray
    grasp_count: NDArray
    support_arm: NDArray
    impact_loss_J: NDArray
    controller_time_s: NDArray  # compute() and after_answer() of each sample, s
    actuation_time_s: NDArray  # when u[k] reached the motor, s after time[k]
    motor_energy_J: NDArray  # |u omega2| over each step, J
    target_x: NDArray  # world x of the current transfer's target
    final_time: float
    final_state: NDArray
    sample_time: float
    target_dx: float
    tau_max: float
    plant_parameters: dict[str, float]
    controller_stats: ControllerStats
    grasps: list[GraspEvent] = field(default_factory=list)
    torque_violations: int = 0
    joint_violations: int = 0
    wall_time_s: float = 0.0
    stopped_on_grasps: bool = False
    actuation_delay: str = "none"
    stopped_on_failed_grasp: bool = False

    @property
    def theta(self) -> NDArray:
        return self.state[:, :3]

    @property
    def omega(self) -> NDArray:
        return self.state[:, 3:]

    @property
    def constraint_violations(self) -> int:
        """Samples with a torque beyond tau_max or a joint angle beyond +-pi."""
        return self.torque_violations + self.joint_violations

    def columns(self) -> dict[str, NDArray]:
        """The per-sample arrays by column name (for trajectory.csv)."""
        cols: dict[str, NDArray] = {"time": self.time}
        for i, name in enumerate(STATE_NAMES):
            cols[name] = self.state[:, i]
        cols.update(
            u=self.u,
            u_applied=self.u_applied,
            x_ee=self.x_ee,
            y_ee=self.y_ee,
            energy=self.energy,
            x_pivot=self.x_pivot,
            target_x=self.target_x,
            grasp_count=self.grasp_count,
            support_arm=self.support_arm,
            impact_loss_J=self.impact_loss_J,
            controller_time_s=self.controller_time_s,
            actuation_time_s=self.actuation_time_s,
        )
        return cols


class FMUPlant:
    """The plant FMU's Co-Simulation interface through fmpy: extracted and instantiated once.

    Use as a context manager; :meth:`start` (re)initialises it for a run (``fmiReset`` after
    the first run), :meth:`read` returns the outputs, :meth:`step` sets u (and grip) and does
    one ``doStep``. Value references are cached and the ctypes buffers preallocated, so a step
    costs a few microseconds of Python. FMI 2.0 and FMI 3.0 FMUs alike (an FMI 3.0 instance
    handles the grasp inside its step, as FMI 2.0 does: no Event Mode, no early return).

    Parameters
    ----------
    fmu_path : path, optional
        The FMU (default: :func:`brachiation_cosim.fmu.default_fmu_path` of ``fmi_version``,
        built on first use).
    fmi_version : int, optional
        2 or 3: the FMI version to use; with ``fmu_path`` it must be that FMU's (default: the
        FMU's; 2 without a path).
    """

    def __init__(self, fmu_path: str | Path | None = None, fmi_version: int | None = None) -> None:
        from fmpy import extract, read_model_description

        from .fmu import check_fmi_version

        if fmi_version is not None:
            fmi_version = check_fmi_version(fmi_version)
        if fmu_path is None:
            from .fmu import default_fmu_path

            fmu_path = default_fmu_path(fmi_version or 2)
        self.path = Path(fmu_path)
        if not self.path.is_file():
            raise FMUError(f"FMU not found: {self.path}")
        try:
            self.description = read_model_description(str(self.path))
        except Exception as exc:  # noqa: BLE001 - fmpy raises zip, XML and schema errors
            detail = " ".join(str(exc).split()) or type(exc).__name__
            raise FMUError(f"{self.path}: not an FMU 2.0 or 3.0 ({detail})") from None
        #: The FMU's FMI version, 2 or 3.
        self.fmi_version = 3 if self.description.fmiVersion.startswith("3") else 2
        if fmi_version is not None and fmi_version != self.fmi_version:
            raise FMUError(
                f"{self.path}: an FMI {self.description.fmiVersion} FMU, but fmi_version = "
                f"{fmi_version} was asked for"
            )
        if self.description.coSimulation is None:
            raise FMUError(f"{self.path}: no Co-Simulation interface")
        self.variables = {v.name: v for v in self.description.modelVariables}
        for name in STATE_NAMES + ("u",):
            if name not in self.variables:
                raise FMUError(f"{self.path}: variable {name!r} missing")
        self.parameter_names = tuple(
            v.name for v in self.description.modelVariables if v.causality == "parameter"
        )
        self.has_grip = "grip" in self.variables
        self.can_save_state = bool(self.description.coSimulation.canGetAndSetFMUstate)
        self._unzip_dir = extract(str(self.path))
        from .fmu import recording_callbacks, recording_log_message

        #: The FMU's error messages (fmiError, fmiFatal) of this instance, latest last.
        self.errors: list[str] = []
        if self.fmi_version == 3:
            from fmpy.fmi3 import FMU3Slave

            self._fmu = FMU3Slave(
                guid=self.description.guid,
                unzipDirectory=self._unzip_dir,
                modelIdentifier=self.description.coSimulation.modelIdentifier,
                instanceName="plant",
            )
            # fmpy keeps the ctypes callback alive with the instance
            self._fmu.instantiate(logMessage=recording_log_message(self.errors))
        else:
            from fmpy.fmi2 import FMU2Slave

            self._fmu = FMU2Slave(
                guid=self.description.guid,
                unzipDirectory=self._unzip_dir,
                modelIdentifier=self.description.coSimulation.modelIdentifier,
                instanceName="plant",
            )
            self._callbacks = recording_callbacks(self.errors)  # alive as long as the instance
            self._fmu.instantiate(callbacks=self._callbacks)
        self._used = False
        # Cached value references and ctypes buffers for the per-step calls.
        present = [n for n in _REAL_OUTPUTS if n in self.variables]
        self._real_names = present
        self._real_vr = (ctypes.c_uint * len(present))(
            *[self.variables[n].valueReference for n in present]
        )
        self._real_buf = (ctypes.c_double * len(present))()
        self._real_view = np.ctypeslib.as_array(self._real_buf)
        ints = [n for n in _INTEGER_OUTPUTS if n in self.variables]
        self._int_names = ints
        self._int_vr = (ctypes.c_uint * max(len(ints), 1))(
            *[self.variables[n].valueReference for n in ints]
        )
        self._int_buf = (ctypes.c_int * max(len(ints), 1))()
        self._u_vr = (ctypes.c_uint * 1)(self.variables["u"].valueReference)
        self._u_buf = (ctypes.c_double * 1)()
        self._grip_vr = (ctypes.c_uint * 1)(
            self.variables["grip"].valueReference if self.has_grip else 0
        )
        self._grip_buf = ((ctypes.c_bool if self.fmi_version == 3 else ctypes.c_int) * 1)()
        self._index = {n: i for i, n in enumerate(present)}
        # FMI 3.0's doStep outputs
        self._step_flags = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool()]
        self._step_time = ctypes.c_double()

    def __enter__(self) -> FMUPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Terminate and free the instance, delete the extracted files."""
        fmu = getattr(self, "_fmu", None)
        if fmu is not None:
            try:
                if self._used:
                    fmu.terminate()
            except Exception:  # noqa: BLE001 - best effort while tearing down
                pass
            fmu.freeInstance()
            self._fmu = None
        if getattr(self, "_unzip_dir", None):
            shutil.rmtree(self._unzip_dir, ignore_errors=True)
            self._unzip_dir = None

    def _last_error(self, exc: BaseException) -> str:
        """The FMU's last logged error message, else the exception's text (one line)."""
        text = self.errors[-1] if self.errors else str(exc)
        return " ".join(text.split())

    def parameter_value(self, name: str) -> float:
        """Current value of a real parameter of the FMU."""
        vr = [self.variables[name].valueReference]
        if self.fmi_version == 3:
            return float(self._fmu.getFloat64(vr)[0])
        return float(self._fmu.getReal(vr)[0])

    def start(
        self,
        parameters: dict[str, float],
        start_state: ArrayLike,
        grip: bool,
    ) -> dict[str, float]:
        """(Re)initialise the FMU: parameters, start state, grip; returns all real parameters.

        Raises
        ------
        ConfigError
            A parameter name the FMU does not have, or grip requested from an FMU without the
            ``grip`` input.
        """
        for name in parameters:
            if name not in self.parameter_names:
                raise ConfigError(
                    f"unknown plant parameter {name!r} (the FMU has: "
                    f"{', '.join(self.parameter_names)})"
                )
        if grip and not self.has_grip:
            raise ConfigError(f"grip: the FMU {self.path.name} has no 'grip' input")
        fmu = self._fmu
        fmi3 = self.fmi_version == 3
        set_real = fmu.setFloat64 if fmi3 else fmu.setReal
        if self._used:
            fmu.reset()
        self._used = True
        if not fmi3:
            fmu.setupExperiment(startTime=0.0)
        for name, value in parameters.items():
            variable = self.variables[name]
            try:
                if variable.type in ("Real", "Float64"):
                    set_real([variable.valueReference], [float(value)])
                elif variable.type in ("Integer", "Int32"):
                    (fmu.setInt32 if fmi3 else fmu.setInteger)(
                        [variable.valueReference], [int(value)]
                    )
                elif variable.type == "Boolean":
                    fmu.setBoolean([variable.valueReference], [bool(value)])
            except Exception as exc:  # fmpy raises FMICallException on fmi2Error
                # The FMU refused the value and logged why (e.g. "m1 must be positive").
                raise ConfigError(
                    f"plant parameter {name} = {value}: {self._last_error(exc)}"
                ) from None
        start_state = np.asarray(start_state, dtype=float).reshape(6)
        try:
            set_real(
                [self.variables[n].valueReference for n in STATE_NAMES],
                [float(v) for v in start_state],
            )
        except Exception as exc:  # fmpy raises FMICallException on fmi2Error
            raise ConfigError(f"start_state: {self._last_error(exc)}") from None
        if self.has_grip:
            fmu.setBoolean([self.variables["grip"].valueReference], [bool(grip)])
            self._grip_buf[0] = int(bool(grip))
        try:
            if fmi3:
                fmu.enterInitializationMode(startTime=0.0)
            else:
                fmu.enterInitializationMode()
            fmu.exitInitializationMode()
        except Exception as exc:  # fmpy raises FMICallException on fmi2Error
            raise FMUError(f"FMU initialisation failed: {self._last_error(exc)}") from None
        values = {}
        for name in self.parameter_names:
            if self.variables[name].type in ("Real", "Float64"):
                values[name] = self.parameter_value(name)
        return values

    def read(self) -> tuple[NDArray, tuple[int, ...]]:
        """Real outputs (in ``_REAL_OUTPUTS`` order, defaults filled in) and integer outputs."""
        fmu = self._fmu
        n_reals = len(self._real_names)
        if self.fmi_version == 3:
            fmu.fmi3GetFloat64(fmu.component, self._real_vr, n_reals, self._real_buf, n_reals)
        else:
            fmu.fmi2GetReal(fmu.component, self._real_vr, n_reals, self._real_buf)
        if len(self._real_names) == len(_REAL_OUTPUTS):
            reals = self._real_view.copy()
        else:
            reals = np.array(
                [
                    self._real_view[self._index[n]] if n in self._index else _REAL_DEFAULTS[n]
                    for n in _REAL_OUTPUTS
                ]
            )
        if self._int_names:
            n_ints = len(self._int_names)
            if self.fmi_version == 3:
                fmu.fmi3GetInt32(fmu.component, self._int_vr, n_ints, self._int_buf, n_ints)
            else:
                fmu.fmi2GetInteger(fmu.component, self._int_vr, n_ints, self._int_buf)
        ints = tuple(
            int(self._int_buf[self._int_names.index(n)])
            if n in self._int_names
            else _INTEGER_DEFAULTS[n]
            for n in _INTEGER_OUTPUTS
        )
        return reals, ints

    def set_grip(self, grip: bool) -> None:
        """Set the ``grip`` input (at a communication point; FMUs without it ignore this)."""
        if not self.has_grip or self._grip_buf[0] == int(grip):
            return
        self._grip_buf[0] = int(grip)
        fmu = self._fmu
        if self.fmi_version == 3:
            fmu.fmi3SetBoolean(fmu.component, self._grip_vr, 1, self._grip_buf, 1)
        else:
            fmu.fmi2SetBoolean(fmu.component, self._grip_vr, 1, self._grip_buf)

    def step(self, t: float, h: float, u: float, may_restore: bool = False) -> None:
        """Set the torque and advance the FMU from t by h, s.

        ``may_restore``: the caller holds a state saved at or before t and may set it again
        after this step. FMI 2.0 (``noSetFMUStatePriorToCurrentPoint``) lets the FMU discard
        its history otherwise, so the flag is passed truthfully.
        """
        fmu = self._fmu
        self._u_buf[0] = u
        fmi3 = self.fmi_version == 3
        if fmi3:
            fmu.fmi3SetFloat64(fmu.component, self._u_vr, 1, self._u_buf, 1)
        else:
            fmu.fmi2SetReal(fmu.component, self._u_vr, 1, self._u_buf)
        try:
            if fmi3:
                event, terminate, early = self._step_flags
                fmu.fmi3DoStep(fmu.component, t, h, not may_restore, ctypes.byref(event),
                               ctypes.byref(terminate), ctypes.byref(early),
                               ctypes.byref(self._step_time))  # fmt: skip
            else:
                fmu.fmi2DoStep(fmu.component, t, h, 0 if may_restore else 1)
        except Exception as exc:  # fmpy raises FMICallException on fmiError/Discard
            raise FMUError(f"doStep at t = {t:.6g} s failed: {self._last_error(exc)}") from None

    def save_state(self) -> Any:
        return self._fmu.getFMUState()

    def restore_state(self, state: Any) -> None:
        self._fmu.setFMUState(state)

    def free_state(self, state: Any) -> None:
        self._fmu.freeFMUState(state)


def _locate_grasp(
    plant: FMUPlant, saved: Any, t: float, h: float, u: float, grasps_before: int
) -> tuple[float, NDArray] | None:
    """Bisect the step [t, t+h] for the grasp; return (event time, pre-impact reals).

    The FMU is restored to ``saved`` (the state at t) before each trial step; on return it is
    in the state of a trial that ended just before the grasp, so the caller must restore and
    redo the full step.
    """
    lo, hi = 0.0, h
    reals_before = None
    while hi - lo > GRASP_TIME_RESOLUTION_S:
        mid = 0.5 * (lo + hi)
        plant.restore_state(saved)
        plant.step(t, mid, u, may_restore=True)
        reals, ints = plant.read()
        if ints[_GRASP_COUNT] > grasps_before:
            hi = mid
        else:
            lo, reals_before = mid, reals
    if reals_before is None:
        return None
    return t + hi, reals_before


def run_closed_loop(
    controller: Controller,
    *,
    fmu_path: str | Path | None = None,
    plant: FMUPlant | None = None,
    stop_time: float,
    plant_parameters: dict[str, float] | None = None,
    start_state: ArrayLike | None = None,
    grip: bool = False,
    target_dx: float | None = None,
    measurement_noise_std: float = 0.0,
    measurement_noise_rate_std: float = 0.0,
    seed: int = 0,
    stop_on_grasps: int | None = None,
    actuation_delay: str = "none",
    stop_on_failed_grasp: tuple[float, float] | None = None,
) -> CosimResult:
    """Run the controller in closed loop with the plant FMU.

    Parameters
    ----------
    controller : Controller
        Its ``sample_time`` is the communication step T, s.
    fmu_path : path, optional
        The plant FMU (default: the package's, built on first use). Ignored if ``plant``.
    plant : FMUPlant, optional
        An open plant to reuse across runs (saves extraction and instantiation).
    stop_time : float
        Simulated time, s; the run has round(stop_time / T) samples.
    plant_parameters : dict, optional
        FMU parameters to set (e.g. ``{"m2": 2.2}``); the controller keeps its own model.
    start_state : array_like, shape (6,), optional
        theta1..3 (rad), omega1..3 (rad/s); default the paper's start pose at rest.
    grip : bool
        Drive the FMU's ``grip`` input true: the free gripper closes when it reaches the line.
    target_dx : float, optional
        Target distance ahead of the pivot, m, for the recorded target and the grasp events
        (default: the controller's ``target_dx`` attribute, else 2 l of the plant).
    measurement_noise_std : float
        Standard deviation of Gaussian noise added to the measured angles (rad) the controller
        sees (the recorded ``state`` stays noise-free).
    measurement_noise_rate_std : float
        The same for the measured rates, rad/s.
    seed : int
        Seed of the noise generator.
    stop_on_grasps : int, optional
        End the run at the end of the step in which this many grasps have happened.
    actuation_delay : {"none", "one-sample", "measured"}
        When the torque computed from a measurement reaches the plant (:data:`ACTUATION_DELAYS`).
    stop_on_failed_grasp : (float, float), optional
        (distance m, speed m/s): end the run at the end of the step of a grasp farther than
        that from its target or faster (a campaign needs no more of a failed run).

    Returns
    -------
    CosimResult
    """
    wall_start = _time.perf_counter()
    T = float(controller.sample_time)
    if not (T > 0 and math.isfinite(T)):
        raise ConfigError(f"sample_time: must be > 0, got {T}")
    if not stop_time > 0:
        raise ConfigError(f"stop_time: must be > 0, got {stop_time}")
    if not measurement_noise_std >= 0:
        raise ConfigError(f"noise_std: must be >= 0, got {measurement_noise_std}")
    if not measurement_noise_rate_std >= 0:
        raise ConfigError(f"noise_rate_std: must be >= 0, got {measurement_noise_rate_std}")
    if actuation_delay not in ACTUATION_DELAYS:
        raise ConfigError(
            f"actuation_delay: must be one of {', '.join(ACTUATION_DELAYS)}, "
            f"got {actuation_delay!r}"
        )
    n_samples = max(1, int(round(stop_time / T)))
    start_state = model.PAPER_START_STATE if start_state is None else start_state
    own_plant = plant is None
    plant = FMUPlant(fmu_path) if own_plant else plant
    options = _RunOptions(
        samples=n_samples,
        sample_time=T,
        plant_parameters=dict(plant_parameters or {}),
        start_state=np.asarray(start_state, dtype=float),
        grip=grip,
        target_dx=target_dx,
        noise_std=(measurement_noise_std, measurement_noise_rate_std),
        seed=seed,
        stop_on_grasps=stop_on_grasps,
        actuation_delay=actuation_delay,
        stop_on_failed_grasp=stop_on_failed_grasp,
    )
    try:
        return _run(controller, plant, options, wall_start)
    finally:
        if own_plant:
            plant.close()


def _plant_model(parameters: dict[str, float]) -> model.RobotParameters:
    known = {k: v for k, v in parameters.items() if k in model.RobotParameters.__dataclass_fields__}
    return model.RobotParameters(**known)


@dataclass(frozen=True)
class _RunOptions:
    """What :func:`run_closed_loop` was asked for, checked (see its parameters)."""

    samples: int
    sample_time: float
    plant_parameters: dict[str, float]
    start_state: NDArray
    grip: bool
    target_dx: float | None
    noise_std: tuple[float, float]  # angles rad, rates rad/s
    seed: int
    stop_on_grasps: int | None
    actuation_delay: str
    stop_on_failed_grasp: tuple[float, float] | None


class _Sensor:
    """What the controller sees: the plant's state with seeded Gaussian noise."""

    def __init__(self, angle_std: float, rate_std: float, seed: int) -> None:
        self.angle_std, self.rate_std = angle_std, rate_std
        self._rng = np.random.default_rng(seed)

    def measure(self, state: NDArray) -> NDArray:
        measured = state.copy()
        if self.angle_std > 0 or self.rate_std > 0:
            # Angles and rates drawn together, so a given seed gives the same angle noise
            # whether or not the rates are noisy too.
            draw = self._rng.normal(0.0, 1.0, 6)
            measured[:3] += self.angle_std * draw[:3]
            measured[3:] += self.rate_std * draw[3:]
        return measured


class _StepPart(NamedTuple):
    """One part of a communication step with the torque held: from ``offset`` s after the
    sample, for ``duration`` s, at ``torque`` N m (:meth:`_Actuator.parts`)."""

    offset: float
    duration: float
    torque: float


class _Actuator:
    """When each computed torque reaches the motor (:data:`ACTUATION_DELAYS`)."""

    def __init__(self, delay: str, sample_time: float) -> None:
        self.delay, self.sample_time = delay, sample_time
        self.held = 0.0  # the torque on the motor before the first one is ready, and between

    def parts(self, u: float, computing_time: float) -> tuple[tuple[_StepPart, ...], float]:
        """The coming step as parts of constant torque, and when ``u`` reached the motor, s
        after the sample."""
        T = self.sample_time
        if self.delay == "one-sample":
            parts, self.held = (_StepPart(0.0, T, self.held),), u
            return parts, 0.0
        if self.delay == "measured":
            ready = min(computing_time, T)
            if ready >= T:
                parts = (_StepPart(0.0, T, self.held),)
            elif ready > 0.0:
                parts = (_StepPart(0.0, ready, self.held), _StepPart(ready, T - ready, u))
            else:
                parts = (_StepPart(0.0, T, u),)
            self.held = u
            return parts, ready
        return (_StepPart(0.0, T, u),), 0.0


class _Recorder:
    """One row per sample, preallocated; the outputs by name."""

    def __init__(self, samples: int) -> None:
        n = samples
        self.reals = np.empty((n, len(_REAL_OUTPUTS)))
        self.ints = np.empty((n, len(_INTEGER_OUTPUTS)), dtype=int)
        self.measured = np.empty((n, 6))
        self.u = np.empty(n)
        self.u_command = np.empty(n)
        self.u_applied = np.empty(n)
        self.controller_time = np.empty(n)
        self.actuation_time = np.zeros(n)
        self.motor_energy = np.zeros(n)
        self.target_x = np.empty(n)

    def column(self, name: str, m: int) -> NDArray:
        return self.reals[:m, _REAL_OUTPUTS.index(name)].copy()


class _Verdict:
    """What the samples add up to as they come: the torques outside the bound, and whether
    the run stops (``stop_on_grasps``, ``stop_on_failed_grasp`` of the run options)."""

    def __init__(self, options: _RunOptions, tau_max: float) -> None:
        self.options, self.tau_max = options, tau_max
        self.torque_violations = 0
        self.stopped_on_grasps = self.stopped_on_failed_grasp = False

    def torque(self, u: float, t: float) -> float:
        """The controller's answer as a float, counted if beyond the bound; a non-finite
        one is the controller's error."""
        u = float(u)
        if not math.isfinite(u):
            raise ControllerError(f"controller returned a non-finite torque {u} at t = {t:.6g} s")
        if abs(u) > self.tau_max + TORQUE_VIOLATION_TOLERANCE:
            self.torque_violations += 1
        return u

    def stops(self, grasps: list[GraspEvent], grasped: bool) -> bool:
        """Whether the run ends after this step (``grasped``: the step made the last of
        ``grasps``)."""
        options = self.options
        if options.stop_on_grasps is not None and len(grasps) >= options.stop_on_grasps:
            self.stopped_on_grasps = True
            return True
        if grasped and options.stop_on_failed_grasp is not None:
            event = grasps[-1]
            distance, speed = options.stop_on_failed_grasp
            # "not <=" so that a grasp whose speed could not be located (NaN) fails too.
            if not (event.target_distance_m <= distance and event.gripper_speed_m_s <= speed):
                self.stopped_on_failed_grasp = True
                return True
        return False


def _joint_violations(states: NDArray) -> int:
    """Samples with a joint beyond +-pi (``JOINT_VIOLATION_TOLERANCE`` to spare)."""
    beyond = np.abs(states[:, :3]) > math.pi + JOINT_VIOLATION_TOLERANCE
    return int(np.count_nonzero(np.any(beyond, 1)))


class _Transfers:
    """The plant stepped through each communication step, its grasps located and recorded,
    and the motor energy spent since the last grasp.

    ``locate``: bisect each step with a grasp for the event (the FMU's state saved before
    each part and restored for the bisection, :func:`_locate_grasp`); without it a grasp is
    recorded at its step's end, its speed unknown (NaN).
    """

    def __init__(self, plant: FMUPlant, plant_model: model.RobotParameters, locate: bool) -> None:
        self.plant, self.plant_model, self.locate = plant, plant_model, locate
        self.grasps: list[GraspEvent] = []
        self.energy = 0.0

    def advance(
        self, t: float, parts: tuple[_StepPart, ...], reals: NDArray, ints: tuple[int, ...],
        target_x: float,
    ) -> tuple[NDArray, tuple[int, ...], float]:
        """Step the FMU from the sample at ``t`` over the parts of one communication step,
        from its outputs ``reals``, ``ints`` there; record the grasps, ``target_x`` the
        target's x, m.

        Returns the outputs at the step's end and the motor energy over it, J: the trapezoid
        of |u omega2| over each part; at a grasp the relabelled omega2 after the impact is not
        the motor's rate before it, so that part uses the value at its start only.
        """
        plant = self.plant
        step_energy = 0.0
        for part in parts:
            start = t + part.offset
            saved = plant.save_state() if self.locate else None
            plant.step(start, part.duration, part.torque, may_restore=saved is not None)
            new_reals, new_ints = plant.read()
            w2_start = reals[_OMEGA2]
            grasped = new_ints[_GRASP_COUNT] > ints[_GRASP_COUNT]
            w2_end = w2_start if grasped else new_reals[_OMEGA2]
            energy = 0.5 * part.duration * (abs(part.torque * w2_start)
                                            + abs(part.torque * w2_end))
            step_energy += energy
            self.energy += energy
            if grasped:
                self.grasps.append(self._grasp_event(
                    saved, start, part, ints[_GRASP_COUNT], (reals, new_reals), target_x
                ))
                self.energy = 0.0
            if saved is not None:
                plant.free_state(saved)
            reals, ints = new_reals, new_ints
        return reals, ints, step_energy

    def _grasp_event(
        self, saved: Any, start: float, part: _StepPart, grasps_before: int,
        reals: tuple[NDArray, NDArray], target_x: float,
    ) -> GraspEvent:
        """The grasp of the part that began at ``start`` from the FMU state ``saved`` (None:
        not located), the outputs at the part's start and end in ``reals``."""
        reals_start, reals_end = reals
        plant = self.plant
        pivot_new = float(reals_end[_X_PIVOT])
        loss = float(reals_end[_IMPACT_LOSS] - reals_start[_IMPACT_LOSS])
        event_time, speed, located, y_event = start + part.duration, math.nan, False, 0.0
        if saved is not None:
            found = _locate_grasp(plant, saved, start, part.duration, part.torque, grasps_before)
            if found is not None:
                event_time, before = found
                speed = float(np.linalg.norm(
                    model.gripper_velocity(before[:_N_STATE], self.plant_model)))
                y_event = float(before[_Y_EE])
                located = True
            # Put the FMU back exactly where the uninstrumented step left it.
            plant.restore_state(saved)
            plant.step(start, part.duration, part.torque, may_restore=True)
        return GraspEvent(
            time_s=event_time,
            target_x_m=float(target_x),
            pivot_x_m=pivot_new,
            target_distance_m=float(math.hypot(pivot_new - target_x, y_event)),
            gripper_speed_m_s=speed,
            energy_input_J=float(self.energy),
            impact_loss_J=loss,
            located=located,
        )


class _Collector:
    """Python's cyclic garbage collector kept out of the controller's timed samples.

    Left automatic, a collection starts inside whichever allocation crosses its threshold,
    often in the controller's ``compute``: 0.2-0.7 ms for the youngest generation, 2-3 ms for
    the middle one, tens of ms for a full collection in a campaign worker's large heap, each
    a deadline miss that the controller did not cause. A real-time loop turns the automatic
    collector off and collects in the time it idles between samples; here that is before
    each sample's ``catch_up`` and ``compute`` (the wall time of the co-simulation pays it,
    not the controller's time). At the start the heap is frozen (:func:`gc.freeze`): what
    the set-up made is not traversed again. Generations 0 and 1 are collected at the
    interpreter's own thresholds; generation 2 waits for the end of the run. The collector's
    state is restored afterwards.
    """

    def __enter__(self) -> _Collector:
        self._was_enabled = gc.isenabled()
        self._thresholds = gc.get_threshold()
        gc.disable()
        gc.freeze()
        return self

    def idle(self) -> None:
        """Collect the young generations whose counts have passed their thresholds."""
        young, middle = gc.get_count()[:2]
        if middle >= self._thresholds[1]:
            gc.collect(1)
        elif young >= self._thresholds[0]:
            gc.collect(0)

    def __exit__(self, *exc: object) -> None:
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()


def _run(
    controller: Controller, plant: FMUPlant, options: _RunOptions, wall_start: float
) -> CosimResult:
    n, T = options.samples, options.sample_time
    parameters = plant.start(options.plant_parameters, options.start_state, options.grip)
    plant_model = _plant_model(parameters)
    tau_max = parameters.get("tau_max", plant_model.tau_max)
    target_dx = options.target_dx
    if target_dx is None:
        target_dx = float(getattr(controller, "target_dx", 2.0 * plant_model.l))
    sensor = _Sensor(*options.noise_std, options.seed)
    actuator = _Actuator(options.actuation_delay, T)
    record = _Recorder(n)
    transfers = _Transfers(plant, plant_model, locate=options.grip and plant.can_save_state)

    reals, ints = plant.read()
    verdict = _Verdict(options, tau_max)
    k = 0
    with progress.bar(n, "closed loop", "sample") as bar, _Collector() as collector:
        if options.grip:
            bar.set(grasps=0)
        for k in range(n):
            t = k * T
            record.reals[k] = reals
            record.ints[k] = ints
            record.target_x[k] = reals[_X_PIVOT] + target_dx
            state = sensor.measure(reals[:_N_STATE])
            record.measured[k] = state
            meas = Measurement(
                time=t,
                state=state,
                pivot_x=float(reals[_X_PIVOT]),
                grasp_count=ints[_GRASP_COUNT],
                support_arm=ints[_SUPPORT_ARM],
                previous_actuation=float(record.actuation_time[k - 1]) if k else None,
            )
            if k == 0:
                controller.reset(meas)
            collector.idle()  # between samples, not in the controller's time
            catch_up = getattr(controller, "catch_up", None)
            if catch_up is not None:
                catch_up(meas)  # background work gets the real time a real loop sleeps
            tic = _time.perf_counter()
            u = controller.compute(meas)
            record.controller_time[k] = _time.perf_counter() - tic
            u = verdict.torque(u, t)
            if options.grip:
                # A controller may hold the gripper open for this step (Controller).
                plant.set_grip(not getattr(controller, "gripper_open", False))
            record.u_command[k] = u
            parts, record.actuation_time[k] = actuator.parts(u, record.controller_time[k])
            deferred = getattr(controller, "after_answer", None)
            if deferred is not None:
                # Work the controller does once its torque is out: it counts towards the
                # sample's computing time (the deadline), not the torque's delay.
                tic = _time.perf_counter()
                deferred()
                record.controller_time[k] += _time.perf_counter() - tic
            record.u[k] = parts[-1].torque
            grasps_before = len(transfers.grasps)
            new_reals, new_ints, record.motor_energy[k] = transfers.advance(
                t, parts, reals, ints, record.target_x[k]
            )
            record.u_applied[k] = new_reals[_U_APPLIED]
            reals, ints = new_reals, new_ints
            grasped = len(transfers.grasps) > grasps_before
            if grasped:
                bar.set(grasps=len(transfers.grasps))
            bar.update()
            if verdict.stops(transfers.grasps, grasped):
                break
    m = k + 1
    state_log = record.reals[:m, :_N_STATE]
    return CosimResult(
        time=np.arange(m) * T,
        state=state_log.copy(),
        measured_state=record.measured[:m],
        u=record.u[:m],
        u_applied=record.u_applied[:m],
        u_command=record.u_command[:m],
        x_ee=record.column("x_ee", m),
        y_ee=record.column("y_ee", m),
        energy=record.column("energy", m),
        x_pivot=record.column("x_pivot", m),
        grasp_count=record.ints[:m, _GRASP_COUNT].copy(),
        support_arm=record.ints[:m, _SUPPORT_ARM].copy(),
        impact_loss_J=record.column("impact_loss_J", m),
        controller_time_s=record.controller_time[:m],
        actuation_time_s=record.actuation_time[:m],
        motor_energy_J=record.motor_energy[:m],
        target_x=record.target_x[:m],
        final_time=m * T,
        final_state=reals[:_N_STATE].copy(),
        sample_time=T,
        target_dx=float(target_dx),
        tau_max=float(tau_max),
        plant_parameters=parameters,
        controller_stats=controller.stats,
        grasps=transfers.grasps,
        torque_violations=verdict.torque_violations,
        joint_violations=_joint_violations(state_log),
        wall_time_s=_time.perf_counter() - wall_start,
        stopped_on_grasps=verdict.stopped_on_grasps,
        actuation_delay=options.actuation_delay,
        stopped_on_failed_grasp=verdict.stopped_on_failed_grasp,
    )
