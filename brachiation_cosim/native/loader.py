"""Building and loading the compiled kernels of :mod:`brachiation_cosim.native`.

Building. The shared library is compiled on first use (``$CC`` or ``gcc``, the flags
:data:`COMPILE_FLAGS`) into the cache of :mod:`brachiation_cosim.fmu`:
``$XDG_CACHE_HOME/brachiation-cosim/brachiation-native-<hash>.so`` (default
``~/.cache/...``), the hash taken over the sources, the compiler command, the flags and the
platform, so that a change of any of them rebuilds. It is compiled into a temporary file in
that directory and renamed into place, so concurrent processes (parallel test runs) never
load a half-written library. Without a compiler, or if the build fails, :func:`available`
is False and every kernel raises :class:`~brachiation_cosim.errors.NativeError` (a
RuntimeError) naming the cause; importing this module never fails.

Use. The numpy functions are decorated with :func:`accelerated`: a call runs the kernel
when it is available and the numpy code otherwise (or when the environment variable
``BRACHIATION_COSIM_NATIVE=0`` switches the kernels off, e.g. to compare the two in a
benchmark); ``function.numpy`` is always the numpy code, the reference of the tests.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from functools import wraps
from pathlib import Path
from typing import TypeVar

from ..errors import NativeError
from ..fmu import COMPILE_FLAGS as FMU_COMPILE_FLAGS

__all__ = [
    "COMPILE_FLAGS",
    "DISABLE_VARIABLE",
    "accelerated",
    "available",
    "enabled",
    "library_path",
    "unavailable_reason",
]

#: gcc flags: those of the FMU (strict C99, warnings are errors, a position-independent shared
#: object exporting only the ``bc_*`` entry points, so the generated ``brachiation_*``
#: functions compiled in cannot clash with the FMU's copies in the same process), optimised
#: for the machine that builds them: ``-O3 -march=native`` (the library is built on each
#: machine and cached per processor, :func:`_processor`), with ``-ffp-contract=off`` so that
#: no multiply-add is fused and every kernel rounds as its numpy reference does. On this
#: project's machine (AVX2) the rollout with its Jacobians over 90 stages took 144 us against
#: 204 us with the FMU's ``-O2``, the QP's assembly 76 us against 88 us (bench_native.py),
#: with the same results.
COMPILE_FLAGS = (
    *(flag for flag in FMU_COMPILE_FLAGS if flag != "-O2"),
    "-O3",
    "-march=native",
    "-ffp-contract=off",
)

_KERNEL_SOURCE = Path(__file__).resolve().parent / "prediction.c"
_MPC_KERNEL_SOURCE = Path(__file__).resolve().parent / "mpc.c"
_LIBRARY_STEM = "brachiation-native"

_lock = threading.Lock()
_library: ctypes.CDLL | None = None
_library_file: Path | None = None
_failure: str | None = None

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)

#: Environment variable: ``0`` switches the kernels off (the numpy code runs instead).
DISABLE_VARIABLE = "BRACHIATION_COSIM_NATIVE"


# -- building and loading ------------------------------------------------------------------


def _sources() -> dict[str, Path]:
    """The files the library is built from: name -> path (the generated ones from the FMU's
    source directory: ``fmu/`` of a checkout, ``fmu_sources/`` of an installed package)."""
    from ..fmu import FMU_SOURCE_DIR

    generated = Path(FMU_SOURCE_DIR) / "generated"
    files = {
        "prediction.c": _KERNEL_SOURCE,
        "mpc.c": _MPC_KERNEL_SOURCE,
        "kernels.h": _KERNEL_SOURCE.parent / "kernels.h",
        "robot_equations.c": generated / "robot_equations.c",
        "robot_equations.h": generated / "robot_equations.h",
    }
    missing = [str(path) for path in files.values() if not path.is_file()]
    if missing:
        raise NativeError(f"native kernel sources missing: {', '.join(missing)}")
    return files


def _processor() -> str:
    """What ``-march=native`` builds for: the processor's model and instruction-set flags
    (``/proc/cpuinfo`` on Linux, else :func:`platform.processor`)."""
    try:
        lines = Path("/proc/cpuinfo").read_text(errors="replace").splitlines()
    except OSError:
        return platform.processor()
    wanted = ("model name", "flags", "Features", "CPU part")
    seen = {}
    for line in lines:
        key = line.split(":", 1)[0].strip()
        if key in wanted and key not in seen:
            seen[key] = line
    return hashlib.sha256("\n".join(seen.values()).encode()).hexdigest()[:16]


def _suffix() -> str:
    return {"darwin": ".dylib", "win32": ".dll"}.get(sys.platform, ".so")


def _build(compiler: str) -> Path:
    """The cached library, compiled first if it is not there; raises NativeError."""
    from ..fmu import _cache_dir

    files = _sources()
    digest = hashlib.sha256()
    # The machine too: a home directory (the default cache) may be shared by machines of
    # different architectures or processors (-march=native).
    digest.update(f"{sys.platform} {platform.machine()} {_processor()} {compiler}".encode())
    digest.update(" ".join(COMPILE_FLAGS).encode())
    for name in sorted(files):
        digest.update(name.encode())
        digest.update(files[name].read_bytes())
    cache = _cache_dir()
    target = cache / f"{_LIBRARY_STEM}-{digest.hexdigest()[:16]}{_suffix()}"
    if target.is_file():
        return target
    if shutil.which(compiler) is None:
        raise NativeError(
            f"C compiler {compiler!r} not found on PATH (set CC or install gcc), so the "
            "native kernels cannot be built"
        )
    try:
        cache.mkdir(parents=True, exist_ok=True)
        fd, partial_name = tempfile.mkstemp(dir=cache, prefix=f".{target.name}.", suffix=".tmp")
        os.close(fd)
    except OSError as exc:
        raise NativeError(f"cannot write the native kernels to {cache}: {exc}") from exc
    partial = Path(partial_name)
    cmd = [
        compiler,
        *COMPILE_FLAGS,
        f"-I{files['robot_equations.h'].parent}",
        str(files["prediction.c"]),
        str(files["mpc.c"]),
        str(files["robot_equations.c"]),
        "-o",
        str(partial),
        "-lm",
    ]
    try:
        try:
            result = subprocess.run(
                cmd, capture_output=True, text=True, check=False, timeout=300
            )
        except (OSError, subprocess.SubprocessError) as exc:
            raise NativeError(f"could not run {compiler!r}: {exc}") from exc
        if result.returncode != 0:
            details = result.stderr.strip()
            raise NativeError(
                f"compiling the native kernels failed (exit {result.returncode}): "
                f"{' '.join(cmd)}" + (f"\n{details}" if details else "")
            )
        # mkstemp makes the file private; a shared library is normally world-readable.
        os.chmod(partial, 0o755)
        # Atomic rename: a concurrent process loads either no file or a complete one (two
        # processes building at once both write complete files; the last rename wins).
        os.replace(partial, target)
    finally:
        if partial.exists():
            partial.unlink()
    return target


def _declare(lib: ctypes.CDLL) -> None:
    """Argument types of the entry points (see prediction.c and mpc.c for the layouts)."""
    d, i, f = _DOUBLE_P, ctypes.c_int, ctypes.c_double
    lib.bc_prediction_model.argtypes = [d, i, d, d, f, d, d, d]
    lib.bc_prediction_model.restype = None
    lib.bc_rk4_step_with_jacobians.argtypes = [d, i, d, d, f, d, d, d]
    lib.bc_rk4_step_with_jacobians.restype = None
    lib.bc_rk4_step_per_parameters.argtypes = [i, d, d, f, f, d]
    lib.bc_rk4_step_per_parameters.restype = None
    lib.bc_rollout_with_feedback.argtypes = [d, i, d, d, d, d, f, f, d, d]
    lib.bc_rollout_with_feedback.restype = None
    ints = ctypes.POINTER(ctypes.c_int)
    lib.bc_condensed_qp.argtypes = [i] * 5 + [d, d, i, ints, d, d, i, ints] + [d] * 21
    lib.bc_condensed_qp.restype = ctypes.c_int
    lib.bc_condensed_solution.argtypes = [i] * 5 + [d] * 11
    lib.bc_condensed_solution.restype = None
    lib.bc_gripper_output_map.argtypes = [d, i, d, d, d]
    lib.bc_gripper_output_map.restype = None
    lib.bc_lqr_recursion.argtypes = [i, d, d, d, f, d, d, d]
    lib.bc_lqr_recursion.restype = None
    lib.bc_closed_loop_sensitivities.argtypes = [i, d, d, d, d, d]
    lib.bc_closed_loop_sensitivities.restype = None
    lib.bc_rollout_with_jacobians.argtypes = [d, i, d, d, f, d, d, d]
    lib.bc_rollout_with_jacobians.restype = None
    lib.bc_swing_step_qp.argtypes = [d, i, d, d, d, d, d, f, i, d, d, i, f, f, f, i, ints, f,
                                     f, i, f, i, d, d, d, d, d, d, d]
    lib.bc_swing_step_qp.restype = ctypes.c_int
    lib.bc_joint_update.argtypes = [d, ints, f, d, d, d, f, f, f, f, d, d, d, d, d, d]
    lib.bc_joint_update.restype = ctypes.c_int
    lib.bc_through_grasp.argtypes = [d, d, f, f, f, d]
    lib.bc_through_grasp.restype = ctypes.c_int
    lib.bc_through_grasp_many.argtypes = [i, d, d, f, f, d, d]
    lib.bc_through_grasp_many.restype = ctypes.c_int
    lib.bc_joint_through_grasp.argtypes = [d, ints, ints, ints, f, d, d, d, f, f, d, d, d, d,
                                           d, d]
    lib.bc_joint_through_grasp.restype = ctypes.c_int


def _load() -> ctypes.CDLL:
    """The loaded library (built on first use); NativeError with the cause otherwise."""
    global _library, _library_file, _failure
    if _library is not None:
        return _library
    with _lock:
        if _library is None and _failure is None:
            try:
                path = _build(os.environ.get("CC") or "gcc")
                try:
                    lib = ctypes.CDLL(str(path))
                    _declare(lib)
                except (OSError, AttributeError) as exc:
                    raise NativeError(f"loading the native kernels {path} failed: {exc}") from exc
                _library, _library_file = lib, path
            except NativeError as exc:
                _failure = str(exc)
            except Exception as exc:  # any other cause: reported the same way, never raised
                _failure = f"building the native kernels failed: {type(exc).__name__}: {exc}"
    if _library is None:
        raise NativeError(f"native kernels unavailable: {_failure}")
    return _library


def available() -> bool:
    """Whether the compiled kernels can be used.

    The first call (or the first kernel call) builds and loads the library; its outcome is
    kept for the life of the process (a failed build is not retried).
    """
    try:
        _load()
    except NativeError:
        return False
    return True


def enabled() -> bool:
    """Whether :func:`accelerated` functions run the kernels: available, not switched off."""
    return os.environ.get(DISABLE_VARIABLE, "1") != "0" and available()


_Function = TypeVar("_Function", bound=Callable)


def accelerated(kernel: Callable) -> Callable[[_Function], _Function]:
    """Decorator: the numpy function runs as ``kernel`` (same arguments) when enabled.

    The decorated function keeps the numpy code as its attribute ``numpy``.
    """

    def decorate(reference: _Function) -> _Function:
        @wraps(reference)
        def dispatch(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202 - those of reference
            if enabled():
                return kernel(*args, **kwargs)
            return reference(*args, **kwargs)

        dispatch.numpy = reference  # type: ignore[attr-defined]
        return dispatch  # type: ignore[return-value]

    return decorate


def unavailable_reason() -> str | None:
    """Why the kernels are unavailable (after a failed build or load), else None."""
    available()
    return _failure


def library_path() -> Path | None:
    """Path of the loaded shared library (None if unavailable)."""
    return _library_file if available() else None
