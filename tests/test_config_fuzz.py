"""Property-based fuzzing of the co-simulation master's inputs: run configurations.

What is checked, on documents drawn from the run-config schema (``brachiation_cosim.config``:
every top-level key, the [model] and [plant] tables, the table of each controller kind) with
each value either of its type or hostile (wrong type, NaN, inf, huge, negative, empty, unknown
keys, nested tables, unknown presets and kinds):

- ``resolve_config`` returns a RunConfig or raises ``ConfigError`` with a one-line,
  non-empty message, never another exception (300 examples);
- the same documents written as TOML (and random text) through ``load_config``: a RunConfig
  or a one-line ``ConfigError`` naming the file (150 examples);
- an accepted configuration, shortened to a 0.03 s run, runs (``run_simulation``) or stops
  with a one-line ``BrachiationError`` (12 examples, half of them from plausible documents,
  which mostly pass, so that runs do happen);
- the CLI (``brachiation-cosim run --config``) exits 0, or exits 2 with one line on stderr
  and no traceback (4 examples, subprocesses).

Reproducible: every test is ``derandomize=True`` (the same examples on every run). Budget:
about 25 s. What it found in config.py is tested at the end.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import typing
from pathlib import Path

import pytest

pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from brachiation_cosim.config import (  # noqa: E402
    CONTROLLER_KINDS,
    RunConfig,
    available_presets,
    controller_settings_class,
    load_config,
    resolve_config,
)
from brachiation_cosim.errors import BrachiationError, ConfigError  # noqa: E402
from brachiation_cosim.model import RobotParameters  # noqa: E402
from conftest import FMU_PARAMETERS  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
CHOICES = {
    "actuation_delay": ["none", "one-sample", "measured"],
    "start_state": ["rungs"],
    "prediction": ["native", "numpy", "linear"],
    "estimator": ["ekf", "none"],
}

ascii_text = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=12)
special = st.sampled_from(
    [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e308, -1e308, 5e-324, 1e-300]
)
junk = st.one_of(
    special,
    ascii_text,
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(ascii_text, st.integers(), max_size=2),
)


def _good(annotation: object, key: str) -> st.SearchStrategy:
    """Values of the right type, mostly in a plausible range (so that some documents pass)."""
    origin = typing.get_origin(annotation)
    if annotation is bool:
        return st.booleans()
    if annotation is int:
        return st.integers(-2, 40)
    if annotation is float:
        return st.one_of(st.floats(0.001, 3.0), st.floats(-3.0, 3.0), special)
    if annotation is str:
        return st.one_of(st.sampled_from(CHOICES.get(key, ["x"])), ascii_text)
    if origin in (tuple, list) or key == "start_state":
        return st.one_of(
            st.lists(st.floats(-4.0, 4.0), min_size=0, max_size=8),
            st.sampled_from(["rungs", "hanging"]),
        )
    if key == "target_dx":
        return st.one_of(st.none(), st.floats(0.1, 1.2), special)
    return junk


def _mostly_good(annotation: object, key: str) -> st.SearchStrategy:
    """Three times in four of the right type: documents with one bad value are common enough."""
    good = _good(annotation, key)
    return st.one_of(good, good, good, junk)


def _table(cls: type) -> st.SearchStrategy:
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    value = st.sampled_from(fields + ["no_such_key"]).flatmap(
        lambda k: st.tuples(st.just(k), _mostly_good(hints.get(k, float), k))
    )
    return st.lists(value, max_size=4).map(dict)


def _documents() -> st.SearchStrategy:
    hints = typing.get_type_hints(RunConfig)
    top = [
        f.name
        for f in dataclasses.fields(RunConfig)
        if f.name not in ("model", "plant", "settings", "source", "preset", "controller")
    ]
    entries = st.sampled_from(top + ["unknown_key"]).flatmap(
        lambda k: st.tuples(st.just(k), _mostly_good(hints.get(k, float), k))
    )
    kinds = list(CONTROLLER_KINDS)
    return st.fixed_dictionaries(
        {},
        optional={
            "preset": st.one_of(st.sampled_from(list(available_presets())), ascii_text, junk),
            "controller": st.one_of(st.sampled_from(kinds), ascii_text),
            "model": st.one_of(_table(RobotParameters), junk),
            "plant": st.one_of(
                st.lists(
                    st.tuples(
                        st.sampled_from([*FMU_PARAMETERS, "u", "bogus"]),
                        st.one_of(st.floats(0.001, 3.0), special, junk),
                    ),
                    max_size=3,
                ).map(dict),
                junk,
            ),
            **{kind: _table(controller_settings_class(kind)) for kind in kinds},
        },
    ).flatmap(lambda d: st.lists(entries, max_size=6).map(lambda e: {**d, **dict(e)}))


documents = _documents()

#: Documents that mostly pass (physical ranges only), so that the run tests do run something:
#: of the hostile ``documents`` only about 2 % are accepted.
plausible_documents = st.fixed_dictionaries(
    {},
    optional={
        "preset": st.sampled_from(list(available_presets())),
        "target_dx": st.floats(0.3, 1.0),
        "grip": st.booleans(),
        "cycles": st.integers(0, 2),
        "noise_std": st.floats(0.0, 0.01),
        "noise_rate_std": st.floats(0.0, 0.05),
        "actuation_delay": st.sampled_from(CHOICES["actuation_delay"]),
        "deadline_s": st.floats(1e-4, 0.01),
        "seed": st.integers(0, 1000),
        "stop_on_failure": st.booleans(),
        "start_state": st.one_of(
            st.just("rungs"), st.lists(st.floats(-3.2, 3.2), min_size=6, max_size=6)
        ),
        "plant": st.dictionaries(
            st.sampled_from(["m1", "m2", "m3", "fv1", "fv2", "fv3", "tau_max"]),
            st.floats(0.5, 3.0),
            max_size=3,
        ),
        "model": st.dictionaries(
            st.sampled_from(["m1", "m2", "m3"]), st.floats(0.5, 3.0), max_size=2
        ),
    },
)


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value > 0 else "-inf")
            if math.isinf(value)
            else repr(value)
        )
    if isinstance(value, str):
        return json.dumps(value)  # printable ASCII only: a valid TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return (
            "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
        )
    raise TypeError(value)


def to_toml(document: dict) -> str:
    """A TOML text of ``document`` (tables as inline tables)."""
    return "".join(
        f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in document.items() if v is not None
    )


def _assert_one_line(exc: BaseException) -> None:
    text = str(exc)
    assert text and "\n" not in text, repr(text)


@settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)
@given(document=documents)
def test_resolve_config_accepts_or_raises_a_one_line_config_error(document: dict) -> None:
    try:
        config = resolve_config(document)
    except ConfigError as exc:
        _assert_one_line(exc)
    else:
        assert isinstance(config, RunConfig)
        assert math.isfinite(config.stop_time) and config.stop_time > 0


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)
@given(text=st.one_of(documents.map(to_toml), st.text(max_size=200)))
def test_load_config_of_any_text_gives_a_config_or_a_one_line_error(
    text: str, tmp_path_factory: pytest.TempPathFactory
) -> None:
    path = tmp_path_factory.mktemp("cfg") / "run.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        load_config(path)
    except ConfigError as exc:
        _assert_one_line(exc)
        assert str(path) in str(exc)
    except UnicodeDecodeError:  # pragma: no cover - written as UTF-8 above
        pytest.fail("load_config let a UnicodeDecodeError through")


@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)
@given(document=st.one_of(plausible_documents, documents))
def test_an_accepted_config_runs_or_stops_with_a_one_line_error(
    document: dict, fmu_path: Path
) -> None:
    from brachiation_cosim.api import run_simulation

    document = {**document, "stop_time": 0.03, "energy_reference": False}
    # a known bug, test_known_bug_a_negative_seed_is_accepted_then_fails_the_run below
    assume(not (isinstance(document.get("seed"), int) and document["seed"] < 0))
    try:
        config = resolve_config(document)
    except ConfigError:
        return
    # the offline planning of the tuned kind scales with 1/sample_time (81 s at 1 ms): a cost,
    # not a failure, and beyond this test's budget
    assume(getattr(config.settings, "sample_time", 0.01) >= 0.005)
    try:
        run_simulation(config, fmu_path=fmu_path)
    except BrachiationError as exc:
        _assert_one_line(exc)


@settings(
    max_examples=4,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)
@given(document=st.one_of(plausible_documents, documents))
def test_the_cli_exits_0_or_2_with_one_line_and_no_traceback(
    document: dict, fmu_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    work = tmp_path_factory.mktemp("cli")
    config = work / "run.toml"
    config.write_text(to_toml({**document, "energy_reference": False}), encoding="utf-8")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "brachiation_cosim.cli",
            "run",
            "--config",
            str(config),
            "--stop-time",
            "0.03",
            "--out",
            str(work / "out"),
            "--fmu",
            str(fmu_path),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    assert result.returncode in (0, 2), (result.returncode, result.stderr[-3000:])
    if result.returncode == 2:
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("brachiation-cosim run: error: "), lines


# ---- what the fuzzing found in config.py -------------------------------------------------------


def test_a_negative_seed_is_refused_by_name() -> None:
    with pytest.raises(ConfigError, match="seed"):
        resolve_config({"seed": -1, "stop_time": 0.03})


def test_plant_parameters_are_checked_by_the_plant_itself(fmu_path, monkeypatch) -> None:
    # The plant is whatever FMU the run opens (--fmu), so its parameters' names and ranges
    # are the FMU's to check: the run stops at once with a one-line error naming them.
    from brachiation_cosim.run import execute

    monkeypatch.setenv("BRACHIATION_FMU", str(fmu_path))
    for plant, culprit in (({"bogus": 1.0}, "bogus"), ({"m1": -1.0}, "m1")):
        config = resolve_config({"plant": plant, "stop_time": 0.03})
        with pytest.raises(ConfigError, match=culprit) as caught:
            execute(config)
        assert "\n" not in str(caught.value)
