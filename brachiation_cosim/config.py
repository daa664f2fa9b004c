"""Run configurations: presets, TOML files and their validation.

A run configuration is one TOML document (a preset is the same document as a Python dict)::

    preset = "paper"            # optional: start from this preset, then apply this file
                                # (when none is named: "paper" here, "grasp_window" in the
                                # `brachiation-cosim run` command)
    controller = "paper_lmpc"   # the controller kind; its keys live in the table of that name
    stop_time = 3.0             # s
    start_state = [-3.141592653589793, 0, 0, 0, 0, 0]   # theta1..3 (rad), omega1..3 (rad/s),
                                # or "rungs": at rest with both grippers on the line one
                                # target_dx apart (model.rungs_start_state; at 2 l the above)
    target_dx = 1.0             # m ahead of the pivot along the line (default 2 l of [model])
    grip = false                # close the free gripper when it reaches the line
    cycles = 1                  # stop after this many grasps (implies grip = true)
    noise_std = 0.0             # rad, Gaussian noise on the measured angles
    noise_rate_std = 0.0        # rad/s, Gaussian noise on the measured rates
    actuation_delay = "none"    # or "one-sample": u(k) reaches the plant at sample k + 1,
                                # or "measured": after the controller's computing time
    deadline_s = 0.002          # computing budget per sample; metrics count the misses
    stop_on_failure = false     # end the run at the first grasp that misses the criterion
    energy_reference = false    # also solve the minimum-energy transfer of the plant (IPOPT)
                                # and report it in metrics.json (energy_reference_J)
    energy_reference_durations = [1.0]   # s: the fixed swing durations it tries (the least
                                # energy of them is the reference)
    seed = 0
    fmi_version = 2             # the plant FMU's FMI version, 2 or 3 (the same model; default
                                # 2, or the version of the FMU that --fmu names)
    success_distance_m = 0.01
    success_speed_m_s = 0.1

    [model]                     # the controller's nominal RobotParameters
    m2 = 2.0
    [plant]                     # FMU parameters (the plant), independent of [model]
    m2 = 2.2
    [paper_lmpc]                # keys of PaperLMPCSettings
    horizon = 2
    Q = [[5.0, 0.0], [0.0, 150.0]]

Controller kinds are a registry, :data:`CONTROLLER_KINDS`: kind name -> the ``"module:Class"``
of its settings, a frozen dataclass whose fields are the keys of the kind's table, with
``validate()`` (raises :class:`ConfigError` naming the key), and that of its controller, whose
classmethod ``from_settings(settings, model_params, run)`` makes the controller of a run. The
settings do not import their controller: both are named here. A kind's settings module may
also define ``PRESETS: dict[str, dict]`` (documents as above); they are merged into
:func:`available_presets` lazily, so a controller module registers its own presets without
editing this file. Every error is a :class:`~brachiation_cosim.errors.ConfigError` with a
one-line message naming the key (and the file).
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import math
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .cosim import ACTUATION_DELAYS, DEADLINE_S
from .errors import ConfigError
from .fmu import FMI_VERSIONS
from .model import PAPER_START_STATE, RobotParameters, rungs_start_state

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "CONTROLLER_KINDS",
    "PRESETS",
    "PaperLMPCSettings",
    "RunConfig",
    "available_presets",
    "check_psd",
    "controller_settings_class",
    "load_config",
    "parse_assignments",
    "resolve_config",
]

#: Tolerance of the positive semi-definiteness check of weight matrices: the smallest
#: eigenvalue may be negative by at most this fraction of the largest |eigenvalue| (round-off
#: of a matrix typed with ~16 digits), and by at most 1e-12 absolutely for a zero matrix.
PSD_RELATIVE_TOLERANCE = 1e-10
#: Asymmetry allowed in a weight matrix, relative to its largest entry.
SYMMETRY_TOLERANCE = 1e-12



def parse_assignments(
    items: list[str], option: str, allowed: set[str] | None = None
) -> dict[str, float]:
    """Parse command-line ``NAME=VALUE`` items (``--plant-param m2=2.2``) into floats.

    Parameters
    ----------
    items : list of str
        ``name=value`` strings, value a float in the SI unit of the variable.
    option : str
        The option they came from, for the error messages (e.g. ``"--plant-param"``).
    allowed : set of str, optional
        Names that may be set; any name if None (the caller checks later).

    Raises
    ------
    ConfigError
        One line naming the item that is malformed, unknown or not a finite number.
    """
    values: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ConfigError(f"{option} {item!r}: expected NAME=VALUE")
        if allowed is not None and name not in allowed:
            choices = ", ".join(sorted(allowed))
            raise ConfigError(f"{option}: {name!r} is not settable (choose from {choices})")
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"{option} {name}: {text!r} is not a number") from None
        if not math.isfinite(value):
            raise ConfigError(f"{option} {name}: must be finite, got {text!r}")
        values[name] = value
    return values

def check_paper_cost(settings: Any) -> None:
    """The checks of the settings that carry the paper's cost and bounds (``sample_time``,
    ``Q``, ``R``, ``theta_min``, ``theta_max``): raise ConfigError naming the first bad key."""
    if settings.sample_time <= 0:
        raise ConfigError(f"sample_time: must be > 0, got {settings.sample_time}")
    check_psd("Q", settings.Q, 2)
    if settings.R <= 0:
        raise ConfigError(f"R: must be > 0, got {settings.R}")
    if settings.theta_min >= settings.theta_max:
        raise ConfigError("theta_min: must be below theta_max")


def check_psd(name: str, matrix: Any, size: int) -> np.ndarray:
    """Return ``matrix`` as a (size, size) array, or raise ConfigError naming ``name``.

    Checks: finite, square of the given size, symmetric (to SYMMETRY_TOLERANCE), and positive
    semi-definite (smallest eigenvalue >= -PSD_RELATIVE_TOLERANCE * largest |eigenvalue|).
    """
    try:
        array = np.asarray(matrix, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: must be a {size}x{size} matrix of numbers") from None
    if array.shape != (size, size):
        raise ConfigError(f"{name}: must be a {size}x{size} matrix, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"{name}: entries must be finite")
    scale = max(float(np.max(np.abs(array))), 1e-300)
    if np.max(np.abs(array - array.T)) > SYMMETRY_TOLERANCE * scale:
        raise ConfigError(f"{name}: must be symmetric")
    eigenvalues = np.linalg.eigvalsh(array)
    tolerance = max(PSD_RELATIVE_TOLERANCE * float(np.max(np.abs(eigenvalues))), 1e-12)
    if eigenvalues[0] < -tolerance:
        raise ConfigError(
            f"{name}: not positive semi-definite (smallest eigenvalue {eigenvalues[0]:.6g})"
        )
    return array


#: The longest prediction horizon the paper's controller accepts, samples.
MAX_HORIZON = 1000


@dataclass(frozen=True)
class PaperLMPCSettings:
    """Keys of the ``[paper_lmpc]`` table: the paper's LMPC (defaults = the paper, section 4).

    Attributes
    ----------
    horizon : int
        Prediction horizon N (stages 1..N weighted), >= 1.
    control_horizon : int
        Nu, 1..N; 0 means Nu = N (the paper).
    sample_time : float
        T, s, > 0.
    Q : 2x2 matrix
        Weight of the gripper position error, 1/m^2, symmetric PSD.
    R : float
        Weight of the torque, 1/(N m)^2, > 0 (makes the QP strictly convex).
    theta_min, theta_max : float
        Joint bounds of eq. 23, rad.
    max_iter : int
        ProxSuite's limit of outer iterations, >= 1 (see controllers/lmpc_core.py).
    """

    horizon: int = 2
    control_horizon: int = 0
    sample_time: float = 0.01
    Q: tuple[tuple[float, ...], ...] = ((5.0, 0.0), (0.0, 150.0))
    R: float = 1.0
    theta_min: float = -math.pi
    theta_max: float = math.pi
    max_iter: int = 100

    def validate(self) -> None:
        """Raise ConfigError naming the first bad key."""
        # The QP is dense in the horizon's stages: 1000 stages (10 s) is already a 1000 x 1000
        # Hessian a sample; more is a typo, not a controller.
        if not 1 <= self.horizon <= MAX_HORIZON:
            raise ConfigError(f"horizon: must be in 1..{MAX_HORIZON}, got {self.horizon}")
        if not 0 <= self.control_horizon <= self.horizon:
            raise ConfigError(
                f"control_horizon: must be in 0..horizon={self.horizon}, got {self.control_horizon}"
            )
        check_paper_cost(self)
        if self.max_iter < 1:
            raise ConfigError(f"max_iter: must be >= 1, got {self.max_iter}")



#: Controller kind -> ("module:Class" of its settings dataclass, "module:Class" of its
#: controller) (see the module docstring).
CONTROLLER_KINDS: dict[str, tuple[str, str]] = {
    "paper_lmpc": (
        "brachiation_cosim.config:PaperLMPCSettings",
        "brachiation_cosim.controllers.paper_lmpc:PaperLMPC",
    ),
    "tuned": (
        "brachiation_cosim.controllers.tuned_gaits:TunedSettings",
        "brachiation_cosim.controllers.tuned:TunedController",
    ),
    "grasp_window": (
        "brachiation_cosim.controllers.grasp_window_settings:GraspWindowSettings",
        "brachiation_cosim.controllers.grasp_window:GraspWindowController",
    ),
    "grasp_window_nmpc": (
        "brachiation_cosim.controllers.grasp_window_nmpc:GraspWindowNMPCSettings",
        "brachiation_cosim.controllers.grasp_window_nmpc:GraspWindowNMPC",
    ),
    "nmpc": (
        "brachiation_cosim.controllers.nmpc:NMPCSettings",
        "brachiation_cosim.controllers.nmpc:NonlinearMPC",
    ),
    "nmpc_rti": (
        "brachiation_cosim.controllers.nmpc:NMPCRTISettings",
        "brachiation_cosim.controllers.nmpc:NonlinearMPC",
    ),
}

#: Presets defined here; controller modules add theirs through a module-level PRESETS dict.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "controller": "paper_lmpc",
        "stop_time": 3.0,
        "start_state": [float(v) for v in PAPER_START_STATE],
        "grip": False,
        "paper_lmpc": {},  # the PaperLMPCSettings defaults are the paper's values
    },
}


def controller_settings_class(kind: str, where: str = "controller") -> type:
    """The settings dataclass of a controller kind (imports its module)."""
    return _registered(kind, 0, where)


def controller_class(kind: str, where: str = "controller") -> type:
    """The controller class of a controller kind (imports its module)."""
    return _registered(kind, 1, where)


def _registered(kind: str, index: int, where: str) -> type:
    if kind not in CONTROLLER_KINDS:
        raise ConfigError(
            f"{where}: unknown controller kind {kind!r} (known: {', '.join(CONTROLLER_KINDS)})"
        )
    module_name, class_name = CONTROLLER_KINDS[kind][index].split(":")
    module = importlib.import_module(module_name)  # every registered kind's module exists
    try:
        return getattr(module, class_name)
    except AttributeError:
        raise ConfigError(
            f"{where}: controller kind {kind!r}: {module_name} has no {class_name}"
        ) from None


def available_presets() -> dict[str, dict[str, Any]]:
    """All presets: those of this module and those of the registered controller modules."""
    presets = dict(PRESETS)
    for spec, _ in CONTROLLER_KINDS.values():
        module_name = spec.split(":")[0]
        if module_name == __name__:
            continue
        module = importlib.import_module(module_name)
        for name, document in getattr(module, "PRESETS", {}).items():
            presets.setdefault(name, document)
    return presets


@dataclass(frozen=True)
class RunConfig:
    """A validated run configuration (see the module docstring for the keys)."""

    preset: str = "paper"
    controller: str = "paper_lmpc"
    stop_time: float = 3.0
    start_state: tuple[float, ...] | str = tuple(float(v) for v in PAPER_START_STATE)
    target_dx: float | None = None
    grip: bool = False
    cycles: int = 0
    noise_std: float = 0.0
    noise_rate_std: float = 0.0
    actuation_delay: str = "none"
    deadline_s: float = DEADLINE_S
    stop_on_failure: bool = False
    energy_reference: bool = False
    energy_reference_durations: tuple[float, ...] = (1.0,)
    seed: int = 0
    fmi_version: int | None = None
    success_distance_m: float = 0.01
    success_speed_m_s: float = 0.1
    model: RobotParameters = field(default_factory=RobotParameters)
    plant: dict[str, float] = field(default_factory=dict)
    settings: Any = field(default_factory=PaperLMPCSettings)
    source: str = "preset paper"

    @property
    def target_distance(self) -> float:
        """target_dx, or 2 l of the controller's model when not given, m."""
        return 2.0 * self.model.l if self.target_dx is None else self.target_dx

    @property
    def initial_state(self) -> tuple[float, ...]:
        """The state at t = 0 (``start_state``, or the two-rung pose it names), rad, rad/s."""
        if isinstance(self.start_state, str):
            state = rungs_start_state(self.target_distance, self.model)
            return tuple(float(v) for v in state)
        return self.start_state

    @property
    def stop_on_grasps(self) -> int | None:
        return self.cycles if self.cycles > 0 else None

    @property
    def grip_enabled(self) -> bool:
        return self.grip or self.cycles > 0

    def build_controller(self):
        """The controller of this run, on the controller's own (nominal) model (its class's
        ``from_settings``)."""
        return controller_class(self.controller).from_settings(self.settings, self.model, self)

    def to_document(self) -> dict[str, Any]:
        """The configuration as a TOML-like dict (for metrics.json), None values dropped."""
        document: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name in ("model", "plant", "settings", "source"):
                continue
            value = getattr(self, f.name)
            if value is not None:
                document[f.name] = list(value) if isinstance(value, tuple) else value
        document["model"] = self.model.as_dict()
        document["plant"] = dict(self.plant)
        document[self.controller] = _plain(dataclasses.asdict(self.settings))
        return document


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


