"""Stateful fuzzing of the FMU's FMI 2.0 API: a Hypothesis ``RuleBasedStateMachine``.

The machine drives up to four instances (Model Exchange and Co-Simulation) of one loaded
shared library through random sequences of fmi2 calls, in allowed and forbidden states, with
hostile arguments: invalid GUIDs, kinds, names and callbacks; valid, invalid, repeated and
huge value-reference arrays, zero-length arrays and NULL pointers; NaN, inf, huge, negative
and denormal values; any step size; FMU states that are real, foreign (another instance's),
forged, or serialized blobs that are corrupted, truncated, extended or random.

Properties checked after every call (an ``AssertionError`` names the call):

- the call returns a valid ``fmi2Status`` (and the host process survives it);
- a call that the state table forbids (:data:`STANDARD_ALLOWED`, the FMI 2.0 tables, plus
  the FMU's documented leniencies :data:`LENIENT`) returns ``fmi2Error`` with a logged message
  naming the function; a call with a bad argument returns ``fmi2Error``, where the machine can
  tell it is bad;
- every ``fmi2Error`` logs at least one message of the instance that starts with the
  function's name;
- a rejected call changes nothing: the instance's serialized FMU state (all of its data) is
  byte-identical before and after; argument errors leave the life-cycle state as it was;
  only an integration failure in ``fmi2DoStep`` moves the instance into the error state;
- every Real output of a successful call is finite; Integer and Boolean outputs are in range.

Run a campaign with :func:`run_campaign` or ``python -m fuzz.fmi2_machine LIBRARY``.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import sys
import time
from collections import Counter
from ctypes import byref, c_double, c_int, c_size_t, c_void_p
from dataclasses import dataclass, field

import hypothesis.core
import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import (
    RuleBasedStateMachine,
    initialize,
    precondition,
    rule,
    run_state_machine_as_test,
)

from brachiation_cosim import fmu_variables

from .fmi2lib import (
    CS,
    FMI2_DISCARD,
    FMI2_ERROR,
    FMI2_OK,
    GUID,
    ME,
    EventInfo,
    FMI2Library,
    int_array,
    real_array,
    vr_array,
)

# ---- the state table -------------------------------------------------------------------------

INSTANTIATED, INIT, EVENT, CONT, STEP_COMPLETE, TERMINATED, ERROR = (
    "instantiated",
    "initialization mode",
    "event mode",
    "continuous-time mode",
    "step complete",
    "terminated",
    "error",
)
ALL = frozenset({INSTANTIATED, INIT, EVENT, CONT, STEP_COMPLETE, TERMINATED, ERROR})
AFTER_INIT = frozenset({EVENT, CONT, STEP_COMPLETE})
READ = frozenset({INIT, EVENT, CONT, STEP_COMPLETE, TERMINATED, ERROR})
SET_ANY = frozenset({INSTANTIATED, INIT, EVENT, STEP_COMPLETE})

#: States (of those an instance can reach: stepFailed, stepInProgress and fatal never occur)
#: in which the FMI 2.0 tables (sections 3.2.3 and 4.2.4) allow each function.
STANDARD_ALLOWED: dict[str, frozenset[str]] = {
    "fmi2SetDebugLogging": ALL,
    "fmi2SetupExperiment": frozenset({INSTANTIATED}),
    "fmi2EnterInitializationMode": frozenset({INSTANTIATED}),
    "fmi2ExitInitializationMode": frozenset({INIT}),
    "fmi2Terminate": AFTER_INIT,
    "fmi2Reset": ALL,
    "fmi2GetReal": READ,
    "fmi2GetInteger": READ,
    "fmi2GetBoolean": READ,
    "fmi2GetString": READ,
    "fmi2SetReal": SET_ANY | {CONT},
    "fmi2SetInteger": SET_ANY,
    "fmi2SetBoolean": SET_ANY,
    "fmi2SetString": SET_ANY,
    "fmi2GetFMUstate": ALL,
    "fmi2SetFMUstate": ALL,
    "fmi2FreeFMUstate": ALL,
    "fmi2SerializedFMUstateSize": ALL,
    "fmi2SerializeFMUstate": ALL,
    "fmi2DeSerializeFMUstate": ALL,
    "fmi2GetDirectionalDerivative": READ,
    "fmi2EnterEventMode": frozenset({EVENT, CONT}),
    "fmi2NewDiscreteStates": frozenset({EVENT}),
    "fmi2EnterContinuousTimeMode": frozenset({EVENT}),
    "fmi2CompletedIntegratorStep": frozenset({CONT}),
    "fmi2SetTime": frozenset({EVENT, CONT}),
    "fmi2SetContinuousStates": frozenset({CONT}),
    "fmi2GetEventIndicators": frozenset({INIT, EVENT, CONT, TERMINATED, ERROR}),
    "fmi2GetContinuousStates": frozenset({INIT, EVENT, CONT, TERMINATED, ERROR}),
    "fmi2GetDerivatives": frozenset({EVENT, CONT, TERMINATED, ERROR}),
    "fmi2GetNominalsOfContinuousStates": frozenset({INSTANTIATED, EVENT, CONT, TERMINATED, ERROR}),
    "fmi2SetRealInputDerivatives": frozenset({INSTANTIATED, INIT, STEP_COMPLETE}),
    "fmi2GetRealOutputDerivatives": frozenset({STEP_COMPLETE, TERMINATED, ERROR}),
    "fmi2DoStep": frozenset({STEP_COMPLETE}),
    "fmi2CancelStep": frozenset(),  # only in stepInProgress, which never occurs
    "fmi2GetStatus": frozenset({STEP_COMPLETE, TERMINATED}),
    "fmi2GetRealStatus": frozenset({STEP_COMPLETE, TERMINATED}),
    "fmi2GetIntegerStatus": frozenset({STEP_COMPLETE, TERMINATED}),
    "fmi2GetBooleanStatus": frozenset({STEP_COMPLETE, TERMINATED}),
    "fmi2GetStringStatus": frozenset({STEP_COMPLETE, TERMINATED}),
}

#: Where the FMU (fmu/fmi2_glue.c) accepts a call the standard's table does not allow: the
#: deliberate, documented leniencies of fmu/README.md and the undocumented ones found here
#: (docs/fuzzing.md). "Accepts" means the state check passes; the arguments are still checked
#: (e.g. fmi2SetInteger has no settable variable, so only an empty call succeeds).
LENIENT: dict[str, frozenset[str]] = {
    "fmi2SetBoolean": frozenset({CONT}),  # documented: grip in continuous-time mode
    "fmi2GetDerivatives": frozenset({INIT}),  # documented
    "fmi2GetNominalsOfContinuousStates": frozenset({INIT}),  # undocumented
    "fmi2SetInteger": frozenset({CONT}),  # undocumented (no Integer input)
    "fmi2SetString": frozenset({CONT}),  # undocumented (no String variable)
    "fmi2SetRealInputDerivatives": frozenset({EVENT, CONT, TERMINATED, ERROR}),  # empty call
    "fmi2GetStatus": frozenset({ERROR}),  # documented: error state too
    "fmi2GetRealStatus": frozenset({ERROR}),
    "fmi2GetIntegerStatus": frozenset({ERROR}),
    "fmi2GetBooleanStatus": frozenset({ERROR}),
    "fmi2GetStringStatus": frozenset({ERROR}),
    "fmi2CancelStep": ALL,  # always an error, with its own message (no step to cancel)
}

#: Functions of one interface only (called on the other kind: fmi2Error, "only for ...").
ME_ONLY = frozenset(
    {
        "fmi2EnterEventMode",
        "fmi2NewDiscreteStates",
        "fmi2EnterContinuousTimeMode",
        "fmi2CompletedIntegratorStep",
        "fmi2SetTime",
        "fmi2SetContinuousStates",
        "fmi2GetEventIndicators",
        "fmi2GetContinuousStates",
        "fmi2GetDerivatives",
        "fmi2GetNominalsOfContinuousStates",
    }
)
CS_ONLY = frozenset(
    {
        "fmi2SetRealInputDerivatives",
        "fmi2GetRealOutputDerivatives",
        "fmi2DoStep",
        "fmi2CancelStep",
        "fmi2GetStatus",
        "fmi2GetRealStatus",
        "fmi2GetIntegerStatus",
        "fmi2GetBooleanStatus",
        "fmi2GetStringStatus",
    }
)


def fmu_allows(function: str, state: str) -> bool:
    """Whether the FMU's state check passes: the standard's table or a known leniency."""
    return state in STANDARD_ALLOWED[function] | LENIENT.get(function, frozenset())


# ---- the model's variables ---------------------------------------------------------------------

# From the FMU's one source of its variables (brachiation_cosim/fmu_variables.py). The
# machine relies on its layout: the Reals numbered 0..N_REAL-1, parameters first, then u, the
# states, the derivatives and the other outputs.
_VR = fmu_variables.VALUE_REFERENCES
_REALS = [v for v in fmu_variables.VARIABLES if v.type == "Real"]
N_REAL = len(_REALS)
VR_U, VR_THETA1, VR_OMEGA1, VR_OMEGA3, VR_DER_THETA1 = (
    _VR[name] for name in ("u", "theta1", "omega1", "omega3", "der(theta1)")
)
VR_IMPACT_LOSS, VR_CAPTURE_TOLERANCE, VR_L = (
    _VR[name] for name in ("impact_loss_J", "capture_tolerance", "l")
)
VR_GRASP_COUNT, VR_SUPPORT_ARM, VR_GRIP = (
    _VR[name] for name in ("grasp_count", "support_arm", "grip")
)
PARAMETERS = tuple(v.vr for v in _REALS if v.causality == "parameter")
STATES = range(VR_THETA1, VR_OMEGA3 + 1)
#: The outputs after the states and derivatives: x_ee .. impact_loss_J.
OTHER_OUTPUTS = range(_VR["x_ee"], VR_IMPACT_LOSS + 1)
DEFAULTS = {v.vr: float(v.start) for v in _REALS if v.start is not None}
assert sorted(v.vr for v in _REALS) == list(range(N_REAL)), "the Reals must be numbered 0.."
assert PARAMETERS == tuple(range(len(PARAMETERS))) and VR_U == len(PARAMETERS)


def real_value_ok(vr: int, value: float) -> bool:
    """model_check_real: whether fmi2SetReal accepts ``value`` for the Real ``vr``."""
    if not math.isfinite(value):
        return False
    if vr in _POSITIVE:
        return value > 0.0
    if vr in _NON_NEGATIVE:
        return value >= 0.0
    if vr == _VR["tolerance"]:
        return 1e-14 <= value <= 1e-2
    return True


_POSITIVE = {_VR[name] for name in ("m1", "m2", "m3", "l", "capture_tolerance")}
_NON_NEGATIVE = {_VR[name] for name in ("g", "fv1", "fv2", "fv3", "tau_max")}


# ---- strategies ------------------------------------------------------------------------------

SPECIAL_FLOATS = [
    math.nan,
    -math.nan,
    math.inf,
    -math.inf,
    0.0,
    -0.0,
    5e-324,
    -5e-324,
    2.2250738585072014e-308,
    1e-310,
    1e308,
    -1e308,
    1.7976931348623157e308,
    1e-14,
    1e-2,
    0.5,
    -1.0,
    1e9,
    1e-300,
]
floats = st.one_of(
    st.sampled_from(SPECIAL_FLOATS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10.0, 10.0),
)
#: plausible values, so that some sequences get far (initialized, stepping, grasping)
tame_floats = st.floats(-4.0, 4.0)
value_refs = st.one_of(
    st.integers(0, N_REAL),
    st.sampled_from(
        [VR_GRASP_COUNT, VR_SUPPORT_ARM, VR_GRIP, 39, 42, 49, 51, 999, 2**31 - 1, 2**31, 2**32 - 1]
    ),
    st.integers(0, 2**32 - 1),
)
vr_lists = st.lists(value_refs, max_size=8)
#: mostly valid Real value references (a single bad one makes the whole call an error)
real_vr_lists = st.one_of(st.lists(st.integers(0, N_REAL - 1), max_size=8), vr_lists)
instance_index = st.integers(0, 3)
#: where a rule first takes its instance by valid calls (None: as it is)
preps = st.sampled_from([None, "running", "running", "continuous"])
sizes = st.one_of(st.sampled_from([0, 1, 2, 5, 6, 7, 2**31, 2**32 + 6, 2**63]), st.integers(0, 12))


#: (function, state before, status) -> count, over a campaign (its coverage of the table)
STATS: Counter = Counter()
_HUGE: dict[int, object] = {}  # huge value-reference arrays, built once


@dataclass
class Instance:
    """One live instance and the machine's model of it."""

    handle: int
    kind: int
    name: str
    state: str = INSTANTIATED
    stop_time: float | None = None
    #: values the machine knows (set before the end of initialization): vr -> value
    reals: dict[int, float] = field(default_factory=lambda: dict(DEFAULTS))
    fmu_states: list[int] = field(default_factory=list)  # FMUstate pointers it owns


