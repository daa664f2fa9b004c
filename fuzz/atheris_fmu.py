"""Coverage-guided fuzzing (atheris / libFuzzer) of the FMU's parsers of outside data.

Targets, chosen by the first byte of an input:

0. ``fmi2DeSerializeFMUstate`` of the raw bytes;
1. the same with a valid header (magic, payload size, FNV-1a checksum) put in front of the
   bytes, so the fuzzer reaches the content checks (``model_check_data``) behind the
   checksum; an accepted state is then set, every Real read and one step taken;
2. ``fmi2Instantiate`` with the bytes split into instance name, GUID and resource location;
3. ``fmi2SetDebugLogging`` categories and ``fmi2SetString`` from the bytes.

A violated property raises (atheris reports it as a crash and writes the input): a status
that is no fmi2Status, an fmi2Error without a logged message naming the function, an
accepted invalid input, a non-finite output after a successful call.

Coverage of the C code: gcc has no libFuzzer instrumentation, so the library is built with
``-fsanitize-coverage=trace-pc`` and a small callback (``trace_pc.c`` below) that counts the
calling PCs into an 8-bit counter array, registered with libFuzzer's
``__sanitizer_cov_8bit_counters_init``: the fuzzer is guided by the C code's coverage. The
line coverage is measured separately by replaying the corpus against a ``--coverage`` build
(:func:`line_coverage`).

Usage::

    python -m fuzz.atheris_fmu --seconds 60 --corpus /tmp/corpus fuzz/corpus/deserialize
    python -m fuzz.atheris_fmu --coverage fuzz/corpus/deserialize   # gcov line coverage
    python -m fuzz.atheris_fmu --make-seeds fuzz/corpus/deserialize  # rewrite the seeds
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from ctypes import byref, c_double, c_size_t, c_void_p
from pathlib import Path

from brachiation_cosim.fmu import FMU_SOURCE_DIR, fmi_include_dir, source_files

from .fmi2lib import CS, FMI2_ERROR, FMI2_OK, GUID, ME, FMI2Library, real_array, vr_array

TRACE_PC_C = r"""
#include <stdint.h>
#define FUZZ_COUNTERS (1 << 16)
unsigned char fuzz_counters[FUZZ_COUNTERS];
uintptr_t fuzz_pcs[2 * FUZZ_COUNTERS];
unsigned char *fuzz_counters_begin(void) { return fuzz_counters; }
uintptr_t *fuzz_pcs_begin(void) {
    int i;
    for (i = 0; i < FUZZ_COUNTERS; i++) fuzz_pcs[2 * i] = (uintptr_t)i + 1;
    return fuzz_pcs;
}
/* gcc -fsanitize-coverage=trace-pc calls this at every basic block of the FMU's code */
void __sanitizer_cov_trace_pc(void) {
    uintptr_t pc = (uintptr_t)__builtin_return_address(0);
    unsigned char *counter = &fuzz_counters[(pc ^ (pc >> 12)) & (FUZZ_COUNTERS - 1)];
    if (*counter < 255) (*counter)++;
}
"""

MAGIC = b"BRACHST2"
#: The functions that read outside data (their line coverage is the campaign's measure).
PARSERS = (
    "fmi2DeSerializeFMUstate",
    "checksum",
    "model_check_data",
    "model_check_real",
    "fmi2Instantiate",
    "fmi2SetDebugLogging",
    "fmi2SetString",
    "fmi2SetFMUstate",
)
REAL_COUNT = 31


def build(out_dir: Path, flags: tuple[str, ...], with_trace_pc: bool) -> Path:
    """The FMU's sources (the list of ``brachiation_cosim.fmu``) as a shared library."""
    out_dir.mkdir(parents=True, exist_ok=True)
    sources = [str(p) for n, p in source_files().items() if n.endswith(".c")]
    extra: list[str] = []
    if with_trace_pc:  # the callback itself must not be instrumented: compile it apart
        shim = out_dir / "trace_pc.c"
        shim.write_text(TRACE_PC_C)
        obj = out_dir / "trace_pc.o"
        subprocess.run(["gcc", "-O2", "-fPIC", "-c", str(shim), "-o", str(obj)], check=True)
        extra = [str(obj)]
    target = out_dir / "BrachiationRobot.so"
    cmd = [
        "gcc",
        "-std=c99",
        "-O1",
        "-g",
        "-fPIC",
        "-shared",
        *flags,
        f"-I{fmi_include_dir()}",
        f"-I{FMU_SOURCE_DIR}",
        f"-I{FMU_SOURCE_DIR / 'generated'}",
        *sources,
        *extra,
        "-o",
        str(target),
        "-lm",
    ]
    subprocess.run(cmd, check=True, cwd=out_dir)
    return target


