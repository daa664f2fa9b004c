"""The package's Python entry points, re-exported flat (``brachiation_cosim.run_simulation``
& co.).

Each is a thin, documented door to the module that does the work (the command line calls
the same functions)::

    import brachiation_cosim as bc

    outcome = bc.run_simulation(preset="grasp_window", target_dx=0.9, plant={"m2": 2.2})
    outcome.success, outcome.metrics["grasps"][0]["gripper_speed_m_s"]
    bc.build_fmu("BrachiationRobot.fmu")
    bc.analyze(preset="paper", out="analysis")
    bc.capture_limits([0.9])
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["RunOutcome", "run_simulation", "build_fmu", "analyze", "capture_limits"]


@dataclass(frozen=True)
class RunOutcome:
    """What :func:`run_simulation` returns.

    Attributes
    ----------
    config : RunConfig
        The resolved configuration that ran.
    result : CosimResult
        The recorded co-simulation: times, states, torques, grasps (SI units).
    metrics : dict
        The content of ``metrics.json`` (success, grasps, energy, timings).
    """

    config: Any
    result: Any
    metrics: dict[str, Any]

    @property
    def success(self) -> bool:
        """The run's verdict (every requested grasp on target and slow, within bounds)."""
        return bool(self.metrics["success"])


def run_simulation(
    config: Any = None,
    *,
    preset: str | None = None,
    out: str | Path | None = None,
    animate: bool = False,
    fmu_path: str | Path | None = None,
    **keys: Any,
) -> RunOutcome:
    """Run one closed-loop co-simulation, as ``brachiation-cosim run`` does.

    Parameters
    ----------
    config : RunConfig, dict, path or None
        A resolved configuration, a run document (the keys of a TOML config), or the path of
        a TOML file; None starts from ``preset`` alone.
    preset : str, optional
        The preset to start from when ``config`` names none (default ``"paper"``).
    out : path, optional
        Write trajectory.csv, metrics.json and the figures there.
    animate : bool
        Also write brachiation.gif (with ``out``).
    fmu_path : path, optional
        The plant FMU (default: the project's, built on first use).
    **keys
        Further run keys on top of ``config`` (``target_dx=0.9``, ``plant={"m2": 2.2}``,
        ``cycles=5``, ``noise_std=1e-3``, ...).

    Raises
    ------
    ConfigError
        A bad key or value, one line naming it.
    """
    from .config import RunConfig, load_config, resolve_config, with_overrides
    from .run import execute

    if isinstance(config, (str, Path)):
        config = load_config(config, preset=preset)
    if isinstance(config, RunConfig):
        config = with_overrides(config, **keys) if keys else config
    else:
        config = resolve_config({**(config or {}), **keys}, preset=preset)
    result, metrics = execute(config, out, animate=animate, fmu_path=fmu_path)
    return RunOutcome(config=config, result=result, metrics=metrics)


def build_fmu(path: str | Path = "BrachiationRobot.fmu") -> Path:
    """Compile the FMU from ``fmu/`` and write it to ``path`` (see :mod:`brachiation_cosim.fmu`)."""
    from .fmu import build_fmu as _build

    return _build(path)


def analyze(
    *,
    preset: str = "paper",
    trajectory: str | Path | None = None,
    out: str | Path = "analysis",
    fmu_path: str | Path | None = None,
) -> dict[str, Path]:
    """Write the controllability report of a preset's run or of a ``trajectory.csv``.

    Returns the written files by name (report.md, report.html, analysis.json, figures); see
    :mod:`brachiation_cosim.analysis.report`.
    """
    from .analysis.report import write_report
    from .analysis.study import full_study
    from .analysis.trajectory import load_trajectory, preset_trajectory
    from .model import RobotParameters

    source = load_trajectory(trajectory) if trajectory else preset_trajectory(preset)
    study = full_study(source, source.params or RobotParameters(), fmu_path)
    return write_report(study, Path(out))


def capture_limits(spacings: list[float], **kwargs: Any) -> list[dict[str, Any]]:
    """Apex windows and success bounds of slow grasps at ``spacings`` (m); see
    :func:`brachiation_cosim.analysis.capture_limits.capture_limits`."""
    from .analysis.capture_limits import capture_limits as _limits

    return _limits(spacings, **kwargs)
