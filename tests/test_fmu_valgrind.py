"""Memory: 1000 instantiate/initialize/step/free cycles and every bad-input case under
valgrind memcheck report no leak and no invalid access; the same for the life cycles of the
FMI 3.0 build (CS with the grasp inside the step and in Event Mode, ME, FMU states).

The drivers (fmu/drivers/memcheck.c, memcheck3.c for FMI 3.0) are compiled together with the
FMU sources, so valgrind sees the FMU's code with debug information; they also fail by
themselves if a bad input is accepted or a good call is rejected.
"""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest

from brachiation_cosim.fmu import FMU_SOURCE_DIR, fmi_include_dir, source_files


def _compile_driver(
    tmp_path, name: str, optimisation: str, extra: tuple[str, ...] = (), fmi_version: int = 2
):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not found")
    sources = source_files(fmi_version=fmi_version)
    binary = tmp_path / name
    cmd = [
        "gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-g", optimisation, *extra,
        f"-I{fmi_include_dir()}", f"-I{FMU_SOURCE_DIR}", f"-I{FMU_SOURCE_DIR / 'generated'}",
        str(FMU_SOURCE_DIR / "drivers" / f"{name}.c"),
        *(str(p) for n, p in sources.items() if n.endswith(".c")),
        "-lm", "-o", str(binary),
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if result.returncode != 0 and extra and "sanitize" in result.stderr:
        pytest.skip(f"this gcc cannot build with {' '.join(extra)}: {result.stderr[-300:]}")
    assert result.returncode == 0, result.stderr
    return binary


#: The drivers: FMI 2.0 (fmu/drivers/memcheck.c) and FMI 3.0 (memcheck3.c).
DRIVERS = [("memcheck", 2), ("memcheck3", 3)]


def _valgrind(binary, cycles: int):
    cmd = [
        "valgrind", "--error-exitcode=99", "--leak-check=full", "--show-leak-kinds=all",
        "--errors-for-leak-kinds=all", "--track-origins=yes", str(binary), str(cycles),
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize(("driver", "fmi_version"), DRIVERS)
def test_memcheck_driver_passes_without_valgrind(tmp_path, driver, fmi_version):
    binary = _compile_driver(tmp_path, driver, "-O1", fmi_version=fmi_version)
    result = subprocess.run([str(binary), "50"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "50 cycles" in result.stdout and "0 failures" in result.stdout


@pytest.mark.parametrize(("driver", "fmi_version"), DRIVERS)
def test_valgrind_reports_no_leak_and_no_invalid_access(tmp_path, driver, fmi_version):
    if shutil.which("valgrind") is None:
        pytest.skip("valgrind not installed (apt-get install valgrind)")
    binary = _compile_driver(tmp_path, driver, "-O1", fmi_version=fmi_version)
    result = _valgrind(binary, 1000)
    assert result.returncode == 0, result.stderr[-4000:]
    assert "ERROR SUMMARY: 0 errors" in result.stderr
    assert "All heap blocks were freed -- no leaks are possible" in result.stderr
    assert "1000 cycles" in result.stdout and "0 failures" in result.stdout


@pytest.mark.parametrize(("driver", "fmi_version"), DRIVERS)
def test_address_and_undefined_behaviour_sanitizers_report_nothing(tmp_path, driver, fmi_version):
    """The same driver built with AddressSanitizer and UndefinedBehaviorSanitizer (which
    valgrind does not cover: e.g. a member access through a NULL instance pointer, signed
    overflow, misaligned loads); any finding aborts with a non-zero exit."""
    flags = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all",
             "-fno-omit-frame-pointer")
    binary = _compile_driver(tmp_path, driver, "-O1", flags, fmi_version)
    env = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0", "UBSAN_OPTIONS": "print_stacktrace=1"}
    result = subprocess.run([str(binary), "100"], capture_output=True, text=True, timeout=120,
                            env={**os.environ, **env})
    assert result.returncode == 0, result.stderr[-4000:]
    assert "runtime error" not in result.stderr and "Sanitizer" not in result.stderr
    assert "0 failures" in result.stdout