def fnv1a(data: bytes) -> int:
    """The serialized state's checksum."""
    h = 2166136261
    for b in data:
        h = ((h ^ b) * 16777619) & 0xFFFFFFFF
    return h


def with_header(payload: bytes) -> bytes:
    """A serialized state with a valid header (magic, size, checksum) in front of ``payload``."""
    return (
        MAGIC
        + len(payload).to_bytes(4, sys.byteorder)
        + fnv1a(payload).to_bytes(4, sys.byteorder)
        + payload
    )


class Harness:
    """One library, one ME and one CS instance, initialized (event mode / step complete)."""

    def __init__(self, library: str | os.PathLike[str]) -> None:
        self.lib = FMI2Library(library)
        self.cs = self._instance(CS, b"cs")
        self.me = self._instance(ME, b"me")
        self.executions = 0

    def _instance(self, kind: int, name: bytes) -> int:
        handle = self.lib.fmi2Instantiate(
            name, kind, GUID.encode(), None, ctypes.addressof(self.lib.callbacks()), 0, 0
        )
        assert handle
        assert self.lib.fmi2SetupExperiment(handle, 0, 0.0, 0.0, 0, 0.0) == FMI2_OK
        assert self.lib.fmi2EnterInitializationMode(handle) == FMI2_OK
        assert self.lib.fmi2ExitInitializationMode(handle) == FMI2_OK
        return handle

    def _check(self, status: int, function: str, start: int) -> None:
        assert status in (0, 1, 2, 3, 4), f"{function}: invalid status {status}"
        if status >= FMI2_ERROR:
            messages = [m for _, s, _, m in self.lib.log[start:] if s >= 3]
            assert messages and messages[-1].startswith(function), (function, messages)

    def payload_size(self) -> int:
        state, size = c_void_p(), c_size_t()
        self.lib.fmi2GetFMUstate(self.cs, byref(state))
        self.lib.fmi2SerializedFMUstateSize(self.cs, state, byref(size))
        self.lib.fmi2FreeFMUstate(self.cs, byref(state))
        return size.value - 16

    def deserialize(self, blob: bytes, instance: int) -> None:
        lib, start = self.lib, len(self.lib.log)
        state = c_void_p()
        buffer = ctypes.create_string_buffer(blob, max(1, len(blob)))
        status = lib.fmi2DeSerializeFMUstate(instance, buffer, len(blob), byref(state))
        self._check(status, "fmi2DeSerializeFMUstate", start)
        if status != FMI2_OK:
            return
        status = lib.fmi2SetFMUstate(instance, state)
        self._check(status, "fmi2SetFMUstate", start)
        lib.fmi2FreeFMUstate(instance, byref(state))
        if status != FMI2_OK:
            return
        # an accepted state is one an FMU could have produced: readable, finite, steppable
        values = real_array([0.0])
        for vr in range(REAL_COUNT):
            start = len(lib.log)
            status = lib.fmi2GetReal(instance, vr_array([vr]), 1, values)
            self._check(status, "fmi2GetReal", start)
            if status == FMI2_OK:
                assert math.isfinite(values[0]), (vr, values[0])
        start = len(lib.log)
        if instance == self.cs:
            now = c_double()
            assert lib.fmi2GetRealStatus(instance, 2, byref(now)) == FMI2_OK
            self._check(lib.fmi2DoStep(instance, now.value, 0.01, 0), "fmi2DoStep", start)
        else:
            derivatives = real_array([0.0] * 6)
            status = lib.fmi2GetDerivatives(instance, derivatives, 6)
            self._check(status, "fmi2GetDerivatives", start)
            if status == FMI2_OK:
                assert all(math.isfinite(v) for v in derivatives)

    def instantiate(self, data: bytes) -> None:
        parts = data.split(b"\0") + [b"", b"", b""]
        name, guid, resource = parts[0], parts[1], parts[2]
        if len(parts) > 4 and parts[3][:1] == b"G":
            guid = GUID.encode()
        lib, start = self.lib, len(self.lib.log)
        handle = lib.fmi2Instantiate(
            name,
            CS if len(data) % 2 else ME,
            guid,
            resource,
            ctypes.addressof(lib.callbacks()),
            0,
            1,
        )
        valid = bool(name) and guid == GUID.encode()
        assert bool(handle) == valid, (name, guid, resource)
        if handle:
            lib.fmi2FreeInstance(handle)
        else:
            assert any(m.startswith("fmi2Instantiate") for _, s, _, m in lib.log[start:] if s >= 3)

    def strings(self, data: bytes) -> None:
        lib, start = self.lib, len(self.lib.log)
        words = [w for w in data.split(b"\0")][:16]
        array = (ctypes.c_char_p * len(words))(*words)
        status = lib.fmi2SetDebugLogging(self.cs, len(data) % 2, len(words), array)
        self._check(status, "fmi2SetDebugLogging", start)
        known = {b"logEvents", b"logStatusWarning", b"logStatusError"}
        assert (status == FMI2_OK) == all(w in known for w in words), words
        lib.fmi2SetDebugLogging(self.cs, 0, 0, None)
        start = len(lib.log)
        status = lib.fmi2SetString(self.cs, vr_array([len(data)]), 1, array)
        self._check(status, "fmi2SetString", start)
        assert status == FMI2_ERROR  # the model has no String variables

    def one_input(self, data: bytes) -> None:
        """libFuzzer's entry point."""
        self.executions += 1
        if len(self.lib.log) > 10_000:
            self.lib.log.clear()
        if not data:
            return
        target, body = data[0] % 4, data[1:]
        instance = self.cs if data[0] & 4 else self.me
        if target == 0:
            self.deserialize(body, instance)
        elif target == 1:
            self.deserialize(with_header(body), instance)
        elif target == 2:
            self.instantiate(body)
        else:
            self.strings(body)