_TOP_LEVEL = {f.name for f in dataclasses.fields(RunConfig) if f.name not in ("settings", "source")}


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Check ``value`` against a field annotation; return it converted (ints to floats...)."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _coerce(value, options[0], key)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: must be true or false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: must be an integer, got {value!r}")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: must be an array, got {value!r}")
        args = typing.get_args(annotation)
        inner = args[0]
        if len(args) != 2 or args[1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{key}: must have {len(args)} entries, got {len(value)}")
            pairs = enumerate(zip(value, args, strict=True))
            return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in pairs)
        return tuple(_coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value))
    raise ConfigError(f"{key}: unsupported value {value!r}")  # pragma: no cover


def build_settings(cls: type, table: dict[str, Any], prefix: str) -> Any:
    """Instantiate a settings dataclass from a TOML table: unknown keys and types checked."""
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix}: must be a table")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in table:
        if key not in names:
            raise ConfigError(f"{prefix}.{key}: unknown key (known: {', '.join(sorted(names))})")
    values = {key: _coerce(value, hints[key], f"{prefix}.{key}") for key, value in table.items()}
    try:
        settings = cls(**values)
    except ValueError as exc:  # e.g. RobotParameters' own checks
        raise ConfigError(f"{prefix}: {exc}") from None
    validate = getattr(settings, "validate", None)
    if validate is not None:
        try:
            validate()
        except ConfigError as exc:
            raise ConfigError(f"{prefix}.{exc}") from None
    return settings


