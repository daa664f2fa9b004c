"""A non-editable install (``pip install .``) ships the FMU's C sources with the package, so
``brachiation-cosim build-fmu`` works without the checkout: the wheel holds ``fmu/`` as
``brachiation_cosim/fmu_sources/`` and :mod:`brachiation_cosim.fmu` builds from there.

This needs, in pyproject.toml, the sub-package ``brachiation_cosim.fmu_sources`` mapped to
``fmu`` (``[tool.setuptools.package-dir]``, an explicit ``packages`` list that names it, and
its ``package-data``); see fmu/README.md. The wheel is built by pip with build isolation
(setuptools and wheel come from the package index, as in any ``pip install .``), ~10 s.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from brachiation_cosim import fmu as fmu_module

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the project files (never in the working tree)."""
    if not (REPO / "pyproject.toml").is_file():
        pytest.skip("no pyproject.toml")
    work = tmp_path_factory.mktemp("project")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        if (REPO / name).is_file():
            shutil.copy(REPO / name, work / name)
    if not (work / "README.md").exists():  # pyproject names it as the readme
        (work / "README.md").write_text("# brachiation-cosim\n")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(REPO / "brachiation_cosim", work / "brachiation_cosim", ignore=ignore)
    shutil.copytree(REPO / "fmu", work / "fmu", ignore=ignore)
    dist = work / "dist"
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(work)]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    (built,) = dist.glob("*.whl")
    return built


def test_the_wheel_carries_the_fmu_sources(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
    wanted = {
        f"brachiation_cosim/fmu_sources/{n}"
        for n in (
            "modelDescription.xml",
            "fmi2_glue.c",
            "model.c",
            "integrator.c",
            "config.h",
            "model.h",
            "integrator.h",
        )
    }
    wanted |= {f"brachiation_cosim/fmu_sources/generated/robot_equations.{e}" for e in "ch"}
    missing = sorted(wanted - names)
    assert not missing, (
        "the wheel lacks the FMU sources; pyproject.toml must map the sub-package "
        "brachiation_cosim.fmu_sources to fmu/ (see fmu/README.md): missing " + ", ".join(missing)
    )
    # and nothing of the sources is left behind: the set the build uses
    shipped = {n.rsplit("/", 1)[-1] for n in names if "/fmu_sources/" in n}
    assert set(fmu_module.source_files()) <= shipped


def test_an_installed_package_builds_the_fmu_without_the_checkout(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    script = (
        "import brachiation_cosim.fmu as f, sys; "
        "assert (f.FMU_SOURCE_DIR / 'modelDescription.xml').is_file(), "
        "f'no FMU sources installed (looked in {f.FMU_SOURCE_DIR})'; "
        "print(f.build_fmu(sys.argv[1]))"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = tmp_path / "Robot.fmu"
    result = subprocess.run(
        [sys.executable, "-c", script, str(out)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    with zipfile.ZipFile(out) as zf:
        assert "binaries/linux64/BrachiationRobot.so" in zf.namelist()


def test_the_explicit_package_list_names_every_sub_package():
    """setuptools cannot combine packages.find with a sub-package mapped to another folder,
    so pyproject.toml lists the packages: a new sub-package must be added there."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config.get("packages", []))
    on_disk = {
        ".".join(p.parent.relative_to(REPO).parts)
        for p in (REPO / "brachiation_cosim").rglob("__init__.py")
    }
    assert on_disk | {"brachiation_cosim.fmu_sources"} == listed, (
        f"pyproject.toml [tool.setuptools] packages must be exactly {sorted(on_disk)} "
        "plus brachiation_cosim.fmu_sources (see fmu/README.md)"
    )
    assert config["package-dir"]["brachiation_cosim.fmu_sources"] == "fmu"