class FMI2Machine(RuleBasedStateMachine):
    """Random fmi2 call sequences against the library :attr:`library` (set by the runner)."""

    library: FMI2Library | None = None
    max_instances = 4

    def __init__(self) -> None:
        super().__init__()
        assert self.library is not None, "set FMI2Machine.library before running"
        self.lib = self.library
        self.instances: list[Instance] = []
        self.blobs: list[bytes] = []  # serialized states seen (any instance)
        self.counter = 0
        self.calls = 0
        self.last_errors: list[str] = []

    # ---- helpers --------------------------------------------------------------------------

    def pick(self, index: int) -> Instance:
        return self.instances[index % len(self.instances)]

    def snapshot(self, inst: Instance) -> bytes:
        """All of the instance's data, as its serialized FMU state (allowed in every state)."""
        lib, state = self.lib, c_void_p()
        assert lib.fmi2GetFMUstate(inst.handle, byref(state)) == FMI2_OK, lib.log[-1:]
        size = c_size_t()
        assert lib.fmi2SerializedFMUstateSize(inst.handle, state, byref(size)) == FMI2_OK
        buffer = ctypes.create_string_buffer(size.value)
        assert lib.fmi2SerializeFMUstate(inst.handle, state, buffer, size.value) == FMI2_OK
        assert lib.fmi2FreeFMUstate(inst.handle, byref(state)) == FMI2_OK
        return buffer.raw

    def call(
        self,
        inst: Instance,
        function: str,
        *args: object,
        bad: str | None = None,
        may_fail: bool = False,
    ) -> int:
        """Call ``function`` on ``inst`` and check the properties common to every call.

        ``bad``: the machine knows the arguments are invalid (the reason, for the message);
        ``may_fail``: valid arguments for which the model may still legitimately say no
        (e.g. derivatives of an overflowing state). Returns the status.
        """
        self.calls += 1
        wrong_kind = (function in ME_ONLY and inst.kind != ME) or (
            function in CS_ONLY and inst.kind != CS
        )
        forbidden = wrong_kind or not fmu_allows(function, inst.state)
        before = self.snapshot(inst)
        n_log = len(self.lib.log)
        status = getattr(self.lib, function)(inst.handle, *args)
        STATS[(function, inst.state, status)] += 1
        where = f"{function} in state '{inst.state}' ({'ME' if inst.kind == ME else 'CS'})"
        assert status in (0, 1, 2, 3, 4), f"{where}: invalid fmi2Status {status}"
        errors = [m for n, s, _, m in self.lib.log[n_log:] if n == inst.name and s >= 3]
        self.last_errors = errors
        if forbidden:
            expected = "only for" if wrong_kind else "not allowed in state"
            assert status == FMI2_ERROR, f"{where}: forbidden call returned {status}"
            assert errors and errors[-1].startswith(function) and expected in errors[-1], (
                f"{where}: refused without the message '{expected}': {errors}"
            )
        elif status in (FMI2_ERROR, FMI2_DISCARD):
            assert errors and errors[-1].startswith(function), (
                f"{where}: status {status} without a message naming the function: {errors}"
            )
            if bad is None and not may_fail:
                raise AssertionError(f"{where}: a valid call was refused: {errors}")
        elif bad is not None:
            raise AssertionError(f"{where}: accepted an invalid call ({bad})")
        elif status != FMI2_OK and not may_fail:
            raise AssertionError(f"{where}: status {status}: {errors}")
        if status in (FMI2_ERROR, FMI2_DISCARD):
            assert self.snapshot(inst) == before, f"{where}: a rejected call changed the data"
        return status

    @staticmethod
    def assert_finite(values: object, where: str) -> None:
        array = (
            np.ctypeslib.as_array(values)
            if isinstance(values, ctypes.Array)
            else (np.asarray(list(values), dtype=float))
        )
        bad = array[~np.isfinite(array)].tolist()
        assert not bad, f"{where}: returned non-finite values {bad[:4]} with fmi2OK"

    # ---- instances ------------------------------------------------------------------------

    @initialize(kind=st.sampled_from([ME, CS]))
    def first_instance(self, kind: int) -> None:
        self.instantiate(kind, GUID, "valid", "full", None)

    @precondition(lambda self: len(self.instances) < self.max_instances)
    @rule(
        kind=st.sampled_from([ME, CS, ME, CS, 2, -1, 2**31 - 1]),
        guid=st.sampled_from([GUID, GUID, GUID, None, "", GUID.upper(), GUID[:-1], "{x}" * 300]),
        name=st.sampled_from(["valid", "valid", "", None, "x" * 5000, "%s%n%d"]),
        callbacks=st.sampled_from(["full", "full", "full", "null", "no memory"]),
        resource=st.sampled_from([None, "", "file:///nonexistent/", "\u00e9" * 10, "%s" * 50]),
    )
    def instantiate(
        self, kind: int, guid: str | None, name: str | None, callbacks: str, resource: str | None
    ) -> None:
        lib = self.lib
        self.counter += 1
        unique = f"i{self.counter}"
        instance_name = {"valid": unique, "": "", None: None}.get(name, name)
        cb = None if callbacks == "null" else lib.callbacks(memory=callbacks == "full")
        valid = kind in (ME, CS) and guid == GUID and bool(instance_name) and callbacks == "full"
        n_log = len(lib.log)
        handle = lib.fmi2Instantiate(
            None if instance_name is None else instance_name.encode(),
            kind,
            None if guid is None else guid.encode(),
            None if resource is None else resource.encode(),
            None if cb is None else ctypes.addressof(cb),
            0,
            0,
        )
        if not valid:
            assert not handle, f"fmi2Instantiate accepted {kind=} {guid=} {name=} {callbacks=}"
            if cb is not None:  # a logger to say why
                assert any(
                    m.startswith("fmi2Instantiate") for _, s, _, m in lib.log[n_log:] if s >= 3
                ), "fmi2Instantiate failed without a message"
            return
        assert handle, f"fmi2Instantiate failed: {lib.log[n_log:]}"
        if instance_name != unique:  # keep log attribution unique: free and forget it
            lib.fmi2FreeInstance(handle)
            return
        self.instances.append(Instance(handle, kind, unique))

    @precondition(lambda self: self.instances)
    @rule(index=instance_index, free_states=st.booleans())
    def free_instance(self, index: int, free_states: bool = True) -> None:
        """Free an instance, its FMU states first or not (fmi2FreeInstance frees them)."""
        inst = self.pick(index)
        for state in inst.fmu_states if free_states else ():
            pointer = c_void_p(state)
            assert self.lib.fmi2FreeFMUstate(inst.handle, byref(pointer)) == FMI2_OK
        self.lib.fmi2FreeInstance(inst.handle)
        self.instances.remove(inst)

    def teardown(self) -> None:
        while self.instances:
            self.free_instance(0)
        self.lib.log.clear()  # bounded memory over a long campaign

    # ---- life cycle ---------------------------------------------------------------------

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        start=st.one_of(st.just(0.0), floats),
        stop=st.one_of(st.none(), floats, st.just(1e9)),
        tolerance=st.one_of(st.none(), floats),
    )
    def setup_experiment(
        self, index: int, start: float, stop: float | None, tolerance: float | None
    ) -> None:
        inst = self.pick(index)
        bad = None
        if not math.isfinite(start):
            bad = "non-finite start"
        elif stop is not None and not (math.isfinite(stop) and stop >= start):
            bad = "bad stop time"
        status = self.call(
            inst,
            "fmi2SetupExperiment",
            int(tolerance is not None),
            tolerance or 0.0,
            start,
            int(stop is not None),
            stop or 0.0,
            bad=bad,
        )
        if status == FMI2_OK:
            inst.stop_time = stop

    @precondition(lambda self: self.instances)
    @rule(index=instance_index)
    def enter_initialization(self, index: int) -> None:
        inst = self.pick(index)
        if self.call(inst, "fmi2EnterInitializationMode") == FMI2_OK:
            inst.state = INIT

    @precondition(lambda self: self.instances)
    @rule(index=instance_index)
    def exit_initialization(self, index: int) -> None:
        inst = self.pick(index)
        capture, length = inst.reals[VR_CAPTURE_TOLERANCE], inst.reals[VR_L]
        unknown = math.isnan(capture) or math.isnan(length)  # after an FMU state was set
        bad = "capture_tolerance >= l" if not unknown and not capture < length else None
        if self.call(inst, "fmi2ExitInitializationMode", bad=bad, may_fail=unknown) == FMI2_OK:
            inst.state = EVENT if inst.kind == ME else STEP_COMPLETE

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        goal=st.sampled_from(["running", "running", "continuous", "terminated", "error"]),
        start=st.sampled_from([0.0, 0.0, 1.5, -2.0, 1e6]),
        stop=st.sampled_from([None, None, 0.05, 10.0]),
        x=st.lists(
            st.one_of(tame_floats, tame_floats, tame_floats, floats), min_size=6, max_size=6
        ),
        grip=st.booleans(),
        u=st.sampled_from([0.0, 5.0, -40.0]),
    )
    def advance(
        self,
        index: int,
        goal: str,
        start: float,
        stop: float | None,
        x: list[float],
        grip: bool,
        u: float,
    ) -> None:
        """Take an instance by valid calls to a deep state (random sequences seldom get far)."""
        inst = self.pick(index)
        if inst.state == INSTANTIATED:
            self.setup_experiment(index, start, None if stop is None else start + stop, None)
            self.enter_initialization(index)
            values = x + [1e140 if goal == "error" else u]
            vrs = list(STATES) + [VR_OMEGA1 if goal == "error" else VR_U]
            if (
                self.call(
                    inst,
                    "fmi2SetReal",
                    vr_array(vrs),
                    7,
                    real_array(values),
                    bad=self._set_real_bad(inst, vrs, values),
                )
                == FMI2_OK
            ):
                inst.reals.update(zip(vrs, values, strict=True))
            self.call(inst, "fmi2SetBoolean", vr_array([VR_GRIP]), 1, int_array([int(grip)]))
        if inst.state == INIT:
            self.exit_initialization(index)
        if goal == "continuous" and inst.state == EVENT:
            self.mode_switch(index, "fmi2EnterContinuousTimeMode")
        if goal == "error" and inst.state == STEP_COMPLETE:
            self._step(inst, 0.01)
        if goal == "terminated" and inst.state in AFTER_INIT:
            self.terminate(index)
        self._check_outputs(inst, 26)

    def prepare(self, index: int, prep: str | None) -> Instance:
        """The instance, first taken to ``prep`` ("running"/"continuous") by valid calls."""
        if prep is not None:
            if self.pick(index).state in (TERMINATED, ERROR):
                self.reset(index)
            self.advance(index, prep, 0.0, None, [-3.0, 0.5, 0.2, 1.0, 0.0, -1.0], True, 1.0)
        return self.pick(index)

    @precondition(lambda self: self.instances)
    @rule(index=instance_index)
    def terminate(self, index: int) -> None:
        inst = self.pick(index)
        if self.call(inst, "fmi2Terminate") == FMI2_OK:
            inst.state = TERMINATED

    @precondition(lambda self: self.instances)
    @rule(index=instance_index)
    def reset(self, index: int) -> None:
        inst = self.pick(index)
        if self.call(inst, "fmi2Reset") == FMI2_OK:
            inst.state, inst.stop_time, inst.reals = INSTANTIATED, None, dict(DEFAULTS)

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        on=st.booleans(),
        categories=st.lists(
            st.sampled_from(
                ["logEvents", "logStatusWarning", "logStatusError", "logAll", "", "x" * 600, None]
            ),
            max_size=4,
        ),
        null=st.booleans(),
    )
    def set_debug_logging(self, index: int, on: bool, categories: list, null: bool) -> None:
        inst = self.pick(index)
        known = {"logEvents", "logStatusWarning", "logStatusError"}
        array = (ctypes.c_char_p * len(categories))(
            *[None if c is None else c.encode() for c in categories]
        )
        null = null and bool(categories)
        bad = (
            "NULL categories"
            if null
            else ("unknown category" if any(c not in known for c in categories) else None)
        )
        self.call(
            inst, "fmi2SetDebugLogging", int(on), len(categories), None if null else array, bad=bad
        )

    # ---- get/set --------------------------------------------------------------------------

    def _arrays(self, vrs: list[int], null: str, n: int) -> tuple[object, object, str | None]:
        """Value-reference array and the count passed with it (maybe NULL / a wrong count)."""
        vr = None if null == "vr" else vr_array(vrs)
        return vr, n, ("NULL array" if null != "none" and n > 0 else None)

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        prep=preps,
        vrs=real_vr_lists,
        null=st.sampled_from(["none"] * 6 + ["vr", "value"]),
    )
    def get_real(self, index: int, prep: str | None, vrs: list[int], null: str) -> None:
        inst = self.prepare(index, prep)
        vr, n, bad = self._arrays(vrs, null, len(vrs))
        values = real_array([0.0] * len(vrs))
        if bad is None and any(v % 2**32 >= N_REAL for v in vrs):
            bad = "unknown Real value reference"
        # derivatives are undefined where the dynamics overflow
        may_fail = any(VR_DER_THETA1 <= v <= VR_IMPACT_LOSS for v in vrs)
        status = self.call(
            inst,
            "fmi2GetReal",
            vr,
            n,
            None if null == "value" else values,
            bad=bad,
            may_fail=may_fail,
        )
        if status == FMI2_OK:
            self.assert_finite(values, f"fmi2GetReal({vrs})")

    @precondition(lambda self: self.instances)
    @rule(index=instance_index, n=st.sampled_from([10_000, 65_537]))
    def get_real_huge(self, index: int, n: int) -> None:
        """A huge array of repeated valid value references (every Real once, then repeats)."""
        inst = self.pick(index)
        if n not in _HUGE:
            _HUGE[n] = vr_array([i % N_REAL for i in range(n)])
        values = (c_double * n)()
        status = self.call(inst, "fmi2GetReal", _HUGE[n], n, values, may_fail=True)
        if status == FMI2_OK:
            self.assert_finite(values, "fmi2GetReal(huge)")

    def _set_real_bad(self, inst: Instance, vrs: list[int], values: list[float]) -> str | None:
        for vr, value in zip(vrs, values, strict=True):
            vr %= 2**32
            if vr >= N_REAL:
                return "unknown value reference"
            if vr >= VR_DER_THETA1:
                return "an output"
            if vr != VR_U and inst.state not in (INSTANTIATED, INIT):
                return "fixed after initialization"
            if not real_value_ok(vr, value):
                return "value out of range"
        return None

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        pairs=st.lists(
            st.tuples(
                st.one_of(st.integers(0, VR_OMEGA3), value_refs), st.one_of(tame_floats, floats)
            ),
            max_size=6,
        ),
        null=st.sampled_from(["none"] * 6 + ["vr", "value"]),
        repeat=st.sampled_from([1, 1, 1, 3, 5_000]),
    )
    def set_real(self, index: int, pairs: list, null: str, repeat: int) -> None:
        inst = self.pick(index)
        vrs = [v for v, _ in pairs] * repeat
        values = [x for _, x in pairs] * repeat
        vr, n, bad = self._arrays(vrs, null, len(vrs))
        bad = bad or self._set_real_bad(inst, vrs, values)
        status = self.call(
            inst, "fmi2SetReal", vr, n, None if null == "value" else real_array(values), bad=bad
        )
        if status == FMI2_OK:
            for v, x in zip(vrs, values, strict=True):
                inst.reals[v] = x

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        prep=preps,
        vrs=vr_lists,
        function=st.sampled_from(["fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString"]),
        null=st.sampled_from(["none"] * 6 + ["vr", "value"]),
    )
    def get_other(
        self, index: int, prep: str | None, vrs: list[int], function: str, null: str
    ) -> None:
        inst = self.prepare(index, prep)
        vr, n, bad = self._arrays(vrs, null, len(vrs))
        known = {
            "fmi2GetInteger": {VR_GRASP_COUNT, VR_SUPPORT_ARM},
            "fmi2GetBoolean": {VR_GRIP},
            "fmi2GetString": set(),
        }[function]
        if bad is None and any(v % 2**32 not in known for v in vrs):
            bad = "unknown value reference"
        values = (
            (c_void_p * len(vrs))() if function == "fmi2GetString" else int_array([-7] * len(vrs))
        )
        status = self.call(inst, function, vr, n, None if null == "value" else values, bad=bad)
        if status == FMI2_OK:
            for v, x in zip(vrs, values, strict=True):
                if v == VR_SUPPORT_ARM:
                    assert x in (1, 3), f"support_arm {x}"
                elif v == VR_GRASP_COUNT:
                    assert x >= 0, f"grasp_count {x}"
                else:
                    assert x in (0, 1), f"grip {x}"

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        vrs=vr_lists,
        function=st.sampled_from(["fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString"]),
        values=st.lists(st.integers(-(2**31), 2**31 - 1), min_size=8, max_size=8),
        null=st.sampled_from(["none"] * 6 + ["vr", "value"]),
    )
    def set_other(
        self, index: int, vrs: list[int], function: str, values: list[int], null: str
    ) -> None:
        inst = self.pick(index)
        vr, n, bad = self._arrays(vrs, null, len(vrs))
        settable = {VR_GRIP} if function == "fmi2SetBoolean" else set()
        if bad is None and any(v % 2**32 not in settable for v in vrs):
            bad = "not a settable value reference"
        if function == "fmi2SetString":
            array = (ctypes.c_char_p * len(vrs))(*[b"text%s"] * len(vrs))
        else:
            array = int_array(values[: len(vrs)])
        self.call(inst, function, vr, n, None if null == "value" else array, bad=bad)

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        prep=preps,
        unknowns=vr_lists,
        knowns=vr_lists,
        seeds=st.lists(floats, min_size=8, max_size=8),
        null=st.booleans(),
    )
    def directional_derivative(
        self,
        index: int,
        prep: str | None,
        unknowns: list[int],
        knowns: list[int],
        seeds: list[float],
        null: bool,
    ) -> None:
        inst = self.prepare(index, prep)
        out = real_array([0.0] * len(unknowns))
        seed = real_array(seeds[: len(knowns)])
        bad = None
        for k, s in zip(knowns, seeds, strict=False):
            k %= 2**32
            if not (k == VR_U or k in STATES or (k in PARAMETERS and inst.state == INIT)):
                bad = "not a known"
            elif not math.isfinite(s):
                bad = "non-finite seed"
            if bad:
                break
        if any(not (VR_THETA1 <= u % 2**32 <= VR_IMPACT_LOSS) for u in unknowns):
            bad = bad or "not an unknown"
        if null and (unknowns or knowns):
            bad = "NULL array"
        status = self.call(
            inst,
            "fmi2GetDirectionalDerivative",
            None if null else vr_array(unknowns),
            len(unknowns),
            None if null else vr_array(knowns),
            len(knowns),
            seed,
            None if null else out,
            bad=bad,
            may_fail=True,
        )
        if status == FMI2_OK:
            self.assert_finite(out, "fmi2GetDirectionalDerivative")

    # ---- FMU state ------------------------------------------------------------------------

    @precondition(lambda self: self.instances)
    @rule(index=instance_index, prep=preps, null=st.sampled_from([False] * 5 + [True]))
    def get_fmu_state(self, index: int, prep: str | None, null: bool) -> None:
        inst = self.prepare(index, prep)
        state = c_void_p()
        status = self.call(
            inst,
            "fmi2GetFMUstate",
            None if null else byref(state),
            bad="NULL pointer" if null else None,
        )
        if status == FMI2_OK:
            inst.fmu_states.append(state.value)

    def _any_state(self, choice: int) -> tuple[int | None, Instance | None]:
        """An FMU-state pointer of any instance (another instance's too) and its owner."""
        states = [(s, i) for i in self.instances for s in i.fmu_states]
        return states[choice % len(states)] if states else (None, None)

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        choice=st.integers(0, 50),
        kind=st.sampled_from(["real", "real", "real", "null", "foreign blob", "forged"]),
        blob=st.binary(min_size=300, max_size=300),
        after=st.integers(0, 30),
    )
    def set_fmu_state(self, index: int, choice: int, kind: str, blob: bytes, after: int) -> None:
        inst = self.pick(index)
        keep = None
        if kind == "real":
            pointer, owner = self._any_state(choice)
            if owner is None:
                return
            bad = None if owner is inst else "another instance's FMU state"
        elif kind == "null":
            pointer, bad = None, "NULL FMU state"
        else:
            # memory that is not one of the instance's states: random bytes, or random bytes
            # behind the tag that the FMU's states once carried (a forged or stale state)
            data = (b"TSRB" + blob[4:]) if kind == "forged" else blob
            keep = ctypes.create_string_buffer(data, len(data))
            pointer = ctypes.addressof(keep)
            bad = "not an FMU state"
        status = self.call(inst, "fmi2SetFMUstate", pointer, bad=bad)
        if status == FMI2_OK:
            self._after_new_state(inst, after)

    def _check_outputs(self, inst: Instance, vr: int) -> None:
        """After new data arrived: whatever is readable is finite or refused with a message
        (the Real ``vr`` alone, then every Real, the ME vectors and the output derivatives)."""
        if inst.state not in READ:
            return
        for vrs in ([vr % N_REAL], list(range(N_REAL))):
            value = real_array([0.0] * len(vrs))
            if (
                self.call(inst, "fmi2GetReal", vr_array(vrs), len(vrs), value, may_fail=True)
                == FMI2_OK
            ):
                self.assert_finite(value, f"fmi2GetReal({vrs}) after new data")
        if inst.kind == ME:
            for function, n in (("fmi2GetDerivatives", 6), ("fmi2GetEventIndicators", 2)):
                out = real_array([0.0] * n)
                if self.call(inst, function, out, n, may_fail=True) == FMI2_OK:
                    self.assert_finite(out, function)
        elif inst.state != INIT:
            outputs = list(STATES) + list(OTHER_OUTPUTS)
            out = real_array([0.0] * len(outputs))
            if (
                self.call(
                    inst,
                    "fmi2GetRealOutputDerivatives",
                    vr_array(outputs),
                    len(outputs),
                    int_array([1] * len(outputs)),
                    out,
                    may_fail=True,
                )
                == FMI2_OK
            ):
                self.assert_finite(out, "fmi2GetRealOutputDerivatives")

    @precondition(lambda self: any(i.fmu_states for i in self.instances))
    @rule(index=instance_index, choice=st.integers(0, 50), null=st.booleans())
    def free_fmu_state(self, index: int, choice: int, null: bool) -> None:
        owner = [i for i in self.instances if i.fmu_states][
            index % sum(1 for i in self.instances if i.fmu_states)
        ]
        pointer = c_void_p(owner.fmu_states[choice % len(owner.fmu_states)])
        stale = pointer.value
        status = self.call(
            owner,
            "fmi2FreeFMUstate",
            None if null else byref(pointer),
            bad="NULL pointer" if null else None,
        )
        if status == FMI2_OK:
            owner.fmu_states.remove(owner.fmu_states[choice % len(owner.fmu_states)])
            assert pointer.value is None, "fmi2FreeFMUstate did not clear the pointer"
            # the stale copy of the pointer is refused, not used after free
            self.call(owner, "fmi2SetFMUstate", stale, bad="a freed FMU state")

    @precondition(lambda self: any(i.fmu_states for i in self.instances))
    @rule(
        index=instance_index,
        choice=st.integers(0, 50),
        size=st.one_of(st.just(None), sizes),
        null=st.sampled_from(["none"] * 5 + ["buf"]),
    )
    def serialize(self, index: int, choice: int, size: int | None, null: str) -> None:
        inst = self.pick(index)
        pointer, owner = self._any_state(choice)
        n = c_size_t()
        status = self.call(
            inst,
            "fmi2SerializedFMUstateSize",
            pointer,
            byref(n),
            bad=None if owner is inst else "another instance's FMU state",
        )
        if status != FMI2_OK:
            return
        real = n.value
        wanted = real if size is None else min(size, 1 << 16)  # never lie about the buffer
        buffer = ctypes.create_string_buffer(wanted)
        bad = "NULL buffer" if null == "buf" else ("buffer too small" if wanted < real else None)
        status = self.call(
            inst,
            "fmi2SerializeFMUstate",
            pointer,
            None if null == "buf" else buffer,
            wanted,
            bad=bad,
        )
        if status == FMI2_OK:
            self.blobs.append(buffer.raw[:real])

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        choice=st.integers(0, 50),
        mutation=st.sampled_from(
            [
                "none",
                "none",
                "flip",
                "truncate",
                "extend",
                "random",
                "empty",
                "header",
                "forge",
                "null",
            ]
        ),
        position=st.integers(0, 10_000),
        byte=st.integers(1, 255),
        noise=st.binary(max_size=400),
        reuse=st.booleans(),
        after=st.integers(0, 30),
    )
    def deserialize(
        self,
        index: int,
        choice: int,
        mutation: str,
        position: int,
        byte: int,
        noise: bytes,
        reuse: bool,
        after: int,
    ) -> None:
        inst = self.pick(index)
        # one of the blobs seen (maybe another instance's), or this instance's state now
        blob = (
            self.blobs[choice % len(self.blobs)]
            if self.blobs and choice % 2
            else (self.snapshot(inst))
        )
        bad = None
        may_fail = False
        if mutation == "flip":  # any one changed byte breaks magic, size or checksum
            i = position % len(blob)
            blob = blob[:i] + bytes([blob[i] ^ byte]) + blob[i + 1 :]
            bad = "corrupted"
        elif mutation == "truncate":
            blob, bad = blob[: position % len(blob)], "truncated"
        elif mutation == "extend":
            blob, bad = blob + noise + b"\0", "extended"
        elif mutation == "random":
            blob, bad = noise, "random"
        elif mutation == "empty":
            blob, bad = b"", "empty"
        elif mutation == "header":  # the right header, a random payload of the wrong size
            blob, bad = blob[:16] + noise, "wrong payload"
            if len(noise) == len(blob) - 16:
                bad, may_fail = None, True
        elif mutation == "forge":  # a valid header and checksum over random content
            payload = (
                (noise * (1 + 232 // max(1, len(noise))))[: len(blob) - 16]
                if noise
                else bytes(len(blob) - 16)
            )
            blob = blob[:12] + fnv1a(payload).to_bytes(4, sys.byteorder) + payload
            bad, may_fail = None, True
        elif mutation == "null":
            bad = "NULL buffer"
        target = c_void_p()
        owned = False
        if reuse and inst.fmu_states:  # overwrite one of its own states in place
            target, owned = c_void_p(inst.fmu_states[choice % len(inst.fmu_states)]), True
        buffer = ctypes.create_string_buffer(blob, max(1, len(blob)))
        status = self.call(
            inst,
            "fmi2DeSerializeFMUstate",
            None if mutation == "null" else buffer,
            len(blob),
            byref(target),
            bad=bad,
            may_fail=may_fail,
        )
        if status == FMI2_OK and not owned:
            inst.fmu_states.append(target.value)
        if status == FMI2_OK and mutation == "forge":  # accepted content: does it hold up?
            self.set_fmu_state_pointer(inst, target.value, after)

    def set_fmu_state_pointer(self, inst: Instance, pointer: int, after: int) -> None:
        if self.call(inst, "fmi2SetFMUstate", pointer) == FMI2_OK:
            self._after_new_state(inst, after)

    def _after_new_state(self, inst: Instance, after: int) -> None:
        """A state was set: it leaves the error state; its outputs and a step hold up."""
        if inst.state == ERROR:  # restoring a state is the way out of the error state
            inst.state = EVENT if inst.kind == ME else STEP_COMPLETE
        # the parameters are the state's now: no more predictions from the shadow values
        inst.reals.update({VR_CAPTURE_TOLERANCE: math.nan, VR_L: math.nan})
        self._check_outputs(inst, after)
        if inst.kind == CS and inst.state == STEP_COMPLETE:
            self._step(inst, 0.01)

    # ---- Co-Simulation ----------------------------------------------------------------------

    def _time(self, inst: Instance) -> float | None:
        t = c_double()
        if inst.kind != CS or inst.state not in (STEP_COMPLETE, TERMINATED, ERROR):
            return None
        assert self.lib.fmi2GetRealStatus(inst.handle, 2, byref(t)) == FMI2_OK  # last time
        return t.value

    def _step(self, inst: Instance, h: float, t: float | None = None, no_set: int = 0) -> int:
        now = self._time(inst)
        t = now if t is None else t
        bad = None
        if now is not None and t is not None:
            t_end = t + h
            if not (h > 0.0 and math.isfinite(h)):
                bad = "step size"
            elif not math.isfinite(t) or abs(t - now) > 1e-9 * max(1.0, abs(now)):
                bad = "communication point"
            elif inst.stop_time is not None and t_end > inst.stop_time + 1e-9 * max(
                1.0, abs(inst.stop_time)
            ):
                bad = "past stopTime"
        status = self.call(
            inst, "fmi2DoStep", 0.0 if t is None else t, h, no_set, bad=bad, may_fail=True
        )
        n_errors = self.last_errors
        if status == FMI2_ERROR and bad is None and inst.state == STEP_COMPLETE and inst.kind == CS:
            # valid arguments: only an integration failure may refuse it, into the error state
            assert any(
                "integrator failed" in m or "undefined" in m or "singular" in m for m in n_errors
            ), n_errors
            inst.state = ERROR
        if status == FMI2_OK:
            assert self._time(inst) == t + h or abs(self._time(inst) - (t + h)) <= 1e-12 * max(
                1.0, abs(t + h)
            ), "time after fmi2DoStep"
            self._check_outputs(inst, 26)
        return status

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        prep=st.sampled_from([None, "running", "running", "continuous"]),
        h=st.one_of(st.sampled_from([0.01, 0.01, 0.001, 0.1, 1.0]), floats),
        offset=st.one_of(st.just(0.0), st.just(0.0), floats),
        no_set=st.booleans(),
    )
    def do_step(self, index: int, prep: str | None, h: float, offset: float, no_set: bool) -> None:
        inst = self.prepare(index, prep)
        if abs(h) > 100.0 and math.isfinite(h):
            h = math.copysign(100.0, h)  # hours of simulated time would only burn the budget
        now = self._time(inst)
        self._step(inst, h, None if now is None else now + offset, int(no_set))

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        prep=preps,
        kind=st.integers(-2, 5),
        function=st.sampled_from(
            [
                "fmi2GetStatus",
                "fmi2GetRealStatus",
                "fmi2GetIntegerStatus",
                "fmi2GetBooleanStatus",
                "fmi2GetStringStatus",
            ]
        ),
        null=st.booleans(),
    )
    def status_inquiry(
        self, index: int, prep: str | None, kind: int, function: str, null: bool
    ) -> None:
        inst = self.prepare(index, prep)
        value = ctypes.create_string_buffer(16)
        available = (function == "fmi2GetRealStatus" and kind == 2) or (
            function == "fmi2GetBooleanStatus" and kind == 3
        )  # LastSuccessfulTime, Terminated
        status = self.call(
            inst,
            function,
            kind,
            None if null else value,
            bad="NULL pointer" if null else None,
            may_fail=not available,
        )
        if status == FMI2_OK and function == "fmi2GetRealStatus":
            self.assert_finite([c_double.from_buffer(value).value], function)
        if available and not null and status not in (FMI2_OK, FMI2_ERROR):
            raise AssertionError(f"{function}({kind}) returned {status}")

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        prep=preps,
        vrs=vr_lists,
        orders=st.lists(st.integers(-1, 3), min_size=8, max_size=8),
        null=st.booleans(),
    )
    def output_derivatives(
        self, index: int, prep: str | None, vrs: list[int], orders: list[int], null: bool
    ) -> None:
        inst = self.prepare(index, prep)
        outputs = set(STATES) | set(OTHER_OUTPUTS)
        bad = None
        if vrs and null:
            bad = "NULL"
        elif any(v % 2**32 not in outputs or o != 1 for v, o in zip(vrs, orders, strict=False)):
            bad = "not an output or order != 1"
        out = real_array([0.0] * len(vrs))
        status = self.call(
            inst,
            "fmi2GetRealOutputDerivatives",
            None if null else vr_array(vrs),
            len(vrs),
            int_array(orders[: len(vrs)]),
            out,
            bad=bad,
            may_fail=True,
        )
        if status == FMI2_OK:
            self.assert_finite(out, "fmi2GetRealOutputDerivatives")

    @precondition(lambda self: self.instances)
    @rule(index=instance_index, n=st.integers(0, 2))
    def input_derivatives_and_cancel(self, index: int, n: int) -> None:
        inst = self.pick(index)
        self.call(
            inst,
            "fmi2SetRealInputDerivatives",
            vr_array([VR_U] * n),
            n,
            int_array([1] * n),
            real_array([1.0] * n),
            bad="not supported" if n else None,
        )
        self.call(inst, "fmi2CancelStep", bad="nothing to cancel")

    # ---- Model Exchange ---------------------------------------------------------------------

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        function=st.sampled_from(["fmi2EnterEventMode", "fmi2EnterContinuousTimeMode"]),
    )
    def mode_switch(self, index: int, function: str) -> None:
        inst = self.pick(index)
        if self.call(inst, function) == FMI2_OK:
            inst.state = EVENT if function == "fmi2EnterEventMode" else CONT

    @precondition(lambda self: self.instances)
    @rule(index=instance_index, prep=preps, t=st.one_of(tame_floats, floats))
    def set_time(self, index: int, prep: str | None, t: float) -> None:
        self.call(
            self.prepare(index, prep),
            "fmi2SetTime",
            t,
            bad=None if math.isfinite(t) else "non-finite time",
        )

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        prep=preps,
        x=st.lists(st.one_of(tame_floats, tame_floats, floats), min_size=6, max_size=6),
        nx=st.sampled_from([6, 6, 6, 0, 5, 7, 2**40]),
        null=st.sampled_from([False] * 5 + [True]),
    )
    def set_continuous_states(
        self, index: int, prep: str | None, x: list[float], nx: int, null: bool
    ) -> None:
        inst = self.prepare(index, prep)
        bad = None
        if nx != 6 or null:
            bad = "wrong size or NULL"
        elif not all(math.isfinite(v) for v in x):
            bad = "non-finite state"
        array = real_array(x + [0.0] * 2)  # never read past: nx > 6 is refused first
        self.call(inst, "fmi2SetContinuousStates", None if null else array, nx, bad=bad)

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        prep=preps,
        function=st.sampled_from(
            [
                "fmi2GetDerivatives",
                "fmi2GetEventIndicators",
                "fmi2GetContinuousStates",
                "fmi2GetNominalsOfContinuousStates",
            ]
        ),
        n=st.sampled_from([6, 6, 2, 2, 0, 1, 5, 7, 2**40]),
        null=st.sampled_from([False] * 5 + [True]),
    )
    def me_vectors(self, index: int, prep: str | None, function: str, n: int, null: bool) -> None:
        inst = self.prepare(index, prep)
        expected = 2 if function == "fmi2GetEventIndicators" else 6
        out = real_array([0.0] * 8)  # never written past: a wrong n is refused first
        bad = "wrong size or NULL" if n != expected or null else None
        status = self.call(
            inst,
            function,
            None if null else out,
            n,
            bad=bad,
            may_fail=function == "fmi2GetDerivatives",
        )
        if status == FMI2_OK:
            self.assert_finite(list(out)[:expected], function)

    @precondition(lambda self: self.instances)
    @rule(index=instance_index, prep=preps, null=st.sampled_from([False] * 5 + [True]))
    def new_discrete_states(self, index: int, prep: str | None, null: bool) -> None:
        inst = self.prepare(index, prep)
        info = EventInfo()
        status = self.call(
            inst,
            "fmi2NewDiscreteStates",
            None if null else byref(info),
            bad="NULL eventInfo" if null else None,
            may_fail=True,
        )
        if status == FMI2_OK:
            assert info.terminateSimulation == 0 and info.nextEventTimeDefined == 0
            self._check_outputs(inst, 26)

    @precondition(lambda self: self.instances)
    @rule(
        index=instance_index,
        prep=preps,
        no_set=st.booleans(),
        null=st.sampled_from(["none"] * 4 + ["enter", "terminate"]),
    )
    def completed_integrator_step(
        self, index: int, prep: str | None, no_set: bool, null: str
    ) -> None:
        inst = self.prepare(index, prep)
        enter, term = c_int(-5), c_int(-5)
        status = self.call(
            inst,
            "fmi2CompletedIntegratorStep",
            int(no_set),
            None if null == "enter" else byref(enter),
            None if null == "terminate" else byref(term),
            bad=None if null == "none" else "NULL output",
        )
        if status == FMI2_OK:
            assert enter.value in (0, 1) and term.value == 0


