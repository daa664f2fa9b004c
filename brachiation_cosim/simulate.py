"""``brachiation-cosim simulate``: the plant FMU open loop (u = 0), simulated with fmpy.

The free swing from the paper's start pose (-pi, 0, 0), at rest, or from any start values
given as ``name=value``. Prints a short summary (final angles, free gripper position, energy
change) and optionally writes the trajectory as CSV.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .config import parse_assignments
from .errors import ConfigError, FMUError
from .fmu import recording_callbacks
from .model import STATE_NAMES

__all__ = ["OUTPUTS", "parse_start_values", "simulate_free_swing", "configure_parser", "command"]

#: Variables recorded (besides time), in CSV column order.
OUTPUTS = (
    *STATE_NAMES,
    "x_ee",
    "y_ee",
    "energy",
    "u_applied",
)


def parse_start_values(items: list[str], settable: set[str]) -> dict[str, float]:
    """Parse ``name=value`` items into start values.

    Parameters
    ----------
    items : list of str
        ``name=value`` strings, value a float (SI units of the variable).
    settable : set of str
        Names that accept a start value.

    Raises
    ------
    ConfigError
        Naming the item that is malformed, unknown or not a finite number.
    """
    return parse_assignments(items, "--start-values", settable)


def simulate_free_swing(
    fmu_path: str | Path,
    stop_time: float = 3.0,
    interface: str = "cs",
    output_interval: float = 0.01,
    start_values: dict[str, float] | None = None,
) -> NDArray:
    """Simulate the FMU with u = 0 and return fmpy's structured result array.

    Parameters
    ----------
    fmu_path : path
        The FMU.
    stop_time : float
        End time, s (> 0).
    interface : {"cs", "me"}
        Co-Simulation (the FMU's own integrator) or Model Exchange (fmpy's CVode).
    output_interval : float
        Output (and, in CS, communication) interval, s (> 0).
    start_values : dict, optional
        Start values by variable name (parameters, states).

    Returns
    -------
    ndarray
        Structured array with fields ``time`` and :data:`OUTPUTS`. In Model Exchange fmpy
        records the outputs just before and just after every event, so each event's time
        appears in two rows (the FMU's event indicators watch the gripper's height for the
        capture logic, so a free swing has events too).
    """
    from fmpy import extract, read_model_description, simulate_fmu
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Model, FMU2Slave

    if not (stop_time > 0 and math.isfinite(stop_time)):
        raise ConfigError(f"--stop-time must be positive and finite, got {stop_time}")
    if not (output_interval > 0 and math.isfinite(output_interval)):
        raise ConfigError(f"--output-interval must be positive and finite, got {output_interval}")
    if interface not in ("cs", "me"):
        raise ConfigError(f"--interface must be cs or me, got {interface!r}")
    errors: list[str] = []
    # Our own instance with our own callbacks: passing `logger=` to simulate_fmu would
    # re-point fmpy's process-wide logger proxy at a callback that is freed when the call
    # returns, and crash later FMU instances that log (seen with fmpy 0.3.32).
    callbacks = recording_callbacks(errors)
    md = read_model_description(str(fmu_path))
    with tempfile.TemporaryDirectory(prefix="brachiation-simulate-") as tmp:
        unzipdir = extract(str(fmu_path), tmp)
        cls = FMU2Slave if interface == "cs" else FMU2Model
        fmu = cls(
            guid=md.guid,
            unzipDirectory=unzipdir,
            modelIdentifier="BrachiationRobot",
            instanceName="simulate",
        )
        try:
            fmu.instantiate(callbacks=callbacks)
            return simulate_fmu(
                unzipdir,
                fmu_instance=fmu,
                model_description=md,
                fmi_type="CoSimulation" if interface == "cs" else "ModelExchange",
                stop_time=stop_time,
                output_interval=output_interval,
                start_values=dict(start_values or {}),
                output=list(OUTPUTS),
            )
        except FMICallException as exc:
            detail = "; ".join(errors) or str(exc)
            raise FMUError(f"simulation failed: {detail}") from exc
        finally:
            if getattr(fmu, "component", None) is not None:
                fmu.freeInstance()
            else:
                fmu.freeLibrary()


def _settable_names(fmu_path: Path) -> set[str]:
    from fmpy import read_model_description

    md = read_model_description(str(fmu_path))
    return {
        v.name
        for v in md.modelVariables
        if v.causality == "parameter" or (v.causality == "output" and v.initial == "exact")
    }


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``brachiation-cosim simulate``."""
    parser.add_argument("--stop-time", type=float, default=3.0, help="end time, s (default 3)")
    parser.add_argument(
        "--interface", choices=("cs", "me"), default="cs", help="FMI interface (default cs)"
    )
    parser.add_argument(
        "--output-interval", type=float, default=0.01, help="output interval, s (default 0.01)"
    )
    parser.add_argument(
        "--start-values",
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help="start values, e.g. theta1=-1.5708 fv1=0",
    )
    parser.add_argument("--out", type=Path, default=None, help="write the trajectory to FILE.csv")
    parser.add_argument(
        "--fmu", type=Path, default=None, help="FMU to use (default: build/cache from fmu/)"
    )


def command(args: argparse.Namespace) -> int:
    """Run the free swing and print the summary."""
    from .fmu import default_fmu_path

    fmu_path = args.fmu or default_fmu_path()
    if not Path(fmu_path).is_file():
        raise ConfigError(f"--fmu {fmu_path}: no such file")
    start_values = parse_start_values(args.start_values, _settable_names(Path(fmu_path)))
    result = simulate_free_swing(
        fmu_path, args.stop_time, args.interface, args.output_interval, start_values
    )
    final = result[-1]
    energy = result["energy"]
    print(f"free swing, {args.interface.upper()}, 0 .. {final['time']:g} s, u = 0 ({fmu_path})")
    print(
        "final angles (rad): "
        + ", ".join(f"theta{i} = {final[f'theta{i}']:+.6f}" for i in (1, 2, 3))
    )
    print(f"free gripper (m):   x = {final['x_ee']:+.6f}, y = {final['y_ee']:+.6f}")
    deviation = np.max(np.abs(energy - energy[0]))
    print(
        f"energy (J):         start {energy[0]:+.9f}, end {energy[-1]:+.9f}, "
        f"change {energy[-1] - energy[0]:+.3e}, max |E - E0| {deviation:.3e}"
    )
    events = int(np.count_nonzero(np.diff(result["time"]) == 0.0))
    if events:
        print(f"events:             {events}, each in two rows of the same time (before, after)")
    if args.out is not None:
        header = ",".join(("time",) + OUTPUTS)
        columns = np.column_stack([result[name] for name in ("time",) + OUTPUTS])
        args.out.parent.mkdir(parents=True, exist_ok=True)
        np.savetxt(args.out, columns, delimiter=",", header=header, comments="", fmt="%.12g")
        print(f"wrote {args.out} ({len(result)} rows)")
    return 0