def make_seeds(directory: Path, library: str) -> list[Path]:
    """A small seed corpus: genuine serialized states (ME and CS, initial and after steps),
    their payloads (for target 1), and a few strings."""
    h = Harness(library)
    lib = h.lib
    seeds: dict[str, bytes] = {}
    for name, instance in (("cs", h.cs), ("me", h.me)):
        if instance == h.cs:
            for k in range(30):
                lib.fmi2DoStep(instance, k * 0.01, 0.01, 0)
        state, size = c_void_p(), c_size_t()
        lib.fmi2GetFMUstate(instance, byref(state))
        lib.fmi2SerializedFMUstateSize(instance, state, byref(size))
        blob = ctypes.create_string_buffer(size.value)
        lib.fmi2SerializeFMUstate(instance, state, blob, size.value)
        lib.fmi2FreeFMUstate(instance, byref(state))
        flag = 4 if name == "cs" else 0
        seeds[f"state-{name}"] = bytes([0 | flag]) + blob.raw
        seeds[f"payload-{name}"] = bytes([1 | flag]) + blob.raw[16:]
    seeds["instantiate"] = bytes([2]) + b"name\0" + GUID.encode() + b"\0file:///tmp/\0G"
    seeds["categories"] = bytes([3]) + b"logEvents\0logStatusWarning"
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in seeds.items():
        path = directory / name
        path.write_bytes(data)
        paths.append(path)
    return paths


