"""The long fuzzing campaigns of the FMU's FMI 2.0 API, and their speed (docs/fuzzing.md).

Usage::

    python benchmarks/fuzz_fmu.py                          # speed only: 3 repeats x 300 sequences
    python benchmarks/fuzz_fmu.py --asan-sequences 10000 --valgrind-sequences 100

1. Speed: the stateful fuzz (``fuzz/fmi2_machine.py``) against the normal build and against
   the AddressSanitizer + UndefinedBehaviorSanitizer build, the same sequences (seed r in
   repeat r), each in a fresh subprocess; sequences per second (wall clock, and per CPU
   second of the process, which other loads of a shared machine disturb less) as medians
   over the repeats, and the ASan overhead as the ratio of the medians.
2. ``--asan-sequences N``: a campaign of at least N sequences under ASan+UBSan, in chunks of
   ``--chunk`` sequences with seeds 1000, 1001, ... (a report aborts the chunk: the campaign
   fails and names the seed, which reproduces it).
3. ``--valgrind-sequences N``: N sequences under valgrind memcheck (a ``-g`` build; Python
   runs with ``PYTHONMALLOC=malloc``). The interpreter itself has valgrind findings, so an
   error or definite leak counts when one of its stack frames is in the FMU's code
   (:func:`fmu_records`; ``--check-valgrind-filter`` shows it catches a planted double free).

Prints one JSON object (and writes it to ``--out`` if given); exit status 1 on any finding.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from fuzz.fmi2lib import SANITIZER_FLAGS, build_library, sanitizer_env  # noqa: E402


def campaign(
    library: Path,
    sequences: int,
    seed: int,
    steps: int,
    env: dict | None = None,
    prefix: tuple[str, ...] = (),
    timeout: float = 7200,
) -> dict:
    """One ``python -m fuzz.fmi2_machine`` run in a subprocess; its summary (+ ok, stderr)."""
    cmd = [
        *prefix,
        sys.executable,
        "-m",
        "fuzz.fmi2_machine",
        str(library),
        "--sequences",
        str(sequences),
        "--seed",
        str(seed),
        "--steps",
        str(steps),
    ]
    start = time.perf_counter()
    result = subprocess.run(
        cmd, capture_output=True, text=True, cwd=REPO, env=env, timeout=timeout, check=False
    )
    lines = result.stdout.strip().splitlines()
    summary = json.loads(lines[-1]) if result.returncode == 0 and lines else {}
    summary.update(
        ok=result.returncode == 0,
        returncode=result.returncode,
        seed=seed,
        wall_s=time.perf_counter() - start,
    )
    if result.returncode != 0:
        summary["output"] = result.stdout[-3000:] + result.stderr[-6000:]
    summary["stderr"] = result.stderr
    return summary


def speed(normal: Path, asan: Path, repeats: int, sequences: int, steps: int) -> dict:
    """Sequences per second, normal vs ASan build: medians over ``repeats`` seeds."""
    rates: dict[str, list[float]] = {"normal": [], "asan": []}
    cpu_rates: dict[str, list[float]] = {"normal": [], "asan": []}
    for seed in range(repeats):
        for name, library, env in (("normal", normal, None), ("asan", asan, sanitizer_env())):
            run = campaign(library, sequences, seed, steps, env)
            if not run["ok"]:
                raise SystemExit(f"{name} build, seed {seed}: {run['output']}")
            rates[name].append(run["sequences_per_s"])
            cpu_rates[name].append(run["sequences_per_cpu_s"])
    normal_median = statistics.median(rates["normal"])
    asan_median = statistics.median(rates["asan"])
    return {
        "repeats": repeats,
        "sequences": sequences,
        "steps": steps,
        "normal_sequences_per_s": rates["normal"],
        "asan_sequences_per_s": rates["asan"],
        "normal_median": normal_median,
        "asan_median": asan_median,
        "asan_overhead": normal_median / asan_median,
        # per CPU second of the fuzzing process: less disturbed by other loads of the machine
        "normal_sequences_per_cpu_s": cpu_rates["normal"],
        "asan_sequences_per_cpu_s": cpu_rates["asan"],
        "normal_cpu_median": statistics.median(cpu_rates["normal"]),
        "asan_cpu_median": statistics.median(cpu_rates["asan"]),
        "asan_cpu_overhead": statistics.median(cpu_rates["normal"])
        / statistics.median(cpu_rates["asan"]),
    }


def asan_campaign(asan: Path, total: int, chunk: int, steps: int) -> dict:
    """At least ``total`` sequences under ASan+UBSan, ``chunk`` per subprocess."""
    done = calls = 0
    seconds = 0.0
    seed = 1000
    while done < total:
        run = campaign(asan, chunk, seed, steps, sanitizer_env())
        if not run["ok"]:
            return {"sequences": done, "failed_seed": seed, "ok": False, "output": run["output"]}
        done, calls, seconds = (
            done + run["sequences"],
            calls + run["calls"],
            (seconds + run["seconds"]),
        )
        print(f"asan: {done} sequences, {calls} calls, {seconds:.0f} s", file=sys.stderr)
        seed += 1
    return {
        "sequences": done,
        "calls": calls,
        "seconds": seconds,
        "seeds": [1000, seed - 1],
        "steps": steps,
        "ok": True,
        "reports": 0,
    }


#: A stack frame in the FMU: its sources (the -g build) or its library (without line info).
_FMU_FRAME = (
    r"\((?:fmi2_glue|model|integrator|robot_equations|model_variables)\.c:\d+\)|in \S*{library}"
)


def fmu_records(valgrind_output: str, library_name: str) -> list[str]:
    """The error and leak records of memcheck's output with a frame in the FMU."""
    frame = re.compile(_FMU_FRAME.format(library=re.escape(library_name)))
    records = re.split(r"\n==\d+== \n", valgrind_output)
    return [r for r in records if frame.search(r) and "Command:" not in r]


