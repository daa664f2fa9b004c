"""Shared fixtures of the test suite.

``fmu_path``: the plant FMU, built once per test session into a temporary directory from the
current sources (or the prebuilt file named by ``$BRACHIATION_FMU``), so every test runs
against what is in ``fmu/`` now.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

_REPO_ROOT = Path(__file__).resolve().parent.parent

#: The FMU's parameters, as its modelDescription declares them (the conformance tests check
#: that it does).
FMU_PARAMETERS = (
    "m1", "m2", "m3", "l", "g", "fv1", "fv2", "fv3", "tau_max", "tolerance", "capture_tolerance",
)
try:  # a checkout that is not pip-installed: import the package from the repository
    import brachiation_cosim  # noqa: F401
except ImportError:
    sys.path.insert(0, str(_REPO_ROOT))


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path of BrachiationRobot.fmu built from the working tree (once per session)."""
    from brachiation_cosim.fmu import build_fmu

    prebuilt = os.environ.get("BRACHIATION_FMU")
    if prebuilt:
        return Path(prebuilt)
    return build_fmu(tmp_path_factory.mktemp("fmu") / "BrachiationRobot.fmu")


@pytest.fixture(scope="session")
def fmu_unzipped(fmu_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The FMU extracted once per session (fmpy loads the binary from there)."""
    from fmpy import extract

    return Path(extract(str(fmu_path), str(tmp_path_factory.mktemp("fmu_unzipped"))))


@pytest.fixture(scope="session")
def fmu_vr(fmu_path: Path) -> dict[str, int]:
    """Value reference of every FMU variable, by name."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu_path))
    return {v.name: v.valueReference for v in md.modelVariables}


class FMULog:
    """Messages an FMU instance logged: list of (status, category, message)."""

    def __init__(self) -> None:
        self.records: list[tuple[int, str, str]] = []

    def messages(self, min_status: int = 0) -> list[str]:
        return [m for s, _, m in self.records if s >= min_status]

    def callbacks(self):  # noqa: ANN201 - fmpy's ctypes struct
        """fmi2CallbackFunctions that record into this log (keep a reference while used)."""
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        def logger(env, name, status, category, message):  # noqa: ANN001
            self.records.append((int(status), category.decode(), message.decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._keep = cb  # ctypes callbacks must outlive the instance
        return cb


def new_instance(unzipped: str | Path, kind: str = "cs", name: str = "test"):
    """A fresh fmpy instance (``kind`` "cs" or "me") of the unzipped FMU, instantiated with
    callbacks that record into a new FMULog; returns (fmu, log). The caller frees it."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Model, FMU2Slave

    md = read_model_description(str(unzipped))
    cls = FMU2Slave if kind == "cs" else FMU2Model
    log = FMULog()
    fmu = cls(
        guid=md.guid,
        unzipDirectory=str(unzipped),
        modelIdentifier="BrachiationRobot",
        instanceName=name,
    )
    fmu.instantiate(callbacks=log.callbacks())
    return fmu, log


@pytest.fixture
def open_fmu(fmu_path: Path, fmu_unzipped: Path, fmu_vr: dict[str, int]):
    """Factory: open_fmu(kind="cs"|"me", start={name: value}, initialize=True) -> (fmu, log).

    Instances are freed at the end of the test. With initialize=True the instance is set up
    at t = 0 with the start values and left in step-complete (CS) or event mode (ME).
    """
    opened = []

    def _open(kind: str = "cs", start: dict | None = None, initialize: bool = True):
        fmu, log = new_instance(fmu_unzipped, kind, f"test{len(opened)}")
        opened.append(fmu)
        if initialize:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            for name, value in (start or {}).items():
                if isinstance(value, bool):
                    fmu.setBoolean([fmu_vr[name]], [value])
                else:
                    fmu.setReal([fmu_vr[name]], [float(value)])
            fmu.exitInitializationMode()
        return fmu, log

    yield _open
    for fmu in opened:
        fmu.freeInstance()


@pytest.fixture(scope="session")
def fmu3_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path of the FMI 3.0 BrachiationRobot.fmu built from the working tree (once per
    session), or the prebuilt file named by ``$BRACHIATION_FMU3``."""
    from brachiation_cosim.fmu import build_fmu

    prebuilt = os.environ.get("BRACHIATION_FMU3")
    if prebuilt:
        return Path(prebuilt)
    return build_fmu(tmp_path_factory.mktemp("fmu3") / "BrachiationRobot.fmu", fmi_version=3)


@pytest.fixture(scope="session")
def fmu3_unzipped(fmu3_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The FMI 3.0 FMU extracted once per session."""
    from fmpy import extract

    return Path(extract(str(fmu3_path), str(tmp_path_factory.mktemp("fmu3_unzipped"))))


class FMU3Log(FMULog):
    """Messages an FMI 3.0 instance logged (FMI 3.0's logMessage callback)."""

    def log_message(self, env, status, category, message) -> None:  # noqa: ANN001
        self.records.append((int(status), category.decode(), message.decode()))


def new_instance3(unzipped: str | Path, kind: str = "cs", name: str = "test", **options):
    """A fresh FMI 3.0 fmpy instance ("cs" or "me") of the unzipped FMU, logging into a new
    FMU3Log; CS options: eventModeUsed, earlyReturnAllowed. Returns (fmu, log)."""
    from fmpy import read_model_description
    from fmpy.fmi3 import FMU3Model, FMU3Slave

    md = read_model_description(str(unzipped))
    cls = FMU3Slave if kind == "cs" else FMU3Model
    log = FMU3Log()
    fmu = cls(guid=md.guid, unzipDirectory=str(unzipped), modelIdentifier="BrachiationRobot",
              instanceName=name)  # fmt: skip
    fmu.instantiate(logMessage=log.log_message, **options)
    return fmu, log


@pytest.fixture
def open_fmu3(fmu3_unzipped: Path, fmu_vr: dict[str, int]):
    """Factory: open_fmu3(kind="cs"|"me", start={name: value}, initialize=True, **options)
    -> (fmu, log), as open_fmu for the FMI 3.0 FMU (the same value references). Initialized
    instances are in Step Mode (CS without Event Mode) or Event Mode."""
    opened = []

    def _open(kind: str = "cs", start: dict | None = None, initialize: bool = True, **options):
        fmu, log = new_instance3(fmu3_unzipped, kind, f"test{len(opened)}", **options)
        opened.append(fmu)
        if initialize:
            for name, value in (start or {}).items():
                if isinstance(value, bool):
                    fmu.setBoolean([fmu_vr[name]], [value])
                else:
                    fmu.setFloat64([fmu_vr[name]], [float(value)])
            fmu.enterInitializationMode(startTime=0.0)
            fmu.exitInitializationMode()
        return fmu, log

    yield _open
    for fmu in opened:
        fmu.freeInstance()


@pytest.fixture
def run_notebook(fmu_path, monkeypatch, tmp_path):
    """Execute ``notebooks/NAME`` top to bottom in a fresh kernel; return its code outputs.

    The kernel inherits this environment: the session's FMU, the checkout on the path, a
    headless matplotlib backend; it runs in ``tmp_path`` so its files land there. An error in
    any cell fails the test with the cell's traceback (nbclient raises CellExecutionError).
    """
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    repo = Path(__file__).resolve().parent.parent
    monkeypatch.setenv("BRACHIATION_FMU", str(fmu_path))
    monkeypatch.setenv("PYTHONPATH", str(repo) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("MPLBACKEND", "Agg")

    def _run(name: str, timeout: int = 300) -> list:
        notebook = nbformat.read(repo / "notebooks" / name, as_version=4)
        client = nbclient.NotebookClient(
            notebook, timeout=timeout, kernel_name="python3",
            resources={"metadata": {"path": tmp_path}},
        )
        client.execute()
        outputs = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.outputs]
        assert not [o for o in outputs if o.get("output_type") == "error"]
        return outputs

    return _run


def random_parameters(rng, *, with_tau_max: bool = False):
    """Random but physical RobotParameters for property tests (masses 0.5-3 kg, l 0.2-1 m,
    g 9-10 m/s^2, friction 0-0.1 N m s/rad, and tau_max 5-40 N m if asked for)."""
    from brachiation_cosim.model import RobotParameters

    values = dict(
        m1=rng.uniform(0.5, 3.0),
        m2=rng.uniform(0.5, 3.0),
        m3=rng.uniform(0.5, 3.0),
        l=rng.uniform(0.2, 1.0),
        g=rng.uniform(9.0, 10.0),
        fv1=rng.uniform(0.0, 0.1),
        fv2=rng.uniform(0.0, 0.1),
        fv3=rng.uniform(0.0, 0.1),
    )
    if with_tau_max:
        values["tau_max"] = rng.uniform(5.0, 40.0)
    return RobotParameters(**values)
