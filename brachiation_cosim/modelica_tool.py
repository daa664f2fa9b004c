"""Run the Modelica package with a Modelica tool: the pure-Python ``modelica`` of PyPI.

The tool needs Python >= 3.12 and pins its own numerics, so it lives in a virtual environment
of its own, and ``modelica/simulate.py`` (which imports nothing of this package) runs there in
a subprocess. The pins are ``modelica/tool-requirements.txt``; the environment is
``$XDG_CACHE_HOME/brachiation-cosim/modelica-<version>`` (default ``~/.cache/...``), made by::

    python -m brachiation_cosim.modelica_tool install

which prints the interpreter to set as ``BRACHIATION_MODELICA_PYTHON`` (CI does). The tests
find the interpreter through :func:`find_modelica_python`. Like :mod:`.modelica_codegen`,
this works in a checkout (the Modelica files are not part of the installed package).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from .errors import ModelicaToolError

__all__ = [
    "ENVIRONMENT_VARIABLE",
    "SIMULATE_SCRIPT",
    "TOOL_REQUIREMENTS",
    "pinned_version",
    "default_environment",
    "tool_version",
    "base_interpreters",
    "find_modelica_python",
    "install",
    "simulate",
    "main",
]

REPO_ROOT = Path(__file__).resolve().parent.parent
#: The tool's pins (pip requirements).
TOOL_REQUIREMENTS = REPO_ROOT / "modelica" / "tool-requirements.txt"
#: The script the tool's interpreter runs.
SIMULATE_SCRIPT = REPO_ROOT / "modelica" / "simulate.py"
#: Names the interpreter that has the tool (set by CI).
ENVIRONMENT_VARIABLE = "BRACHIATION_MODELICA_PYTHON"
#: The oldest Python the tool supports.
MINIMUM_PYTHON = (3, 12)

_VERSION_PROBE = (
    "import sys; import modelica; "
    "print(modelica.__version__ if sys.version_info >= {minimum} else '')"
)


def pinned_version() -> str:
    """The version of ``modelica`` that ``modelica/tool-requirements.txt`` pins.

    Returns
    -------
    str
        E.g. ``"0.0.205"``.
    """
    for line in TOOL_REQUIREMENTS.read_text(encoding="utf-8").splitlines():
        requirement = line.split("#", 1)[0].strip()
        name, _, version = requirement.partition("==")
        if name.split("[", 1)[0].strip() == "modelica":
            return version.strip()
    raise ModelicaToolError(f"{TOOL_REQUIREMENTS} pins no version of modelica")


def default_environment() -> Path:
    """The tool's virtual environment: ``<cache>/modelica-<pinned version>``.

    Returns
    -------
    pathlib.Path
        ``<cache>`` is ``$XDG_CACHE_HOME/brachiation-cosim`` (default
        ``~/.cache/brachiation-cosim``), as for the FMU builds.
    """
    from .fmu import _cache_dir

    return _cache_dir() / f"modelica-{pinned_version()}"


def _interpreter(environment: Path) -> Path:
    return environment / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def tool_version(python: str | os.PathLike) -> str | None:
    """The version of ``modelica`` that ``python`` imports, or None (none, or Python < 3.12).

    Parameters
    ----------
    python : path-like
        An interpreter.

    Returns
    -------
    str or None
        The tool's version.
    """
    probe = _VERSION_PROBE.format(minimum=MINIMUM_PYTHON)
    try:
        done = subprocess.run(
            [os.fspath(python), "-c", probe],
            capture_output=True,
            text=True,
            timeout=120,
            env=_clean_environment(),
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    version = done.stdout.strip()
    return version if done.returncode == 0 and version else None


def _clean_environment() -> dict[str, str]:
    """This process's environment without what would mix this Python into the tool's."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


