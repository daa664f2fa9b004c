"""The stateful fuzz of the FMI 2.0 API against an AddressSanitizer + UndefinedBehaviorSanitizer
build of the FMU, loaded into Python (libasan preloaded, in a subprocess).

What is checked: 500 random call sequences (seed 0, up to 20 calls each; the properties of
``fuzz/fmi2_machine.py``) run to the end with no sanitizer report (any report aborts the
process: ``-fno-sanitize-recover=undefined``, ``abort_on_error=1``), and the heap use after
free that the sanitizers found (a freed FMU-state pointer passed back) stays fixed. Leak
detection is off in the Python process (the interpreter leaks at exit); the FMU's own
freeing is checked by valgrind (``tests/test_fmu_valgrind.py``, ``benchmarks/fuzz_fmu.py``).

Budget: about 40 s (the build and 500 sequences at ~15 sequences/s). The long campaign
(>= 10,000 sequences) is ``python benchmarks/fuzz_fmu.py --asan-sequences 10000``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # the fuzz/ package
from fuzz.fmi2lib import SANITIZER_FLAGS, build_library, sanitizer_env  # noqa: E402

STALE_STATE = """
import ctypes, sys
from ctypes import byref, c_void_p
from fuzz.fmi2lib import CS, GUID, FMI2Library
lib = FMI2Library(sys.argv[1])
c = lib.fmi2Instantiate(b"a", CS, GUID.encode(), None, ctypes.addressof(lib.callbacks()), 0, 0)
state = c_void_p()
assert lib.fmi2GetFMUstate(c, byref(state)) == 0
stale = c_void_p(state.value)
assert lib.fmi2FreeFMUstate(c, byref(state)) == 0
assert lib.fmi2SetFMUstate(c, stale) == 3  # refused, and not read: no use after free
assert lib.fmi2FreeFMUstate(c, byref(stale)) == 3  # no double free either
lib.fmi2FreeInstance(c)
print("ok")
"""


@pytest.fixture(scope="module")
def asan_library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("gcc") is None:
        pytest.skip("gcc not found")
    from brachiation_cosim.errors import FMUError

    try:
        return build_library(tmp_path_factory.mktemp("asan"), SANITIZER_FLAGS)
    except FMUError as exc:  # a gcc without the sanitizer runtimes
        pytest.skip(f"no sanitizer build: {str(exc)[-300:]}")


def _run(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env=sanitizer_env(),
    )


def _assert_no_report(result: subprocess.CompletedProcess) -> None:
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-6000:]
    assert "Sanitizer" not in result.stderr and "runtime error" not in result.stderr


def test_the_sanitizer_build_reports_a_planted_use_after_free(asan_library: Path) -> None:
    """The set-up can fail: reading freed memory in the loaded library is reported (so a
    silent campaign means no finding, not a sanitizer that is not there)."""
    planted = (
        "import ctypes; libc = ctypes.CDLL(None); libc.malloc.restype = ctypes.c_void_p;"
        "p = libc.malloc(64); libc.free(ctypes.c_void_p(p));"
        f"lib = ctypes.CDLL({str(asan_library)!r});"
        "lib.fmi2SetFMUstate.argtypes = [ctypes.c_void_p, ctypes.c_void_p];"
        "lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p];"
        "ctypes.memmove(ctypes.create_string_buffer(8), p, 8)"
    )
    result = _run(["-c", planted], timeout=60)
    assert result.returncode != 0 and "heap-use-after-free" in result.stderr, result.stderr[-2000:]


def test_regression_a_freed_fmu_state_is_not_used_after_free(asan_library: Path) -> None:
    result = _run(["-c", STALE_STATE, str(asan_library)], timeout=60)
    _assert_no_report(result)
    assert result.stdout.strip() == "ok"


def test_500_random_sequences_under_asan_and_ubsan_report_nothing(asan_library: Path) -> None:
    args = ["-m", "fuzz.fmi2_machine", str(asan_library), "--sequences", "500", "--seed", "0"]
    result = _run([*args, "--steps", "20"], timeout=600)
    _assert_no_report(result)
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["sequences"] == 500 and summary["calls"] > 4000, summary
