"""Benchmark of the plant FMU: co-simulation steps per second through fmpy, and one doStep in C.

1. Through fmpy's FMU2Slave at h = 10 ms with the FMU's default tolerance, the loop a
   controller runs each sample: set u, doStep, get the 8 outputs it measures (theta, omega,
   x_ee, y_ee). Median steps/s over repeats (aim: >= 20,000 on one core).
2. The same loop in C alone (fmu/drivers/timing.c compiled with the FMU sources at -O2): the
   cost of one doStep without any importer overhead, median over repeats.

Run: ``python benchmarks/bench_fmu.py [--repeats R] [--steps N] [--json FILE]``, or through
``brachiation-cosim bench fmu`` (which calls :func:`main`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OUTPUTS = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3", "x_ee", "y_ee")
STEP = 0.01  # communication step, s


def fmpy_steps_per_second(fmu_path: Path, repeats: int, steps: int) -> list[float]:
    """Steps/s of the set-u/doStep/get-outputs loop through fmpy, one value per repeat."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    out_vrs = [vr[n] for n in OUTPUTS]
    u_vr = [vr["u"]]
    with tempfile.TemporaryDirectory() as tmp:
        unzipdir = extract(str(fmu_path), tmp)
        rates = []
        for r in range(repeats):
            fmu = FMU2Slave(
                guid=md.guid,
                unzipDirectory=unzipdir,
                modelIdentifier="BrachiationRobot",
                instanceName=f"bench{r}",
            )
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            start = time.perf_counter()
            for k in range(steps):
                # a torque that changes sign every 0.5 s keeps the swing lively
                fmu.setReal(u_vr, [5.0 if (k // 50) % 2 else -5.0])
                fmu.doStep(k * STEP, STEP)
                fmu.getReal(out_vrs)
            rates.append(steps / (time.perf_counter() - start))
            fmu.terminate()
            fmu.freeInstance()
    return rates


def c_do_step_ns(repeats: int, steps: int) -> list[float]:
    """ns per doStep (set u, doStep, get outputs) in C alone, one value per repeat."""
    from brachiation_cosim.fmu import FMU_SOURCE_DIR, fmi_include_dir, source_files

    sources = [str(p) for n, p in source_files().items() if n.endswith(".c")]
    with tempfile.TemporaryDirectory() as tmp:
        binary = Path(tmp) / "timing"
        cmd = [
            "gcc", "-std=c99", "-O2", f"-I{fmi_include_dir()}", f"-I{FMU_SOURCE_DIR}",
            f"-I{FMU_SOURCE_DIR / 'generated'}", str(FMU_SOURCE_DIR / "drivers" / "timing.c"),
            *sources, "-lm", "-o", str(binary),
        ]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        result = subprocess.run(
            [str(binary), str(repeats), str(steps), str(STEP)],
            check=True,
            capture_output=True,
            text=True,
        )
    return [float(line) for line in result.stdout.split()]


def main(argv: list[str] | None = None) -> int:
    """Run both benchmarks and print medians (and min/max over repeats)."""
    parser = argparse.ArgumentParser(prog="bench_fmu", description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="repeats (default 7)")
    parser.add_argument("--steps", type=int, default=3000, help="steps per repeat (default 3000)")
    parser.add_argument("--fmu", type=Path, default=None, help="FMU (default: cached build)")
    parser.add_argument("--json", type=Path, default=None, help="also write results as JSON")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.steps < 1:
        parser.error("--repeats and --steps must be >= 1")

    from brachiation_cosim.fmu import default_fmu_path

    fmu_path = args.fmu or default_fmu_path()
    rates = fmpy_steps_per_second(fmu_path, args.repeats, args.steps)
    c_ns = c_do_step_ns(max(args.repeats, 11), args.steps)
    results = {
        "step_size_s": STEP,
        "steps_per_repeat": args.steps,
        "fmpy_cs_steps_per_s_median": statistics.median(rates),
        "fmpy_cs_steps_per_s_min": min(rates),
        "fmpy_cs_steps_per_s_max": max(rates),
        "c_do_step_us_median": statistics.median(c_ns) / 1000.0,
        "c_do_step_us_min": min(c_ns) / 1000.0,
        "c_do_step_us_max": max(c_ns) / 1000.0,
        "fmu": str(fmu_path),
    }
    print(f"BrachiationRobot FMU, CS, h = {STEP * 1000:g} ms, default tolerance")
    print(
        f"  through fmpy (set u, doStep, get 8 outputs): median "
        f"{results['fmpy_cs_steps_per_s_median']:,.0f} steps/s "
        f"(min {min(rates):,.0f}, max {max(rates):,.0f}; {args.repeats} x {args.steps} steps)"
    )
    print(
        f"  C alone (one doStep incl. set/get):          median "
        f"{results['c_do_step_us_median']:.2f} us "
        f"(min {results['c_do_step_us_min']:.2f}, max {results['c_do_step_us_max']:.2f})"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
