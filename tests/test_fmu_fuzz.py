"""Stateful fuzzing of the FMU's FMI 2.0 API (Hypothesis), and the regressions it found.

What is checked (``fuzz/fmi2_machine.py`` states the properties in full): random sequences of
fmi2 calls on up to four ME and CS instances, in allowed and forbidden states, with hostile
arguments (bad GUIDs, kinds, names, callbacks; invalid, repeated, huge and zero-length
value-reference arrays; NULL pointers; NaN/inf/huge/denormal values; any step size; real,
foreign, forged and freed FMU states; corrupted, truncated, extended, random and forged
serialized states). Every call returns a valid status; a forbidden call (the FMI 2.0 table
plus the FMU's listed leniencies) returns fmi2Error with a message naming the function; a
rejected call changes none of the instance's data (its serialized state is byte-identical);
every Real output of a successful call is finite.

Budget: 100 sequences of up to 40 calls on the normal build, derandomized (the same
sequences on every run), about 10 s. The sanitizer build gets 500 more
(``tests/test_fmu_sanitizers.py``); the long campaigns are ``benchmarks/fuzz_fmu.py``.
"""

from __future__ import annotations

import ctypes
import math
import sys
import zipfile
from ctypes import byref, c_double, c_void_p
from pathlib import Path

import pytest

pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, settings  # noqa: E402
from hypothesis.stateful import run_state_machine_as_test  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the fuzz/ package
from fuzz import fmi2_machine  # noqa: E402
from fuzz.fmi2lib import CS, FMI2_ERROR, FMI2_OK, GUID, ME, FMI2Library, real_array, vr_array  # noqa: E402  # noqa: E402


@pytest.fixture(scope="module")
def library(fmu_path: Path, tmp_path_factory: pytest.TempPathFactory) -> FMI2Library:
    """The session FMU's shared library, bound with the raw ctypes signatures."""
    with zipfile.ZipFile(fmu_path) as zf:
        name = next(n for n in zf.namelist() if n.startswith("binaries/"))
        target = tmp_path_factory.mktemp("fuzz") / Path(name).name
        target.write_bytes(zf.read(name))
    return FMI2Library(target)


def _instance(library: FMI2Library, kind: int, name: str) -> int:
    handle = library.fmi2Instantiate(
        name.encode(), kind, GUID.encode(), None, ctypes.addressof(library.callbacks()), 0, 0
    )
    assert handle
    return handle


def _errors(library: FMI2Library, name: str) -> list[str]:
    return [m for n, s, _, m in library.log if n == name and s >= 3]


def test_stateful_fuzz_of_the_fmi2_api(library: FMI2Library) -> None:
    fmi2_machine.FMI2Machine.library = library
    run_state_machine_as_test(
        fmi2_machine.FMI2Machine,
        settings=settings(
            max_examples=100,
            stateful_step_count=40,
            deadline=None,
            derandomize=True,
            database=None,
            suppress_health_check=list(HealthCheck),
        ),
    )


def test_the_state_table_covers_every_instance_function_and_leniency_never_overlaps() -> None:
    """The oracle is complete, and every listed leniency is one (not already allowed)."""
    from fuzz.fmi2lib import SIGNATURES

    instance_functions = set(SIGNATURES) - {
        "fmi2GetTypesPlatform",
        "fmi2GetVersion",
        "fmi2Instantiate",
        "fmi2FreeInstance",
    }
    assert set(fmi2_machine.STANDARD_ALLOWED) == instance_functions
    for function, states in fmi2_machine.LENIENT.items():
        if function != "fmi2CancelStep":  # always an error: its "leniency" is its message
            assert not states & fmi2_machine.STANDARD_ALLOWED[function], function


# ---- regressions: what the fuzzing found ---------------------------------------------------


def test_regression_an_overflowing_state_gives_an_error_not_an_infinite_energy(
    library: FMI2Library,
) -> None:
    """A finite but huge rate (|omega| ~ 1e154 rad/s: omega^2 overflows) made fmi2GetReal
    return energy = inf with fmi2OK, and the output and directional derivatives likewise."""
    c = _instance(library, CS, "overflow")
    library.fmi2EnterInitializationMode(c)
    assert library.fmi2SetReal(c, vr_array([17]), 1, real_array([1.3407807929942597e154])) == 0
    assert library.fmi2ExitInitializationMode(c) == FMI2_OK
    value = real_array([0.0])
    assert library.fmi2GetReal(c, vr_array([26]), 1, value) == FMI2_ERROR
    assert "fmi2GetReal: energy is not finite" in _errors(library, "overflow")[-1]
    out = real_array([0.0])
    assert (
        library.fmi2GetRealOutputDerivatives(c, vr_array([26]), 1, (ctypes.c_int * 1)(1), out)
        == FMI2_ERROR
    )
    assert (
        library.fmi2GetDirectionalDerivative(
            c, vr_array([26]), 1, vr_array([17]), 1, real_array([1.0]), out
        )
        == FMI2_ERROR
    )
    assert _errors(library, "overflow")[-1].startswith("fmi2GetDirectionalDerivative: ")
    # the instance still works: the state outputs themselves are finite
    assert library.fmi2GetReal(c, vr_array([12]), 1, value) == FMI2_OK
    assert math.isfinite(value[0])
    library.fmi2FreeInstance(c)


def test_regression_a_freed_or_foreign_fmu_state_is_refused_without_being_read(
    library: FMI2Library,
) -> None:
    """Reusing a freed FMU-state pointer was a heap use after free (the FMU read a tag from
    the freed block, ASan reports it: tests/test_fmu_sanitizers.py); now an instance only
    accepts the states it handed out and has not freed (and another instance's is refused)."""
    a, b = _instance(library, ME, "owner"), _instance(library, ME, "other")
    state = c_void_p()
    assert library.fmi2GetFMUstate(a, byref(state)) == FMI2_OK
    stale = c_void_p(state.value)
    assert library.fmi2SetFMUstate(b, stale) == FMI2_ERROR
    assert "not an FMU state of BrachiationRobot instance 'other'" in _errors(library, "other")[-1]
    assert library.fmi2FreeFMUstate(a, byref(state)) == FMI2_OK and state.value is None
    for call in (
        lambda: library.fmi2SetFMUstate(a, stale),
        lambda: library.fmi2FreeFMUstate(a, byref(c_void_p(stale.value))),
        lambda: library.fmi2SerializedFMUstateSize(a, stale, byref(ctypes.c_size_t())),
    ):
        assert call() == FMI2_ERROR
        assert "already freed" in _errors(library, "owner")[-1]
    # states the importer leaves behind are freed with the instance (valgrind: no leak)
    for _ in range(3):
        assert library.fmi2GetFMUstate(b, byref(c_void_p())) == FMI2_OK
    library.fmi2FreeInstance(a)
    library.fmi2FreeInstance(b)


def test_regression_event_indicators_of_an_overflowing_state_are_refused(
    library: FMI2Library,
) -> None:
    c = _instance(library, ME, "indicators")
    library.fmi2EnterInitializationMode(c)
    assert library.fmi2SetReal(c, vr_array([3]), 1, real_array([1e308])) == FMI2_OK  # l
    assert library.fmi2SetReal(c, vr_array([12]), 1, real_array([1.0])) == FMI2_OK
    z = (c_double * 2)()
    status = library.fmi2GetEventIndicators(c, z, 2)
    if status == FMI2_OK:  # finite after all on this platform: then they must be
        assert all(math.isfinite(v) for v in z)
    else:
        assert "is not finite" in _errors(library, "indicators")[-1]
    library.fmi2FreeInstance(c)
