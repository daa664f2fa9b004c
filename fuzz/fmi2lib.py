"""Builds of the FMU's shared library and a raw ctypes binding of its fmi2 functions.

The binding declares every pointer argument as ``c_void_p`` (or a ctypes array), so a caller
can pass NULL, zero-length and huge arrays, foreign FMU-state pointers and arbitrary byte
blobs: what fmpy's typed wrappers would refuse before the FMU sees them.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import tempfile
import zipfile
from ctypes import (
    CFUNCTYPE,
    Structure,
    c_char_p,
    c_double,
    c_int,
    c_size_t,
    c_uint,
    c_void_p,
)
from pathlib import Path

from brachiation_cosim.fmu import MODEL_IDENTIFIER, build_fmu

#: Flags of the sanitizer build (findings abort: a report can never be missed).
SANITIZER_FLAGS = (
    "-g",
    "-fsanitize=address,undefined",
    "-fno-omit-frame-pointer",
    "-fno-sanitize-recover=undefined",
)
#: Flags of the line-coverage build (gcov), for the atheris campaign's report.
COVERAGE_FLAGS = ("-g", "-O0", "--coverage")

FMI2_OK, FMI2_WARNING, FMI2_DISCARD, FMI2_ERROR, FMI2_FATAL, FMI2_PENDING = range(6)
ME, CS = 0, 1
GUID = "{8c4e810f-3df3-4a00-8276-176fa3c9f003}"


def build_library(out_dir: str | os.PathLike[str], flags: tuple[str, ...] = ()) -> Path:
    """Build the FMU with ``flags`` added (``brachiation_cosim.fmu.build_fmu``) and return the
    path of its extracted shared library."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu = build_fmu(out_dir / f"{MODEL_IDENTIFIER}.fmu", extra_flags=flags)
    with zipfile.ZipFile(fmu) as zf:
        name = next(n for n in zf.namelist() if n.startswith("binaries/"))
        target = out_dir / Path(name).name
        target.write_bytes(zf.read(name))
    return target


def libasan_path() -> str:
    """The libasan that gcc links (must be LD_PRELOADed into a Python that loads an ASan .so)."""
    return subprocess.run(
        ["gcc", "-print-file-name=libasan.so"], capture_output=True, text=True, check=True
    ).stdout.strip()


def sanitizer_env() -> dict[str, str]:
    """Environment for a subprocess that loads the sanitizer build into Python.

    Leak detection is off: the CPython interpreter itself leaks at exit; the FMU's own
    freeing is checked by valgrind (``--leak-check=full``) and by the memcheck driver.
    """
    return {
        **os.environ,
        "LD_PRELOAD": libasan_path(),
        "ASAN_OPTIONS": "detect_leaks=0:abort_on_error=1:allocator_may_return_null=1",
        "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1",
    }


fmi2CallbackLogger = CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p)
fmi2CallbackAllocateMemory = CFUNCTYPE(c_void_p, c_size_t, c_size_t)
fmi2CallbackFreeMemory = CFUNCTYPE(None, c_void_p)
fmi2StepFinished = CFUNCTYPE(None, c_void_p, c_int)


class CallbackFunctions(Structure):
    """fmi2CallbackFunctions."""

    _fields_ = [
        ("logger", fmi2CallbackLogger),
        ("allocateMemory", fmi2CallbackAllocateMemory),
        ("freeMemory", fmi2CallbackFreeMemory),
        ("stepFinished", fmi2StepFinished),
        ("componentEnvironment", c_void_p),
    ]


class EventInfo(Structure):
    """fmi2EventInfo."""

    _fields_ = [
        ("newDiscreteStatesNeeded", c_int),
        ("terminateSimulation", c_int),
        ("nominalsOfContinuousStatesChanged", c_int),
        ("valuesOfContinuousStatesChanged", c_int),
        ("nextEventTimeDefined", c_int),
        ("nextEventTime", c_double),
    ]