def valgrind_campaign(debug: Path, sequences: int, steps: int) -> dict:
    """``sequences`` sequences under memcheck; findings with a frame in the FMU count."""
    prefix = (
        "valgrind",
        "--error-exitcode=0",
        "--leak-check=full",
        "--show-leak-kinds=definite",
        "--num-callers=80",
    )
    env = {**sanitizer_env(), "PYTHONMALLOC": "malloc"}
    for key in ("LD_PRELOAD", "ASAN_OPTIONS", "UBSAN_OPTIONS"):
        env.pop(key, None)
    run = campaign(debug, sequences, 2000, steps, env, prefix)
    ours = fmu_records(run["stderr"], debug.name)
    return {
        "sequences": run.get("sequences", 0),
        "calls": run.get("calls", 0),
        "seconds": run["wall_s"],
        "steps": steps,
        "ok": run["ok"] and not ours,
        "fmu_reports": len(ours),
        "first_report": ours[0][:3000] if ours else None,
    }


PLANTED_DOUBLE_FREE = """
import ctypes, sys
from fuzz.fmi2lib import CS, GUID, FMI2Library
lib = FMI2Library(sys.argv[1])
c = lib.fmi2Instantiate(b"a", CS, GUID.encode(), None, ctypes.addressof(lib.callbacks()), 0, 0)
lib.fmi2FreeInstance(c)
lib.fmi2FreeInstance(c)  # the importer's bug, but memcheck's report has the FMU's frames
"""


def check_valgrind_filter() -> int:
    """The valgrind campaign can fail: a planted double free in the FMU is one record."""
    build = Path(tempfile.mkdtemp(prefix="brachiation-fuzz-"))
    try:
        debug = build_library(build / "debug", ("-g",))
        result = subprocess.run(
            ["valgrind", "--num-callers=80", sys.executable, "-c", PLANTED_DOUBLE_FREE, str(debug)],
            capture_output=True,
            text=True,
            cwd=REPO,
            check=False,
            env={**sanitizer_env(), "PYTHONMALLOC": "malloc", "LD_PRELOAD": ""},
        )
    finally:
        shutil.rmtree(build, ignore_errors=True)
    found = [r for r in fmu_records(result.stderr, debug.name) if "Invalid free" in r]
    print(f"planted double free: {len(found)} FMU record(s)")
    return 0 if found else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sequences", type=int, default=300, help="per speed run")
    parser.add_argument("--steps", type=int, default=30, help="calls per sequence (max)")
    parser.add_argument("--asan-sequences", type=int, default=0)
    parser.add_argument("--chunk", type=int, default=1000)
    parser.add_argument("--valgrind-sequences", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="write the JSON here too")
    parser.add_argument(
        "--check-valgrind-filter",
        action="store_true",
        help="only check that a planted double free in the FMU is counted",
    )
    args = parser.parse_args(argv)
    if args.check_valgrind_filter:
        return check_valgrind_filter()

    build = Path(tempfile.mkdtemp(prefix="brachiation-fuzz-"))
    try:
        normal = build_library(build / "normal")
        asan = build_library(build / "asan", SANITIZER_FLAGS)
        report: dict = {"speed": speed(normal, asan, args.repeats, args.sequences, args.steps)}
        if args.asan_sequences:
            report["asan_campaign"] = asan_campaign(
                asan, args.asan_sequences, args.chunk, args.steps
            )
        if args.valgrind_sequences:
            if shutil.which("valgrind") is None:
                report["valgrind_campaign"] = {"skipped": "valgrind not installed"}
            else:
                debug = build_library(build / "debug", ("-g",))
                report["valgrind_campaign"] = valgrind_campaign(
                    debug, args.valgrind_sequences, args.steps
                )
    finally:
        shutil.rmtree(build, ignore_errors=True)
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    failed = [k for k, v in report.items() if isinstance(v, dict) and v.get("ok") is False]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