def fnv1a(data: bytes) -> int:
    """FNV-1a (32 bit), the serialized state's checksum, to forge valid-looking blobs."""
    h = 2166136261
    for b in data:
        h = ((h ^ b) * 16777619) & 0xFFFFFFFF
    return h


def run_campaign(library: str, sequences: int, seed: int = 0, steps: int = 30) -> dict:
    """Run ``sequences`` random call sequences of up to ``steps`` calls against ``library``.

    Returns a summary (sequences, calls, wall and CPU seconds, sequences per second of
    each). Raises the first
    falsifying example's error (Hypothesis shrinks it and prints the steps).
    """
    FMI2Machine.library = FMI2Library(library)
    calls = [0]
    original_teardown = FMI2Machine.teardown

    def teardown(self: FMI2Machine) -> None:
        calls[0] += self.calls
        original_teardown(self)

    FMI2Machine.teardown = teardown  # count calls across sequences
    hypothesis.core.global_force_seed = seed  # the same sequences for the same seed
    config = settings(
        max_examples=sequences,
        stateful_step_count=steps,
        deadline=None,
        database=None,
        derandomize=False,
        print_blob=True,
        suppress_health_check=list(HealthCheck),
    )
    start, cpu_start = time.perf_counter(), time.process_time()
    try:
        run_state_machine_as_test(FMI2Machine, settings=config)
    finally:
        FMI2Machine.teardown = original_teardown
        hypothesis.core.global_force_seed = None
    seconds = time.perf_counter() - start
    cpu_seconds = time.process_time() - cpu_start  # robust against other loads of the machine
    pairs = {(f, st_) for f, st_, _ in STATS}
    ok = sum(n for (_, _, status), n in STATS.items() if status == FMI2_OK)
    return {
        "sequences": sequences,
        "calls": calls[0],
        "seconds": seconds,
        "sequences_per_s": sequences / seconds,
        "cpu_seconds": cpu_seconds,
        "sequences_per_cpu_s": sequences / cpu_seconds,
        "seed": seed,
        "steps": steps,
        "function_state_pairs": len(pairs),
        "ok_fraction": ok / max(1, sum(STATS.values())),
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m fuzz.fmi2_machine LIBRARY [--sequences N] [--seed S]``: print a JSON line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("library", help="the FMU's shared library (.so)")
    parser.add_argument("--sequences", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=30, help="calls per sequence (max)")
    args = parser.parse_args(argv)
    print(json.dumps(run_campaign(args.library, args.sequences, args.seed, args.steps)))
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["FMI2Machine", "LENIENT", "STANDARD_ALLOWED", "fmu_allows", "run_campaign"]