_P = c_void_p
#: restype, argtypes of every fmi2 function (pointers untyped on purpose: see module doc).
SIGNATURES: dict[str, tuple[object, list]] = {
    "fmi2GetTypesPlatform": (c_char_p, []),
    "fmi2GetVersion": (c_char_p, []),
    "fmi2SetDebugLogging": (c_int, [_P, c_int, c_size_t, _P]),
    "fmi2Instantiate": (c_void_p, [c_char_p, c_int, c_char_p, c_char_p, _P, c_int, c_int]),
    "fmi2FreeInstance": (None, [_P]),
    "fmi2SetupExperiment": (c_int, [_P, c_int, c_double, c_double, c_int, c_double]),
    "fmi2EnterInitializationMode": (c_int, [_P]),
    "fmi2ExitInitializationMode": (c_int, [_P]),
    "fmi2Terminate": (c_int, [_P]),
    "fmi2Reset": (c_int, [_P]),
    "fmi2GetReal": (c_int, [_P, _P, c_size_t, _P]),
    "fmi2GetInteger": (c_int, [_P, _P, c_size_t, _P]),
    "fmi2GetBoolean": (c_int, [_P, _P, c_size_t, _P]),
    "fmi2GetString": (c_int, [_P, _P, c_size_t, _P]),
    "fmi2SetReal": (c_int, [_P, _P, c_size_t, _P]),
    "fmi2SetInteger": (c_int, [_P, _P, c_size_t, _P]),
    "fmi2SetBoolean": (c_int, [_P, _P, c_size_t, _P]),
    "fmi2SetString": (c_int, [_P, _P, c_size_t, _P]),
    "fmi2GetFMUstate": (c_int, [_P, _P]),
    "fmi2SetFMUstate": (c_int, [_P, _P]),
    "fmi2FreeFMUstate": (c_int, [_P, _P]),
    "fmi2SerializedFMUstateSize": (c_int, [_P, _P, _P]),
    "fmi2SerializeFMUstate": (c_int, [_P, _P, _P, c_size_t]),
    "fmi2DeSerializeFMUstate": (c_int, [_P, _P, c_size_t, _P]),
    "fmi2GetDirectionalDerivative": (c_int, [_P, _P, c_size_t, _P, c_size_t, _P, _P]),
    "fmi2EnterEventMode": (c_int, [_P]),
    "fmi2NewDiscreteStates": (c_int, [_P, _P]),
    "fmi2EnterContinuousTimeMode": (c_int, [_P]),
    "fmi2CompletedIntegratorStep": (c_int, [_P, c_int, _P, _P]),
    "fmi2SetTime": (c_int, [_P, c_double]),
    "fmi2SetContinuousStates": (c_int, [_P, _P, c_size_t]),
    "fmi2GetDerivatives": (c_int, [_P, _P, c_size_t]),
    "fmi2GetEventIndicators": (c_int, [_P, _P, c_size_t]),
    "fmi2GetContinuousStates": (c_int, [_P, _P, c_size_t]),
    "fmi2GetNominalsOfContinuousStates": (c_int, [_P, _P, c_size_t]),
    "fmi2SetRealInputDerivatives": (c_int, [_P, _P, c_size_t, _P, _P]),
    "fmi2GetRealOutputDerivatives": (c_int, [_P, _P, c_size_t, _P, _P]),
    "fmi2DoStep": (c_int, [_P, c_double, c_double, c_int]),
    "fmi2CancelStep": (c_int, [_P]),
    "fmi2GetStatus": (c_int, [_P, c_int, _P]),
    "fmi2GetRealStatus": (c_int, [_P, c_int, _P]),
    "fmi2GetIntegerStatus": (c_int, [_P, c_int, _P]),
    "fmi2GetBooleanStatus": (c_int, [_P, c_int, _P]),
    "fmi2GetStringStatus": (c_int, [_P, c_int, _P]),
}


class FMI2Library:
    """The FMU's shared library with every fmi2 function bound, and a recording logger.

    ``log`` collects ``(instance name, status, category, message)`` of every logger call of
    every instance; ``callbacks(...)`` makes callback structs (complete or with members
    missing), kept alive as long as this object.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = str(path)
        self.dll = ctypes.CDLL(self.path)
        for name, (restype, argtypes) in SIGNATURES.items():
            function = getattr(self.dll, name)
            function.restype = restype
            function.argtypes = argtypes
        self.log: list[tuple[str, int, str, str]] = []
        libc = ctypes.CDLL(None)
        libc.calloc.restype, libc.calloc.argtypes = c_void_p, [c_size_t, c_size_t]
        libc.free.restype, libc.free.argtypes = None, [c_void_p]
        self._calloc = fmi2CallbackAllocateMemory(lambda n, size: libc.calloc(n, size))
        self._free = fmi2CallbackFreeMemory(lambda p: libc.free(p))
        self._logger = fmi2CallbackLogger(self._record)
        self._keep: list[object] = []

    def _record(self, env, name, status, category, message) -> None:  # noqa: ANN001
        # the FMU escapes '%' for printf-style loggers; this one does not format
        text = (message or b"").decode("utf-8", "replace").replace("%%", "%")
        self.log.append(
            (
                (name or b"").decode("utf-8", "replace"),
                int(status),
                (category or b"").decode("utf-8", "replace"),
                text,
            )
        )

    def callbacks(self, logger: bool = True, memory: bool = True) -> CallbackFunctions:
        """A callback struct; ``memory=False`` leaves allocateMemory/freeMemory NULL."""
        cb = CallbackFunctions()
        if logger:
            cb.logger = self._logger
        if memory:
            cb.allocateMemory = self._calloc
            cb.freeMemory = self._free
        self._keep.append(cb)
        return cb

    def __getattr__(self, name: str):  # noqa: ANN204 - the ctypes function
        return getattr(self.dll, name)


def real_array(values: list[float]) -> ctypes.Array:
    """A C array of fmi2Real."""
    return (c_double * len(values))(*values)


def vr_array(values: list[int]) -> ctypes.Array:
    """A C array of fmi2ValueReference (unsigned int; values are taken modulo 2**32)."""
    return (c_uint * len(values))(*[v % 2**32 for v in values])


def int_array(values: list[int]) -> ctypes.Array:
    """A C array of fmi2Integer / fmi2Boolean (int)."""
    return (c_int * len(values))(*values)


def pointer_to(obj: object) -> int:
    """Address of a ctypes object (for a c_void_p argument)."""
    return ctypes.addressof(obj)


def scratch_dir() -> Path:
    """A private directory for builds (removed by the OS's tmp cleaning)."""
    return Path(tempfile.mkdtemp(prefix="brachiation-fuzz-"))


__all__ = [
    "CS",
    "COVERAGE_FLAGS",
    "EventInfo",
    "FMI2Library",
    "FMI2_DISCARD",
    "FMI2_ERROR",
    "FMI2_FATAL",
    "FMI2_OK",
    "FMI2_PENDING",
    "FMI2_WARNING",
    "GUID",
    "ME",
    "SANITIZER_FLAGS",
    "build_library",
    "int_array",
    "libasan_path",
    "pointer_to",
    "real_array",
    "sanitizer_env",
    "scratch_dir",
    "vr_array",
]
