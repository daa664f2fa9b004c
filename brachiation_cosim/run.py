"""``brachiation-cosim run``: a closed-loop co-simulation of the plant FMU and a controller.

Writes trajectory.csv, metrics.json, joints.png, xy.png, torque.png (and brachiation.gif with
``--animate``) to ``--out`` and prints a short summary table. Bad input (unknown preset, bad
TOML key, unknown plant parameter...) ends with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .config import (
    RunConfig,
    available_presets,
    load_config,
    parse_assignments,
    resolve_config,
    with_overrides,
)
from .cosim import ACTUATION_DELAYS
from .errors import ConfigError, OutputError

__all__ = [
    "closed_loop", "command", "configure_parser", "execute", "parse_plant_params",
    "planning_warnings",
]

def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``run`` to its sub-parser."""
    from .config import available_presets

    parser.epilog = (
        "A TOML config (--config) holds every key of a run: the top-level keys (stop_time, "
        "target_dx, cycles, noise_std, ...), [model] and [plant] tables of parameters, and a "
        "table per controller kind; the options above override it. The keys, their units "
        "and defaults: the module docstring of brachiation_cosim/config.py and the settings "
        "classes it names (python -c 'import brachiation_cosim.config as c; help(c)')."
    )
    parser.add_argument(
        "--preset",
        default=None,
        help="start from this preset (default: grasp_window, the robust controller): "
        + ", ".join(sorted(available_presets())),
    )
    parser.add_argument("--config", type=Path, default=None, help="TOML file of run keys")
    parser.add_argument("--stop-time", type=float, default=None, help="simulated time, s")
    parser.add_argument(
        "--out", type=Path, default=Path("brachiation-run"), help="output directory"
    )
    parser.add_argument(
        "--plant-param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set an FMU parameter (the controller keeps its nominal model); repeatable",
    )
    parser.add_argument(
        "--cycles", type=int, default=None, help="grasp K times (grip on), stop after the K-th"
    )
    parser.add_argument(
        "--target-dx",
        type=float,
        default=None,
        metavar="DX",
        help="spacing of the grasps along the line, m (default 2 l; the tuned preset starts "
        "hanging from two rungs DX apart)",
    )
    parser.add_argument("--animate", action="store_true", help="also write brachiation.gif")
    parser.add_argument(
        "--energy-reference",
        action="store_true",
        help="also solve the plant's minimum-energy transfer (CasADi + IPOPT) for metrics.json",
    )
    parser.add_argument(
        "--noise", type=float, default=None, help="std of measurement noise on the angles, rad"
    )
    parser.add_argument(
        "--noise-rate", type=float, default=None, help="std of noise on the measured rates, rad/s"
    )
    parser.add_argument(
        "--actuation-delay",
        choices=ACTUATION_DELAYS,
        default=None,
        help="apply each torque one sample after the measurement it was computed from, or "
        "when the controller has computed it (measured)",
    )
    parser.add_argument(
        "--deadline",
        type=float,
        default=None,
        metavar="SECONDS",
        help="the controller's computing budget per sample; metrics.json counts the samples "
        "over it (default 0.002)",
    )
    parser.add_argument("--seed", type=int, default=None, help="seed of the noise")
    parser.add_argument("--fmu", type=Path, default=None, help="plant FMU (default: built-in)")


#: The preset of ``brachiation-cosim run`` when neither ``--preset`` nor the ``--config`` file
#: names one: the package's robust brachiation controller (``--preset paper`` is the paper).
DEFAULT_PRESET = "grasp_window"

#: Time a transfer may take from its release to its grasp, s (the success window: the
#: grasp_window controller's four attempts, a swing and three swings back and forth).
TRANSFER_TIME_S = 6.5


def parse_plant_params(items: list[str]) -> dict[str, float]:
    """``["m2=2.2", ...]`` -> ``{"m2": 2.2}``; malformed items raise ConfigError naming them.

    Names are checked against the FMU's parameters later, when the plant is opened.
    """
    return parse_assignments(items, "--plant-param")


