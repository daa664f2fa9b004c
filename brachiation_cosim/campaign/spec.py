"""Campaign specs: parsing, validation and the deterministic list of cases.

A spec is one TOML document::

    [campaign]
    name = "robustness"     # default: the file's stem
    samples = 100           # random draws per grid point (default 1)
    seed = 2026             # seed of every random draw (default 0)
    description = "..."     # optional, shown in the report

    [base]                  # a run document, exactly as config.resolve_config takes it
    preset = "tuned"
    cycles = 1

    [vary]                  # what changes from case to case
    target_dx = [0.8, 0.9, 1.0]                                   # a grid of values
    "plant.m2" = { factor = "uniform", low = 0.9, high = 1.1 }    # a random factor
    "plant.fv1" = { factor = [0.0, 3.0] }                         # a grid of factors
    noise_std = { value = "log-uniform", low = 1e-4, high = 1e-2 } # a random value
    seed = { value = "integer", low = 0, high = 1000000 }         # a random integer
    friction = { factor = "uniform", low = 0.0, high = 3.0,       # one draw, several keys
                 applies_to = ["plant.fv1", "plant.fv2", "plant.fv3"] }

    [[group]]               # optional sub-campaigns; without any, one group "all"
    name = "2 l"
    samples = 50            # optional, default [campaign] samples
    [group.base]            # merged over [base]
    target_dx = 1.0
    [group.vary]            # merged over [vary] (a key given here replaces the top one)
    "plant.l" = { factor = "uniform", low = 1.0, high = 1.05 }

Keys of ``[vary]`` (and of ``applies_to``) name run-document keys: a top-level key of the
run configuration (``target_dx``, ``cycles``, ``noise_std``, ``seed``... any field of
:class:`~brachiation_cosim.config.RunConfig`), ``plant.NAME`` (a parameter of the plant FMU),
``model.NAME`` (the controller's nominal model) or ``KIND.KEY`` (a key of the controller's
table). A key that is not a run-document key needs ``applies_to`` (it is then only the name
of the draw, e.g. ``friction``).

A **factor** multiplies the nominal value: for ``plant.NAME`` the value of NAME in the run's
``[model]`` (the controller's nominal model; for an FMU parameter the model does not have,
such as ``tolerance``, the FMU's start value), for ``model.NAME`` the same, for any other key
the resolved run configuration's value. A **value** is used as drawn. Distributions:
``uniform`` (low < high), ``log-uniform`` (0 < low < high), ``normal`` (mean, std >= 0;
optional low/high truncate it, draws outside are drawn again) and, for values only,
``integer`` (low <= high, both included).

The grid of a group is the Cartesian product of its grid keys (in the order written); each
grid point gets ``samples`` random draws. Case ``g{group}-p{point}-s{sample}`` draws each
variation from ``numpy.random.default_rng(SeedSequence([seed, group, sample,
crc32(name)]))``: the cases depend on the spec alone (not on the workers, nor the order), a
sample index sees the same random plant at every grid point of its group (single and
five-transfer runs of the same plants), and adding a variation leaves the others' draws
alone.

When a case's document sets ``cycles`` but no ``stop_time`` (neither the spec nor its
preset's default is then used alone), ``stop_time`` is ``max(preset stop_time, cycles *
TRANSFER_TIME_S)``, as ``brachiation-cosim run --cycles`` does.

Every case is resolved with :func:`~brachiation_cosim.config.resolve_config` before anything
runs; every error is a one-line :class:`~brachiation_cosim.errors.ConfigError` naming the
spec, the case (if it is a case's) and the key.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import sys
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ..config import RunConfig, available_presets, resolve_config
from ..errors import ConfigError
from ..model import RobotParameters

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "DISTRIBUTIONS",
    "Case",
    "CampaignSpec",
    "Group",
    "Variation",
    "generate_cases",
    "load_spec",
    "parse_spec",
    "spec_hash",
]

#: Distribution name -> its parameters (required, optional).
DISTRIBUTIONS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "uniform": (("low", "high"), ()),
    "log-uniform": (("low", "high"), ()),
    "normal": (("mean", "std"), ("low", "high")),
    "integer": (("low", "high"), ()),
}
#: An unbounded normal draw is checked against the run's rules at mean +- this many std
#: (a draw beyond it has probability ~1e-15; the drawn cases are checked one by one anyway).
NORMAL_CHECK_SIGMAS = 8.0
#: Redraws of a truncated normal before giving up (a window that improbable is an error).
MAX_REDRAWS = 1000

_CAMPAIGN_KEYS = {"name", "samples", "seed", "description"}
_GROUP_KEYS = {"name", "samples", "base", "vary"}
_TOP_KEYS = {"campaign", "base", "vary", "group"}
_VARIATION_KEYS = {"factor", "value", "applies_to", "low", "high", "mean", "std"}
_RUN_KEYS = {f.name for f in dataclasses.fields(RunConfig) if f.name not in ("settings", "source")}
_MODEL_FIELDS = {f.name for f in dataclasses.fields(RobotParameters)}


@dataclass(frozen=True)
class Variation:
    """One entry of ``[vary]``.

    Attributes
    ----------
    name : str
        The key in ``[vary]`` (the column of the results table).
    mode : {"value", "factor"}
        Whether the numbers are used as they are or multiply the nominal value.
    keys : tuple of str
        The run-document keys it sets (``applies_to``, default ``(name,)``).
    grid : tuple, optional
        The grid's values (or factors); None for a random draw.
    distribution : str, optional
        The random draw's distribution (:data:`DISTRIBUTIONS`).
    params : dict
        Its parameters (low, high, mean, std).
    """

    name: str
    mode: str
    keys: tuple[str, ...]
    grid: tuple[Any, ...] | None = None
    distribution: str | None = None
    params: dict[str, float] = field(default_factory=dict)

    @property
    def is_grid(self) -> bool:
        return self.grid is not None

    def support(self) -> tuple[float, float]:
        """The range the draws (or the grid's numbers) lie in, before any factor."""
        if self.grid is not None:
            numbers = [v for v in self.grid if _is_number(v)]
            return (min(numbers), max(numbers)) if numbers else (math.nan, math.nan)
        p = self.params
        if self.distribution == "normal":
            spread = NORMAL_CHECK_SIGMAS * p["std"]
            return (p.get("low", p["mean"] - spread), p.get("high", p["mean"] + spread))
        return (p["low"], p["high"])

    def draw(self, rng: np.random.Generator) -> float | int:
        """One random number (a factor or a value) from the distribution."""
        p = self.params
        if self.distribution == "uniform":
            return float(rng.uniform(p["low"], p["high"]))
        if self.distribution == "log-uniform":
            return float(math.exp(rng.uniform(math.log(p["low"]), math.log(p["high"]))))
        if self.distribution == "integer":
            return int(rng.integers(int(p["low"]), int(p["high"]), endpoint=True))
        low, high = p.get("low", -math.inf), p.get("high", math.inf)
        for _ in range(MAX_REDRAWS):
            value = float(rng.normal(p["mean"], p["std"]))
            if low <= value <= high:
                return value
        raise ConfigError(
            f"vary.{self.name}: normal truncated to [{low:g}, {high:g}] is too improbable"
        )


@dataclass(frozen=True)
class Group:
    """A sub-campaign: its run document and its variations."""

    index: int
    name: str
    samples: int
    base: dict[str, Any]
    variations: tuple[Variation, ...]

    @property
    def grid(self) -> tuple[Variation, ...]:
        return tuple(v for v in self.variations if v.is_grid)

    @property
    def draws(self) -> tuple[Variation, ...]:
        return tuple(v for v in self.variations if not v.is_grid)


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed spec (see the module docstring)."""

    name: str
    samples: int
    seed: int
    description: str
    groups: tuple[Group, ...]
    document: dict[str, Any]
    source: str = ""

    @property
    def hash(self) -> str:
        return spec_hash(self.document)

    @property
    def varied(self) -> list[str]:
        """Names of all variations, in the order first written (the inputs' columns)."""
        names: dict[str, None] = {}
        for group in self.groups:
            for variation in group.variations:
                names.setdefault(variation.name, None)
        return list(names)


@dataclass(frozen=True)
class Case:
    """One closed-loop run of a campaign.

    Attributes
    ----------
    id : str
        ``g{group}-p{grid point}-s{sample}``, stable for a spec.
    group, group_name, point, sample : int, str, int, int
        Where it comes from.
    inputs : dict
        Variation name -> what was chosen or drawn (the factor for factor variations).
    document : dict
        The run document (for :func:`~brachiation_cosim.config.resolve_config`).
    """

    id: str
    group: int
    group_name: str
    point: int
    sample: int
    inputs: dict[str, Any]
    document: dict[str, Any]

    def to_task(self) -> dict[str, Any]:
        """What a worker needs (plain data, cheap to send)."""
        return {
            "case_id": self.id,
            "group": self.group_name,
            "group_index": self.group,
            "point": self.point,
            "sample": self.sample,
            "inputs": dict(self.inputs),
            "document": copy.deepcopy(self.document),
        }


def spec_hash(document: dict[str, Any]) -> str:
    """SHA-256 (hex) of the spec's content (canonical JSON: comments and layout don't count)."""
    text = json.dumps(document, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and parse a spec file (structure only; :func:`generate_cases` resolves the cases).

    Raises
    ------
    ConfigError
        One line naming the file and the key.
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
    return parse_spec(document, source=str(path), default_name=path.stem)


def parse_spec(
    document: dict[str, Any], *, source: str = "", default_name: str = "campaign"
) -> CampaignSpec:
    """Check a spec document's structure and return the spec (see the module docstring)."""
    prefix = f"{source}: " if source else ""
    try:
        return _parse(document, source, default_name)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc}") from None


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _table(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: must be a table")
    return value


def _unknown(table: dict[str, Any], known: set[str], where: str) -> None:
    for key in table:
        if key not in known:
            place = f"{where}.{key}" if where else key
            raise ConfigError(f"{place}: unknown key (known: {', '.join(sorted(known))})")


def _positive_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{where}: must be an integer >= 1, got {value!r}")
    return value


def _parse(document: dict[str, Any], source: str, default_name: str) -> CampaignSpec:
    _unknown(document, _TOP_KEYS, "")
    head = _table(document.get("campaign", {}), "campaign")
    _unknown(head, _CAMPAIGN_KEYS, "campaign")
    name = head.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"campaign.name: must be a non-empty string, got {name!r}")
    samples = _positive_int(head.get("samples", 1), "campaign.samples")
    seed = head.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"campaign.seed: must be an integer >= 0, got {seed!r}")
    description = head.get("description", "")
    if not isinstance(description, str):
        raise ConfigError("campaign.description: must be a string")
    base = _table(document.get("base", {}), "base")
    vary = _table(document.get("vary", {}), "vary")
    top_variations = {k: _variation(k, v, "vary") for k, v in vary.items()}
    raw_groups = document.get("group", [{}])
    if not isinstance(raw_groups, list) or not all(isinstance(g, dict) for g in raw_groups):
        raise ConfigError("group: must be an array of tables ([[group]])")
    if not raw_groups:
        raise ConfigError("group: empty array (leave it out for one group)")
    groups = []
    names: set[str] = set()
    for index, raw in enumerate(raw_groups):
        where = f"group[{index}]"
        _unknown(raw, _GROUP_KEYS, where)
        group_name = raw.get("name", "all" if len(raw_groups) == 1 else f"group {index}")
        if not isinstance(group_name, str) or not group_name:
            raise ConfigError(f"{where}.name: must be a non-empty string")
        if group_name in names:
            raise ConfigError(f"{where}.name: {group_name!r} is used by another group")
        names.add(group_name)
        group_samples = _positive_int(raw.get("samples", samples), f"{where}.samples")
        group_base = _merge(base, _table(raw.get("base", {}), f"{where}.base"))
        variations = dict(top_variations)
        group_vary = _table(raw.get("vary", {}), f"{where}.vary")
        for key, value in group_vary.items():
            variations[key] = _variation(key, value, f"{where}.vary")
        _check_overlaps(variations, where)
        groups.append(
            Group(index, group_name, group_samples, group_base, tuple(variations.values()))
        )
    return CampaignSpec(
        name=name,
        samples=samples,
        seed=seed,
        description=description,
        groups=tuple(groups),
        document=copy.deepcopy(document),
        source=source,
    )


def _check_key(key: str, where: str) -> None:
    """A run-document key: top-level, plant.X, model.X or KIND.KEY (checked on resolution)."""
    head, _, rest = key.partition(".")
    if head not in _RUN_KEYS and not rest:
        raise ConfigError(
            f"{where}: unknown key (known: {', '.join(sorted(_RUN_KEYS - {'model', 'plant'}))}, "
            "plant.NAME, model.NAME, KIND.KEY; a draw shared by several keys needs applies_to)"
        )
    if head in ("plant", "model") and (not rest or "." in rest):
        raise ConfigError(f'{where}: write {head} parameters as "{head}.NAME"')
    if head == "plant":
        names = fmu_parameters()
        if names and rest not in names:
            raise ConfigError(
                f"{where}: unknown plant parameter {rest!r} (the FMU has: {', '.join(names)})"
            )
    if head == "model" and rest not in _MODEL_FIELDS:
        raise ConfigError(
            f"{where}: unknown model parameter {rest!r} (known: {', '.join(sorted(_MODEL_FIELDS))})"
        )
    if head in _RUN_KEYS and head not in ("plant", "model") and rest:
        raise ConfigError(f"{where}: {head} is not a table")


def _variation(name: str, raw: Any, where: str) -> Variation:
    where = f"{where}.{name}"
    if isinstance(raw, list):
        if not raw:
            raise ConfigError(f"{where}: empty grid")
        _check_key(name, where)
        return Variation(name, "value", (name,), grid=tuple(raw))
    if not isinstance(raw, dict):
        raise ConfigError(
            f"{where}: must be a list (a grid) or a table with factor or value (a draw), "
            f"got {raw!r}"
        )
    if not ("factor" in raw or "value" in raw):
        raise ConfigError(
            f"{where}: a table needs factor = ... or value = ... (plant parameters are "
            f'written "plant.NAME")'
        )
    _unknown(raw, _VARIATION_KEYS, where)
    if "factor" in raw and "value" in raw:
        raise ConfigError(f"{where}: give factor or value, not both")
    mode = "factor" if "factor" in raw else "value"
    applies_to = raw.get("applies_to", [name])
    if (
        not isinstance(applies_to, list)
        or not applies_to
        or not all(isinstance(k, str) for k in applies_to)
    ):
        raise ConfigError(f"{where}.applies_to: must be a non-empty array of key names")
    if len(set(applies_to)) != len(applies_to):
        raise ConfigError(f"{where}.applies_to: a key is listed twice")
    for key in applies_to:
        _check_key(key, f"{where}.applies_to: {key}" if "applies_to" in raw else where)
    spec = raw[mode]
    params = {k: raw[k] for k in ("low", "high", "mean", "std") if k in raw}
    if isinstance(spec, list):
        if params:
            raise ConfigError(f"{where}: a grid takes no {', '.join(params)}")
        if not spec:
            raise ConfigError(f"{where}.{mode}: empty grid")
        if mode == "factor" and not all(_is_number(v) for v in spec):
            raise ConfigError(f"{where}.factor: the grid's factors must be numbers")
        return Variation(name, mode, tuple(applies_to), grid=tuple(spec))
    if not isinstance(spec, str) or spec not in DISTRIBUTIONS:
        raise ConfigError(
            f"{where}.{mode}: unknown distribution {spec!r} (known: {', '.join(DISTRIBUTIONS)}, "
            "or a list for a grid)"
        )
    if spec == "integer" and mode == "factor":
        raise ConfigError(f'{where}.factor: integer draws are values (value = "integer")')
    required, optional = DISTRIBUTIONS[spec]
    for key in params:
        if key not in required + optional:
            takes = ", ".join(required + optional)
            raise ConfigError(f"{where}.{key}: not a parameter of {spec} (takes {takes})")
    for key in required:
        if key not in params:
            raise ConfigError(f"{where}.{key}: missing (a {spec} draw needs {', '.join(required)})")
    for key, value in params.items():
        if not _is_number(value) or not math.isfinite(value):
            raise ConfigError(f"{where}.{key}: must be a finite number, got {value!r}")
        if spec == "integer" and not isinstance(value, int):
            raise ConfigError(f"{where}.{key}: must be an integer, got {value!r}")
    low, high = params.get("low"), params.get("high")
    if spec in ("uniform", "log-uniform") and not low < high:
        raise ConfigError(f"{where}: low must be below high, got low = {low}, high = {high}")
    if spec == "integer" and not low <= high:
        raise ConfigError(f"{where}: low must not exceed high, got low = {low}, high = {high}")
    if spec == "log-uniform" and low <= 0:
        raise ConfigError(f"{where}.low: must be > 0 for log-uniform, got {low}")
    if spec == "normal":
        if params["std"] < 0:
            raise ConfigError(f"{where}.std: must be >= 0, got {params['std']}")
        if low is not None and high is not None and not low < high:
            raise ConfigError(f"{where}: low must be below high, got low = {low}, high = {high}")
    return Variation(
        name, mode, tuple(applies_to), distribution=spec, params={k: params[k] for k in params}
    )


def _check_overlaps(variations: dict[str, Variation], where: str) -> None:
    """Two variations setting the same key would make the result depend on their order."""
    owner: dict[str, str] = {}
    for variation in variations.values():
        for key in variation.keys:
            if key in owner:
                raise ConfigError(
                    f"{where}: {key} is set by both vary.{owner[key]} and vary.{variation.name}"
                )
            owner[key] = variation.name


def _merge(base: dict[str, Any], overlay: dict[str, Any]) -> dict[str, Any]:
    merged = copy.deepcopy(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _set_key(document: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    table = document
    for part in parts[:-1]:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{key}: {part} is not a table in the run document")
    table[parts[-1]] = copy.deepcopy(value)


@lru_cache(maxsize=1)
def _fmu_start_values() -> dict[str, float | None]:
    """The plant FMU's parameters and their start values, from its modelDescription.xml.

    Read from the sources (no build needed); empty when the file cannot be read, and the
    names are then checked when the plant is opened, in the run.
    """
    import xml.etree.ElementTree as ET

    from ..fmu import FMU_SOURCE_DIR

    try:
        root = ET.parse(FMU_SOURCE_DIR / "modelDescription.xml").getroot()
    except (OSError, ET.ParseError):
        return {}
    values: dict[str, float | None] = {}
    for variable in root.iter("ScalarVariable"):
        if variable.get("causality") != "parameter":
            continue
        start = None
        for child in variable:
            if child.get("start") is not None:
                try:
                    start = float(child.get("start"))
                except ValueError:
                    start = None
        values[variable.get("name")] = start
    return values


def fmu_parameters() -> tuple[str, ...]:
    """Names of the plant FMU's parameters (empty if its description cannot be read)."""
    return tuple(_fmu_start_values())


def _nominal(key: str, config: RunConfig, where: str) -> float:
    """The value a factor of ``key`` multiplies (see the module docstring)."""
    head, _, rest = key.partition(".")
    if head in ("plant", "model"):
        if rest in _MODEL_FIELDS:
            return float(getattr(config.model, rest))
        start = _fmu_start_values().get(rest)
        if start is None:
            raise ConfigError(f"{where}: {key} has no nominal value to multiply (use value =)")
        return start
    if head == config.controller and rest:
        value = getattr(config.settings, rest, None)
    elif head in _RUN_KEYS and not rest:
        value = getattr(config, head)
    else:
        value = None
    if not _is_number(value):
        raise ConfigError(
            f"{where}: {key} has no numeric nominal value to multiply (give one in [base] "
            "or use value =)"
        )
    return float(value)


def _resolve(document: dict[str, Any], where: str) -> RunConfig:
    try:
        return resolve_config(document)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _with_stop_time(document: dict[str, Any]) -> dict[str, Any]:
    """The run CLI's rule: K transfers get K * TRANSFER_TIME_S unless stop_time is given."""
    from ..run import TRANSFER_TIME_S

    if "stop_time" in document or not isinstance(document.get("cycles"), int):
        return document
    if isinstance(document["cycles"], bool) or document["cycles"] <= 0:
        return document
    preset = available_presets().get(document.get("preset", "paper"), {})
    default = preset.get("stop_time", RunConfig.stop_time)
    return {**document, "stop_time": max(float(default), document["cycles"] * TRANSFER_TIME_S)}


def _check_plant(config: RunConfig, where: str) -> None:
    """Plant values the FMU would reject later, caught now (resolve_config takes any float)."""
    names = fmu_parameters()
    for name in config.plant:
        if names and name not in names:
            raise ConfigError(
                f"{where}: plant.{name}: unknown plant parameter (the FMU has: {', '.join(names)})"
            )
    physical = {k: v for k, v in config.plant.items() if k in _MODEL_FIELDS}
    try:
        RobotParameters(**{**config.model.as_dict(), **physical})
    except ValueError as exc:
        raise ConfigError(f"{where}: plant: {exc}") from None


def _check_support(group: Group, variation: Variation, config: RunConfig, where: str) -> None:
    """Both ends of a variation's range must give a valid run (e.g. no negative mass)."""
    low, high = variation.support()
    if not (math.isfinite(low) and math.isfinite(high)):
        return
    for key in variation.keys:
        for end in (low, high):
            value = end * _nominal(key, config, where) if variation.mode == "factor" else end
            head, _, rest = key.partition(".")
            if head in ("plant", "model") and rest in _MODEL_FIELDS:
                try:
                    RobotParameters(**{**config.model.as_dict(), rest: value})
                except ValueError as exc:
                    text = "negative values" if value < 0 else "invalid values"
                    raise ConfigError(
                        f"{where}: {variation.mode} range gives {text} for {key} ({value:g}: {exc})"
                    ) from None
                continue
            document = copy.deepcopy(group.base)
            _set_key(document, key, value)
            try:
                resolve_config(_with_stop_time(document))
            except ConfigError as exc:
                raise ConfigError(
                    f"{where}: {variation.mode} range gives invalid values for {key} ({exc})"
                ) from None


def generate_cases(spec: CampaignSpec) -> list[Case]:
    """All cases of a spec, in a fixed order, each resolved and checked.

    Raises
    ------
    ConfigError
        One line naming the spec, the group or case, and the key: a preset that does not
        exist, a range giving invalid values, a case the run configuration rejects.
    """
    prefix = f"{spec.source}: " if spec.source else ""
    try:
        return _generate(spec)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc}") from None


def _generate(spec: CampaignSpec) -> list[Case]:
    cases: list[Case] = []
    for group in spec.groups:
        where = f"group {group.name!r}" if len(spec.groups) > 1 else "base"
        base_config = _resolve(_with_stop_time(group.base), where)
        for variation in group.variations:
            # A grid of values is checked case by case below; ranges and factors here, at
            # their ends, so that the message names the range (not one unlucky draw).
            if not (variation.is_grid and variation.mode == "value"):
                _check_support(group, variation, base_config, f"vary.{variation.name}")
        grid = group.grid
        points = list(itertools.product(*(v.grid for v in grid))) if grid else [()]
        for p_index, point in enumerate(points):
            point_document = copy.deepcopy(group.base)
            chosen: dict[str, Any] = {}
            factors: list[tuple[Variation, float]] = []
            for variation, value in zip(grid, point, strict=True):
                chosen[variation.name] = value
                if variation.mode == "factor":
                    factors.append((variation, value))
                else:
                    for key in variation.keys:
                        _set_key(point_document, key, value)
            # Nominal values come from the grid point's own configuration (a grid of
            # [model] values moves the nominal a factor multiplies).
            needs_nominal = factors or any(v.mode == "factor" for v in group.draws)
            point_config = (
                _resolve(_with_stop_time(point_document), f"group {group.name!r} point {p_index}")
                if needs_nominal
                else None
            )
            for s_index in range(group.samples):
                case_id = f"g{group.index}-p{p_index}-s{s_index}"
                document = copy.deepcopy(point_document)
                inputs = dict(chosen)
                applied = list(factors)
                for variation in group.draws:
                    rng = np.random.default_rng(
                        np.random.SeedSequence(
                            [spec.seed, group.index, s_index, zlib.crc32(variation.name.encode())]
                        )
                    )
                    number = variation.draw(rng)
                    inputs[variation.name] = number
                    if variation.mode == "factor":
                        applied.append((variation, number))
                    else:
                        for key in variation.keys:
                            _set_key(document, key, number)
                for variation, factor in applied:
                    for key in variation.keys:
                        nominal = _nominal(key, point_config, f"case {case_id}: {key}")
                        _set_key(document, key, factor * nominal)
                document = _with_stop_time(document)
                config = _resolve(document, f"case {case_id}")
                _check_plant(config, f"case {case_id}")
                cases.append(
                    Case(case_id, group.index, group.name, p_index, s_index, inputs, document)
                )
    ids = [c.id for c in cases]
    assert len(set(ids)) == len(ids)
    return cases


def preset_names() -> list[str]:
    """The presets that exist now (for messages and for tests that skip a missing one)."""
    return list(available_presets())