def _merge(base: dict[str, Any], overlay: dict[str, Any]) -> dict[str, Any]:
    merged = copy.deepcopy(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def resolve_config(
    document: dict[str, Any] | None = None,
    *,
    preset: str | None = None,
    source: str = "",
) -> RunConfig:
    """Validate a configuration document on top of a preset and return the RunConfig.

    Parameters
    ----------
    document : dict, optional
        A parsed TOML document (keys as in the module docstring); may name its own ``preset``.
    preset : str, optional
        The preset to start from when the document names none (default ``"paper"``).
    source : str
        Where the document came from (a file name), used in error messages.
    """
    document = {} if document is None else document
    prefix = f"{source}: " if source else ""
    try:
        return _resolve(document, preset, source)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc}") from None


def _resolve(document: dict[str, Any], preset: str | None, source: str) -> RunConfig:
    presets = available_presets()
    name = document.get("preset", preset or "paper")
    if not isinstance(name, str):
        raise ConfigError(f"preset: must be a string, got {name!r}")
    if name not in presets:
        raise ConfigError(f"preset: unknown preset {name!r} (known: {', '.join(presets)})")
    base = presets[name]
    kind = document.get("controller", base.get("controller", "paper_lmpc"))
    if not isinstance(kind, str):
        raise ConfigError(f"controller: must be a string, got {kind!r}")
    settings_cls = controller_settings_class(kind)
    # Tables of other controller kinds in the preset do not apply to this kind.
    base = {k: v for k, v in base.items() if k not in CONTROLLER_KINDS or k == kind}
    for key in document:
        if key in CONTROLLER_KINDS and key != kind:
            raise ConfigError(
                f"{key}: a table of the controller kind {key!r}, but this run's controller is "
                f"{kind!r} (preset {name}); name the preset or the controller it belongs to"
            )
        if key not in _TOP_LEVEL and key != kind:
            known = ", ".join(sorted(_TOP_LEVEL | {kind}))
            raise ConfigError(f"{key}: unknown key (known: {known})")
    merged = _merge(base, document)
    merged["preset"] = name
    merged["controller"] = kind
    hints = typing.get_type_hints(RunConfig)
    values: dict[str, Any] = {}
    for key, value in merged.items():
        if key in ("model", "plant", kind):
            continue
        if key == "start_state" and isinstance(value, str):
            values[key] = value  # checked in _check_run
            continue
        values[key] = _coerce(value, hints[key], key)
    model = build_settings(RobotParameters, merged.get("model", {}), "model")
    plant_table = merged.get("plant", {})
    if not isinstance(plant_table, dict):
        raise ConfigError("plant: must be a table")
    plant = {k: _coerce(v, float, f"plant.{k}") for k, v in plant_table.items()}
    settings = build_settings(settings_cls, merged.get(kind, {}), kind)
    config = RunConfig(
        **values, model=model, plant=plant, settings=settings, source=source or f"preset {name}"
    )
    _check_run(config)
    return config