def _config_from_args(args: argparse.Namespace) -> RunConfig:
    if args.preset is not None and args.preset not in available_presets():
        known = ", ".join(available_presets())
        raise ConfigError(f"--preset: unknown preset {args.preset!r} (known: {known})")
    if args.config is not None:
        config = load_config(args.config, preset=args.preset or DEFAULT_PRESET)
        if args.preset is not None and config.preset != args.preset:
            raise ConfigError(
                f"--preset {args.preset} conflicts with preset = {config.preset!r} in {args.config}"
            )
    else:
        config = resolve_config(preset=args.preset or DEFAULT_PRESET)
    changes: dict = {}
    if args.stop_time is not None:
        changes["stop_time"] = float(args.stop_time)
    if args.cycles is not None:
        changes["cycles"] = int(args.cycles)
        if args.stop_time is None:
            # Each transfer may take up to TRANSFER_TIME_S after its release, so a
            # K-cycle run needs K of them; the run stops at the K-th grasp anyway.
            changes["stop_time"] = max(config.stop_time, int(args.cycles) * TRANSFER_TIME_S)
    if args.target_dx is not None:
        changes["target_dx"] = float(args.target_dx)
    if args.noise is not None:
        changes["noise_std"] = float(args.noise)
    if args.energy_reference:
        changes["energy_reference"] = True
    if args.noise_rate is not None:
        changes["noise_rate_std"] = float(args.noise_rate)
    if args.actuation_delay is not None:
        changes["actuation_delay"] = args.actuation_delay
    if args.deadline is not None:
        changes["deadline_s"] = args.deadline
    if args.seed is not None:
        changes["seed"] = int(args.seed)
    if args.plant_param:
        changes["plant"] = {**config.plant, **parse_plant_params(args.plant_param)}
    try:
        return with_overrides(config, **changes) if changes else config
    except ConfigError as exc:
        raise ConfigError(f"command line: {exc}") from None


def execute(
    config: RunConfig,
    out_dir: str | Path | None = None,
    *,
    animate: bool = False,
    fmu_path: str | Path | None = None,
    command_line: list[str] | None = None,
):
    """Run a configuration; write the outputs if ``out_dir``. Returns (result, metrics).

    BLAS and OpenMP run on one thread meanwhile (:mod:`brachiation_cosim.threads`). With
    ``out_dir`` the folder is locked for the whole run: a second run into it fails at once
    with :class:`~brachiation_cosim.errors.OutputError`. ``command_line`` is recorded in
    metrics.json.
    """
    from .threads import single_threaded

    with single_threaded(), _output_lock(out_dir):
        return _execute(
            config, out_dir, animate=animate, fmu_path=fmu_path, command_line=command_line,
        )


@contextlib.contextmanager
def _output_lock(out_dir: str | Path | None) -> Iterator[None]:
    """An exclusive lock on ``out_dir`` (a ``.run.lock`` file in it) while a run writes there."""
    if out_dir is None:
        yield
        return
    import fcntl

    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".run.lock", "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputError(
                f"--out {folder}: another run is writing into this folder"
            ) from None
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def closed_loop(config: RunConfig, controller: Any, plant: Any) -> Any:
    """The closed loop of ``config`` with ``controller`` on an open ``plant``.

    Returns the :class:`~brachiation_cosim.cosim.CosimResult` of
    :func:`~brachiation_cosim.cosim.run_closed_loop` with the config's stop time, plant
    parameters, start, grip, noise, actuation delay and stops.
    """
    from .cosim import run_closed_loop

    return run_closed_loop(
        controller,
        plant=plant,
        stop_time=config.stop_time,
        plant_parameters=config.plant,
        start_state=config.initial_state,
        grip=config.grip_enabled,
        target_dx=config.target_distance,
        measurement_noise_std=config.noise_std,
        measurement_noise_rate_std=config.noise_rate_std,
        actuation_delay=config.actuation_delay,
        stop_on_failed_grasp=(
            (config.success_distance_m, config.success_speed_m_s)
            if config.stop_on_failure
            else None
        ),
        seed=config.seed,
        stop_on_grasps=config.stop_on_grasps,
    )


