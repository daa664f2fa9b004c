"""Simulate a model of the ``Brachiation`` package with the pure-Python Modelica tool.

The tool is the ``modelica`` package of PyPI (pinned in ``tool-requirements.txt`` beside this
file; it needs Python >= 3.12, so it lives in an interpreter of its own). This script uses
nothing else (no ``brachiation_cosim``), so run it with that interpreter::

    python3.12 -m venv /tmp/modelica-venv
    /tmp/modelica-venv/bin/python -m pip install -r modelica/tool-requirements.txt
    /tmp/modelica-venv/bin/python modelica/simulate.py Brachiation.Examples.Grasp -o grasp.json

It writes the model's variables on the output grid (JSON, or CSV for an ``.csv`` name), the
events, and the settings it ran with. Stop time, tolerance and interval default to the model's
``experiment`` annotation; the method is SciPy's (``DOP853``, explicit 8th order, by default:
the robot is not stiff). Two things a full Modelica tool does are done here because this
tool does not:

* loading a directory package: ``package.mo``, then each class of ``package.order`` from its
  own file, nested in the package (the ``within`` clause of each file is checked);
* an initial equation that gives a discrete variable its value (``armed = y_ee + ... < 0``):
  the tool solves only explicit initial equations of states, so the right-hand side is
  evaluated here at the start point (the states at their fixed start values, everything else
  computed from them by the model) and becomes the variable's fixed start value. That is
  Modelica's initialization for such an equation; it is refused if the value depends on the
  variable's own start (the right-hand side is evaluated with every guess of it).

Top-level inputs get no value from this tool: simulate a model that binds them, as the models
of ``Brachiation.Examples`` do.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from modelica import __version__ as TOOL_VERSION
from modelica.ir import nodes as ir
from modelica.ir.evaluate import evaluate
from modelica.lang import parse
from modelica.sim import build, causalize, flatten, simulate

PACKAGE_DIR = Path(__file__).resolve().parent / "Brachiation"


def load_package(directory: Path) -> ir.Class:
    """The directory package ``directory`` as one class, its members nested in order.

    Parameters
    ----------
    directory : Path
        A package directory: ``package.mo`` and, listed in ``package.order``, a file
        ``NAME.mo`` or a sub-package directory ``NAME/`` for each member.

    Returns
    -------
    modelica.ir.nodes.Class
        The package with its members.
    """
    (package,) = parse((directory / "package.mo").read_text(encoding="utf-8")).classes
    members = []
    for name in (directory / "package.order").read_text(encoding="utf-8").split():
        if (directory / name).is_dir():
            members.append(load_package(directory / name))
            continue
        path = directory / f"{name}.mo"
        text = path.read_text(encoding="utf-8")
        within = text.lstrip().split(";", 1)[0].split()
        if within != ["within", package.name]:
            raise ValueError(f"{path} does not start with 'within {package.name};'")
        members.extend(parse(text).classes)
    return dataclasses.replace(package, classes=(*package.classes, *members))


def _literal(value: object) -> ir.Expr:
    if isinstance(value, bool):
        return ir.BoolLiteral(value)
    if isinstance(value, int):
        return ir.IntLiteral(value)
    return ir.RealLiteral(float(value))


def _start_point(flat) -> dict[str, object]:
    """Every variable of ``flat`` at the start time, as the tool's kernel computes it."""
    kernel = build(causalize(flat))
    p, y, w = kernel.start(0.0)
    out = np.empty(kernel.observed)
    kernel.observe(0.0, y, p, w, out)
    return {"time": 0.0, **dict(zip(kernel.code.observed, out.tolist(), strict=True))}


def initialize_discrete(flat):
    """``flat`` with its discrete initial equations solved into fixed start values.

    Parameters
    ----------
    flat : modelica.ir.flat.FlatModel
        The flattened model.

    Returns
    -------
    flat : modelica.ir.flat.FlatModel
        The model without those initial equations, the values as start values.
    values : dict
        The value each such variable starts with, by name.
    """
    states = set(flat.states)
    discrete = [
        eq
        for eq in flat.initial_equations
        if isinstance(eq.lhs, ir.Ref)
        and eq.lhs.name not in states
        and flat[eq.lhs.name].variability == "discrete"
    ]
    rest = tuple(eq for eq in flat.initial_equations if eq not in discrete)
    values: dict[str, object] = {}
    for eq in discrete:
        name = eq.lhs.name
        guesses = (False, True) if flat[name].base_type == "Boolean" else (0.0, 1.0)
        results = set()
        for guess in guesses:
            variables = tuple(
                dataclasses.replace(v, start=_literal(guess)) if v.name == name else v
                for v in flat.variables
            )
            model = dataclasses.replace(flat, variables=variables, initial_equations=rest)
            results.add(evaluate(eq.rhs, _start_point(model)))
        if len(results) != 1:
            raise ValueError(f"the initial value of {name} depends on its own start value")
        values[name] = results.pop()
    variables = tuple(
        dataclasses.replace(v, start=_literal(values[v.name]), fixed=True)
        if v.name in values
        else v
        for v in flat.variables
    )
    return dataclasses.replace(flat, variables=variables, initial_equations=rest), values


def experiment(package: ir.Class, model: str) -> dict[str, float]:
    """The ``experiment`` annotation of ``model`` (``StopTime``, ``Tolerance``, ``Interval``)."""
    found = package
    for part in model.split(".")[1:]:
        found = next((c for c in found.classes if c.name == part), None)
        if found is None:
            raise ValueError(f"{package.name} has no class {model}")
    entries = found.annotation.entries.get("experiment")
    if entries is None:
        return {}
    settings = {}
    for key, modification in entries.entries.items():
        value = modification.value
        if isinstance(value, ir.Unary) and value.op == "-":
            settings[key] = -float(value.operand.value)
        elif isinstance(value, (ir.RealLiteral, ir.IntLiteral)):
            settings[key] = float(value.value)
    return settings


