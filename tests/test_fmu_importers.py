"""The FMU in tools other than fmpy's FMU2Slave: another FMI importer from PyPI
(libcosim, via libcosimpy) gives the same CS result, and fmpy's build_platform_binary rebuilds
the binary from the archive's sources alone."""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import new_instance

STATES = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")
H = 0.01
STEP_NS = 10_000_000  # libcosim counts time in integer nanoseconds


def _fmpy_run(unzipdir: Path, vr: dict[str, int], torque_after: tuple[int, float], n: int):
    fmu, _log = new_instance(unzipdir, "cs", "fmpy")
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    rows = []
    for k in range(n):
        if k == torque_after[0]:
            fmu.setReal([vr["u"]], [torque_after[1]])
        fmu.doStep(k * STEP_NS * 1e-9, H)
        rows.append(fmu.getReal([vr[s] for s in STATES]))
    fmu.terminate()
    fmu.freeInstance()
    return np.array(rows)


def test_libcosim_runs_the_fmu_and_matches_fmpy(fmu_path, fmu_unzipped, fmu_vr):
    libcosim = pytest.importorskip("libcosimpy", reason="libcosimpy (a dev extra) not installed")
    del libcosim
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(step_size=STEP_NS)
    slave = CosimLocalSlave(fmu_path=str(fmu_path), instance_name="robot")
    index = execution.add_local_slave(local_slave=slave)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    override = CosimManipulator.create_override()
    execution.add_manipulator(manipulator=override)

    state_vrs = [fmu_vr[s] for s in STATES]
    rows = []
    for k in range(100):
        if k == 40:
            override.slave_real_values(index, [fmu_vr["u"]], [4.0])
        assert execution.step(1)
        rows.append(observer.last_real_values(index, state_vrs))
    libcosim_result = np.array(rows)
    assert execution.status().current_time == 100 * STEP_NS

    fmpy_result = _fmpy_run(fmu_unzipped, fmu_vr, (40, 4.0), 100)
    assert np.max(np.abs(fmpy_result[-1] - fmpy_result[0])) > 0.1  # it moved
    # same FMU, same steps, same input: equal up to the last bits of the time arithmetic
    np.testing.assert_allclose(libcosim_result, fmpy_result, rtol=0, atol=1e-12)


def test_build_platform_binary_rebuilds_from_the_archive_sources(fmu_path, fmu_vr, tmp_path):
    from fmpy.build import build_platform_binary

    if shutil.which("cmake") is None:
        pytest.skip("cmake not found (fmpy.build needs it)")
    unzipdir = tmp_path / "unzipped"
    with zipfile.ZipFile(fmu_path) as zf:
        zf.extractall(unzipdir)
    shutil.rmtree(unzipdir / "binaries")  # only the sources and modelDescription.xml remain
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipdir, build_dir=tmp_path / "build", all_warnings=True)
    binaries = list((unzipdir / "binaries").rglob("BrachiationRobot.*"))
    assert binaries, "no binary was built"

    rebuilt = _fmpy_run(unzipdir, fmu_vr, (10, -3.0), 50)
    original_dir = tmp_path / "original"
    with zipfile.ZipFile(fmu_path) as zf:
        zf.extractall(original_dir)
    original = _fmpy_run(original_dir, fmu_vr, (10, -3.0), 50)
    # other compiler flags (cmake's Release: -O3) may change the last bits only
    np.testing.assert_allclose(rebuilt, original, rtol=0, atol=1e-10)