def line_coverage(corpus: list[Path], work: Path) -> dict:
    """Replay every input in ``corpus`` against a gcov build; line coverage per C file."""
    library = build(work / "gcov", ("--coverage", "-O0"), with_trace_pc=False)
    script = (
        "import sys; from pathlib import Path; from fuzz.atheris_fmu import Harness\n"
        "h = Harness(sys.argv[1])\n"
        "for p in sys.argv[2:]:\n"
        "    for f in ([Path(p)] if Path(p).is_file() else sorted(Path(p).iterdir())):\n"
        "        h.one_input(f.read_bytes())\n"
    )
    repo = Path(__file__).resolve().parent.parent
    subprocess.run(
        [sys.executable, "-c", script, str(library), *map(str, corpus)], check=True, cwd=repo
    )
    result: dict = {}
    gcda = sorted((work / "gcov").glob("*.gcda"))
    out = subprocess.run(
        ["gcov", "-n", "-f", *map(str, gcda)],
        capture_output=True,
        text=True,
        cwd=work / "gcov",
        check=True,
    ).stdout
    for name, percent, lines in re.findall(
        r"File '([^']+)'\nLines executed:([\d.]+)% of (\d+)", out
    ):
        result[Path(name).name] = {"lines": int(lines), "executed_percent": float(percent)}
    functions = {
        name: (float(percent), int(lines))
        for name, percent, lines in re.findall(
            r"Function '([^']+)'\nLines executed:([\d.]+)% of (\d+)", out
        )
    }
    # (model.c's external names carry the model identifier: BrachiationRobot_model_...)
    result["parsers"] = {
        parser: {"lines": lines, "executed_percent": percent}
        for name, (percent, lines) in sorted(functions.items())
        for parser in PARSERS
        if name in (parser, f"BrachiationRobot_{parser}")
    }
    return result


def _register_counters(library: ctypes.CDLL) -> bool:
    """Hand the trace-pc counters to the libFuzzer inside atheris. atheris loads that core
    library only in ``Fuzz()``: load it first (the same handle then), register, then fuzz."""
    import atheris

    cores = sorted(Path(atheris.__file__).parent.glob("core_with_libfuzzer*.so"))
    if not cores:
        return False
    core = ctypes.CDLL(str(cores[0]))
    library.fuzz_counters_begin.restype = c_void_p
    library.fuzz_pcs_begin.restype = c_void_p
    begin, pcs = library.fuzz_counters_begin(), library.fuzz_pcs_begin()
    n = 1 << 16
    core.__sanitizer_cov_8bit_counters_init(c_void_p(begin), c_void_p(begin + n))
    core.__sanitizer_cov_pcs_init(c_void_p(pcs), c_void_p(pcs + 2 * n * 8))
    return True


def fuzz(seconds: int, corpus: list[str], runs: int = -1, seed: int = 1) -> None:
    """Run atheris for ``seconds`` (or ``runs`` inputs) on a trace-pc build; libFuzzer prints
    its statistics (executions, coverage) on stderr. New inputs go into the first corpus
    directory."""
    import atheris

    work = Path(tempfile.mkdtemp(prefix="brachiation-atheris-"))
    library = build(work, ("-fsanitize-coverage=trace-pc",), with_trace_pc=True)
    harness = Harness(library)
    args = [
        sys.argv[0],
        f"-max_total_time={seconds}",
        f"-seed={seed}",
        "-max_len=4096",
        "-print_final_stats=1",
        f"-runs={runs}",
        *corpus,
    ]
    atheris.Setup(args, harness.one_input)
    registered = _register_counters(harness.lib.dll)
    print(f"C coverage feedback: {'on' if registered else 'off'}", file=sys.stderr)
    atheris.Fuzz()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("corpus", nargs="*", help="corpus directories or files")
    parser.add_argument("--seconds", type=int, default=60)
    parser.add_argument("--runs", type=int, default=-1)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--coverage",
        action="store_true",
        help="replay the corpus against a gcov build, print line coverage",
    )
    parser.add_argument("--make-seeds", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.make_seeds:
        work = Path(tempfile.mkdtemp(prefix="brachiation-seeds-"))
        for path in make_seeds(args.make_seeds, str(build(work, (), False))):
            print(path)
        shutil.rmtree(work, ignore_errors=True)
        return 0
    if args.coverage:
        work = Path(tempfile.mkdtemp(prefix="brachiation-gcov-"))
        print(json.dumps(line_coverage([Path(c) for c in args.corpus], work), indent=2))
        shutil.rmtree(work, ignore_errors=True)
        return 0
    fuzz(args.seconds, args.corpus, args.runs, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