def run(
    model: str,
    *,
    package_dir: Path = PACKAGE_DIR,
    stop: float | None = None,
    tolerance: float | None = None,
    interval: float | None = None,
    method: str = "DOP853",
) -> dict:
    """Simulate ``model`` and return the result as plain data.

    Parameters
    ----------
    model : str
        Full name, e.g. ``Brachiation.Examples.Grasp``.
    package_dir : Path
        The package directory.
    stop, tolerance, interval : float, optional
        Stop time (s), relative and absolute tolerance, output interval (s); default: the
        model's experiment annotation.
    method : str
        SciPy's ``solve_ivp`` method.

    Returns
    -------
    dict
        ``tool``, ``model``, ``settings``, ``initial`` (the discrete start values solved
        here), ``time`` (the output grid), ``variables`` (name -> values on the grid: at an
        event instant the value just before it, as an FMU reports it at a communication
        point), ``after`` (the same just after an event at a grid time) and ``events``
        (time and cause of each).
    """
    package = load_package(package_dir)
    if model.split(".")[0] != package.name:
        raise ValueError(f"{model} is not in the package {package.name}")
    annotation = experiment(package, model)
    stop = stop if stop is not None else annotation.get("StopTime", 1.0)
    tolerance = tolerance if tolerance is not None else annotation.get("Tolerance", 1e-6)
    interval = interval if interval is not None else annotation.get("Interval", stop / 500)
    flat = flatten([ir.Program((package,))], model)
    inputs = [v.name for v in flat.variables if v.causality == "input"]
    if inputs:
        raise ValueError(
            f"{model} has top-level inputs {', '.join(inputs)}, which this tool leaves without"
            " a value: simulate a model that binds them (Brachiation.Examples)"
        )
    flat, initial = initialize_discrete(flat)
    grid = np.linspace(0.0, stop, round(stop / interval) + 1)
    result = simulate(causalize(flat), stop=stop, tolerance=tolerance, method=method, times=grid)
    time = np.asarray(result.time)
    before, after = [], []
    for t in grid:
        (rows,) = np.nonzero(np.abs(time - t) <= 1e-12 * max(1.0, t))
        before.append(rows[0])
        after.append(rows[-1])
    names = list(result.names)
    values = np.asarray(result.values)

    def column(rows: list[int], k: int) -> list[float]:
        return [float(values[k, i]) for i in rows]

    jumps = [k for k, (b, a) in enumerate(zip(before, after, strict=True)) if a != b]
    return {
        "tool": {"name": "modelica", "version": TOOL_VERSION, "python": sys.version.split()[0]},
        "model": model,
        "settings": {
            "method": method,
            "rtol": tolerance,
            "atol": tolerance,
            "stop": stop,
            "interval": interval,
        },
        "initial": initial,
        "time": grid.tolist(),
        "variables": {name: column(before, k) for k, name in enumerate(names)},
        "after": {
            str(j): {name: float(values[k, after[j]]) for k, name in enumerate(names)}
            for j in jumps
        },
        "events": [{"time": e.time, "cause": e.cause} for e in result.events],
    }


def _write(data: dict, path: Path) -> None:
    if path.suffix == ".csv":
        names = list(data["variables"])
        with path.open("w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(["time", *names])
            for k, t in enumerate(data["time"]):
                writer.writerow([repr(t), *(repr(data["variables"][n][k]) for n in names)])
        return
    path.write_text(json.dumps(data, allow_nan=True), encoding="utf-8")


#: The variables the command prints at the stop time (when the model has them).
SUMMARY = (
    *("theta1", "theta2", "theta3", "omega1", "omega2", "omega3", "x_ee", "y_ee", "energy"),
    *("x_pivot", "y_pivot", "impact_loss_J", "grasp_count", "support_arm"),
)


def main(argv: list[str] | None = None) -> int:
    """Command line: simulate a model, write its result, print the events and final values."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", help="e.g. Brachiation.Examples.Grasp")
    parser.add_argument("-o", "--output", type=Path, help="result file (.json or .csv)")
    parser.add_argument("--package", type=Path, default=PACKAGE_DIR, help="package directory")
    parser.add_argument("--stop", type=float, help="stop time, s (default: the annotation's)")
    parser.add_argument("--tolerance", type=float, help="rtol = atol (default: annotation's)")
    parser.add_argument("--interval", type=float, help="output interval, s")
    parser.add_argument("--method", default="DOP853", help="SciPy solve_ivp method")
    args = parser.parse_args(argv)
    try:
        data = run(
            args.model,
            package_dir=args.package,
            stop=args.stop,
            tolerance=args.tolerance,
            interval=args.interval,
            method=args.method,
        )
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.output is not None:
        _write(data, args.output)
    settings = data["settings"]
    print(
        f"{args.model} with modelica {TOOL_VERSION}: {settings['method']}, "
        f"rtol = atol = {settings['rtol']:g}, stop {settings['stop']:g} s"
    )
    for event in data["events"]:
        print(f"  event at t = {event['time']:.12g} s: {event['cause']}")
    for name, values in data["variables"].items():
        if name.split(".")[-1] in SUMMARY and not name.startswith("der_"):
            print(f"  {name}({data['time'][-1]:g}) = {values[-1]!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