def _runs_python(path: Path) -> bool:
    """True if ``path`` runs a Python >= 3.12 (a pyenv shim of a version that is not
    selected does not)."""
    check = f"import sys; sys.exit(0 if sys.version_info >= {MINIMUM_PYTHON} else 1)"
    try:
        done = subprocess.run([os.fspath(path), "-c", check], capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def base_interpreters() -> list[Path]:
    """Pythons >= 3.12 on this machine, oldest first, that can make the tool's environment.

    Looks for ``python3.N`` on ``PATH`` and in pyenv's versions (``~/.pyenv/versions``);
    3.12 first, the version the numbers of ``modelica/README.md`` were measured with.

    Returns
    -------
    list of pathlib.Path
        The interpreters found (maybe none).
    """
    found: list[Path] = []
    for minor in range(MINIMUM_PYTHON[1], 20):
        on_path = shutil.which(f"python3.{minor}")
        candidates = [on_path] if on_path else []
        pattern = os.path.expanduser(f"~/.pyenv/versions/3.{minor}.*/bin/python")
        candidates += sorted(glob.glob(pattern))
        for candidate in candidates:
            path = Path(candidate)
            if path not in found and path.is_file() and _runs_python(path):
                found.append(path)
    return found


def find_modelica_python() -> Path | None:
    """The interpreter that runs the tool at the pinned version.

    ``$BRACHIATION_MODELICA_PYTHON`` if set (it must work), else the default environment's
    interpreter, else any Python >= 3.12 of :func:`base_interpreters` that has the tool.

    Returns
    -------
    pathlib.Path or None
        None if there is none.

    Raises
    ------
    ModelicaToolError
        If ``BRACHIATION_MODELICA_PYTHON`` names an interpreter without the pinned tool.
    """
    wanted = pinned_version()
    named = os.environ.get(ENVIRONMENT_VARIABLE)
    if named:
        version = tool_version(named)
        if version != wanted:
            raise ModelicaToolError(
                f"{ENVIRONMENT_VARIABLE}={named} does not run modelica=={wanted} on Python "
                f">= 3.12 (found: {version}); make one with: "
                "python -m brachiation_cosim.modelica_tool install"
            )
        return Path(named)
    for python in [_interpreter(default_environment()), *base_interpreters()]:
        if python.is_file() and tool_version(python) == wanted:
            return python
    return None


def install(environment: Path | None = None, base: Path | None = None) -> Path:
    """Make the tool's environment (or bring it to the pins) and return its interpreter.

    Parameters
    ----------
    environment : pathlib.Path, optional
        Where (default: :func:`default_environment`).
    base : pathlib.Path, optional
        The Python >= 3.12 to make it with (default: the first of :func:`base_interpreters`).

    Returns
    -------
    pathlib.Path
        The environment's interpreter, with the pinned tool.

    Raises
    ------
    ModelicaToolError
        If there is no Python >= 3.12, or the environment or the install fails.
    """
    environment = environment or default_environment()
    python = _interpreter(environment)
    if not (python.is_file() and tool_version(python) is not None):
        if base is None:
            bases = base_interpreters()
            if not bases:
                raise ModelicaToolError(
                    "no Python >= 3.12 found (python3.12 or newer on PATH, or in "
                    "~/.pyenv/versions); the Modelica tool needs one"
                )
            base = bases[0]
        _run([os.fspath(base), "-m", "venv", "--clear", os.fspath(environment)], "venv")
    pip = [os.fspath(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    _run([*pip, "-r", os.fspath(TOOL_REQUIREMENTS)], "pip install")
    version = tool_version(python)
    if version != pinned_version():
        raise ModelicaToolError(f"{python} has modelica {version} after the install")
    return python


def _run(command: list[str], what: str) -> None:
    done = subprocess.run(command, capture_output=True, text=True, env=_clean_environment())
    if done.returncode != 0:
        raise ModelicaToolError(f"{what} failed ({done.returncode}): {done.stderr.strip()}")


def simulate(
    model: str,
    *,
    python: str | os.PathLike | None = None,
    stop: float | None = None,
    tolerance: float | None = None,
    interval: float | None = None,
    method: str = "DOP853",
    timeout: float = 900.0,
) -> dict:
    """Simulate a model of the package with the tool, in a subprocess.

    Parameters
    ----------
    model : str
        Full name, e.g. ``"Brachiation.Examples.Grasp"``.
    python : path-like, optional
        The tool's interpreter (default: :func:`find_modelica_python`).
    stop, tolerance, interval : float, optional
        Stop time (s), tolerance (relative = absolute), output interval (s); default: the
        model's ``experiment`` annotation.
    method : str
        SciPy's ``solve_ivp`` method the tool integrates with.
    timeout : float
        Seconds before the run is given up.

    Returns
    -------
    dict
        What ``modelica/simulate.py`` writes: ``tool``, ``settings``, ``initial``, ``time``,
        ``variables`` (on the output grid, the value before an event at a grid time),
        ``after`` and ``events``.

    Raises
    ------
    ModelicaToolError
        If there is no interpreter or the run fails.
    """
    python = python or find_modelica_python()
    if python is None:
        raise ModelicaToolError(
            "no interpreter with the Modelica tool: python -m brachiation_cosim.modelica_tool "
            f"install, then set {ENVIRONMENT_VARIABLE}"
        )
    with tempfile.TemporaryDirectory(prefix="modelica-") as folder:
        output = Path(folder) / "result.json"
        command = [os.fspath(python), os.fspath(SIMULATE_SCRIPT), model, "-o", os.fspath(output)]
        for flag, value in (("--stop", stop), ("--tolerance", tolerance), ("--interval", interval)):
            if value is not None:
                command += [flag, repr(float(value))]
        command += ["--method", method]
        try:
            done = subprocess.run(
                command, capture_output=True, text=True, timeout=timeout, env=_clean_environment()
            )
        except subprocess.TimeoutExpired as error:
            raise ModelicaToolError(f"{model}: no result after {timeout} s") from error
        if done.returncode != 0:
            raise ModelicaToolError(f"{model}: the tool failed: {done.stderr.strip()}")
        return json.loads(output.read_text(encoding="utf-8"))


def main(argv: list[str] | None = None) -> int:
    """``python -m brachiation_cosim.modelica_tool install | find``."""
    parser = argparse.ArgumentParser(prog="python -m brachiation_cosim.modelica_tool")
    parser.add_argument(
        "action",
        choices=("install", "find"),
        help="install: make the tool's environment and print its interpreter; find: print "
        "the interpreter the tests would use",
    )
    args = parser.parse_args(argv)
    try:
        python = install() if args.action == "install" else find_modelica_python()
    except ModelicaToolError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if python is None:
        print("error: no interpreter with the Modelica tool", file=sys.stderr)
        return 1
    print(python)
    return 0


if __name__ == "__main__":
    sys.exit(main())