def _execute(
    config: RunConfig,
    out_dir: str | Path | None,
    *,
    animate: bool,
    fmu_path: str | Path | None,
    command_line: list[str] | None,
):
    from .cosim import FMUPlant
    from .results import compute_metrics, write_outputs

    with FMUPlant(fmu_path, fmi_version=config.fmi_version) as plant:
        # The FMU checks the plant before the controller plans: a value it refuses is the
        # run's one error, not one after seconds of planning.
        plant.start(config.plant, config.initial_state, config.grip_enabled)
        controller = config.build_controller()
        result = closed_loop(config, controller, plant)
    from . import __version__

    extra = {
        "version": __version__,
        "command_line": command_line,
        "stopped_on_failed_grasp": result.stopped_on_failed_grasp,
        "preset": config.preset,
        "controller": config.controller,
        "config_source": config.source,
        "config": config.to_document(),
    }
    planning = getattr(controller, "planning_summary", None)
    if planning is not None:
        extra["planning"] = planning()
    if config.energy_reference:
        from .analysis.energy_reference import reference_metrics
        from .cosim import _plant_model

        plant = _plant_model(result.plant_parameters)
        extra.update(reference_metrics(
            plant, config.target_distance, start_state=config.initial_state,
            durations=config.energy_reference_durations,
        ))
    relaxed = getattr(controller, "relaxed_state_bounds", None)
    if relaxed is not None:
        extra["relaxed_state_bounds"] = int(relaxed)
    metrics = compute_metrics(
        result,
        success_distance_m=config.success_distance_m,
        success_speed_m_s=config.success_speed_m_s,
        cycles=config.cycles,
        deadline_s=config.deadline_s,
        extra=extra,
    )
    if out_dir is not None:
        write_outputs(result, metrics, out_dir, animate=animate, title=f"preset {config.preset}")
    return result, metrics


def planning_warnings(metrics: dict, target_dx: float, arm_length: float) -> list[str]:
    """One warning line per offline swing the planner did not find (from metrics.json).

    Only planners that report convergence per swing (``converged``, ``terminal_residual``:
    the tuned preset's) can be warned about; others' swings are skipped.
    """
    hint = (
        f"below 2 l = {2 * arm_length:g} m the gait is measured at 1.6-1.98 l (five "
        'transfers at 1.6-1.7 l) from start_state = "rungs"'
        if target_dx < 2 * arm_length * (1 - 1e-9)
        else "try other [tuned] settings"
    )
    return [
        f"warning: planned swing {index} did not converge (terminal residual "
        f"{swing['terminal_residual']:.3g}); its transfer will likely fail "
        f"(target_dx {target_dx:g} m: {hint})"
        for index, swing in enumerate(metrics.get("planning", {}).get("offline_swings", []), 1)
        if not swing.get("converged", True)
    ]


def command(args: argparse.Namespace) -> int:
    """Run the co-simulation and write its outputs; exit status 0 (success is in metrics)."""
    from .results import summary_table

    started = time.perf_counter()
    config = _config_from_args(args)
    _, metrics = execute(
        config,
        args.out,
        animate=args.animate,
        fmu_path=args.fmu,
        command_line=["brachiation-cosim", "run", *sys.argv[2:]] if sys.argv[1:2] == ["run"]
        else None,
    )
    print(f"brachiation-cosim run: preset {config.preset}, controller {config.controller}")
    for line in planning_warnings(metrics, config.target_distance, config.model.l):
        print(line, file=sys.stderr)
    elapsed = time.perf_counter() - started
    print(summary_table(
        metrics, [("command wall time", f"{elapsed:.3f} s (planning and outputs included)")]
    ))
    print(f"outputs in {args.out}")
    return 0