#: The ``start_state`` that names the two-rung pose (:func:`model.rungs_start_state`).
RUNGS_START = "rungs"


def _check_run(config: RunConfig) -> None:
    if not (math.isfinite(config.stop_time) and config.stop_time > 0):
        raise ConfigError(f"stop_time: must be a finite number > 0, got {config.stop_time}")
    if config.target_dx is not None and not (
        math.isfinite(config.target_dx) and config.target_dx > 0
    ):
        raise ConfigError(f"target_dx: must be a finite number > 0, got {config.target_dx}")
    if isinstance(config.start_state, str):
        if config.start_state != RUNGS_START:
            raise ConfigError(
                f"start_state: must be 6 numbers or {RUNGS_START!r}, got {config.start_state!r}"
            )
        if config.target_distance > 2.0 * config.model.l * (1.0 + 1e-12):
            raise ConfigError(
                f"start_state: {RUNGS_START!r} needs target_dx <= 2 l = "
                f"{2.0 * config.model.l:g} m, got {config.target_distance:g}"
            )
    elif len(config.start_state) != 6:
        raise ConfigError(f"start_state: must have 6 entries, got {len(config.start_state)}")
    reach = 2.0 * max(config.model.l, float(config.plant.get("l", config.model.l)))
    if config.target_distance > reach * (1.0 + 1e-12):
        raise ConfigError(
            f"target_dx: {config.target_distance:g} m is beyond the arms' reach 2 l = "
            f"{reach:g} m"
        )
    if config.cycles < 0:
        raise ConfigError(f"cycles: must be >= 0, got {config.cycles}")
    if config.fmi_version is not None and config.fmi_version not in FMI_VERSIONS:
        raise ConfigError(f"fmi_version: must be 2 or 3, got {config.fmi_version}")
    # numpy's generators take seeds in 0 .. 2**128 - 1; the campaigns draw them in 0 .. 2**31.
    if not 0 <= config.seed < 2**63:
        raise ConfigError(f"seed: must be an integer in 0 .. 2**63 - 1, got {config.seed}")
    for name in ("noise_std", "noise_rate_std"):
        value = getattr(config, name)
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"{name}: must be a finite number >= 0, got {value}")
    if config.actuation_delay not in ACTUATION_DELAYS:
        raise ConfigError(
            f"actuation_delay: must be one of {', '.join(ACTUATION_DELAYS)}, "
            f"got {config.actuation_delay!r}"
        )
    for name in ("success_distance_m", "success_speed_m_s", "deadline_s"):
        value = getattr(config, name)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{name}: must be a finite number > 0, got {value}")
    durations = config.energy_reference_durations
    if not durations or not all(math.isfinite(d) and d > 0 for d in durations):
        raise ConfigError(
            "energy_reference_durations: must be a non-empty array of durations > 0 s, got "
            f"{list(durations)}"
        )


def load_config(path: str | Path, *, preset: str | None = None) -> RunConfig:
    """Read and validate a TOML configuration file.

    Raises
    ------
    ConfigError
        The file is missing or not valid TOML, or a key is unknown, of the wrong type or out
        of range; the one-line message names the file and the key.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML ({exc})") from None
    return resolve_config(document, preset=preset, source=str(path))


def with_overrides(config: RunConfig, **changes: Any) -> RunConfig:
    """A copy of a RunConfig with top-level values changed (validated again)."""
    new = dataclasses.replace(config, **changes)
    _check_run(new)
    return new
