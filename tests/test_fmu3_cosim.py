"""The co-simulation master with either FMI version: ``fmi_version = 2 | 3`` in a run config,
the tuned controller's transfer through both FMUs, and the errors that name the key."""

from __future__ import annotations

import numpy as np
import pytest

from brachiation_cosim import config, cosim, run
from brachiation_cosim.errors import ConfigError, FMUError


@pytest.fixture(scope="module")
def tuned_runs(fmu_path, fmu3_path):
    """One transfer of the tuned preset (``--preset tuned --cycles 1``) through each FMU."""
    results = {}
    for version, path in ((2, fmu_path), (3, fmu3_path)):
        run_config = config.resolve_config(
            {"fmi_version": version, "cycles": 1, "stop_time": 2.5}, preset="tuned"
        )
        assert run_config.fmi_version == version
        results[version] = run.execute(run_config, None, fmu_path=path)
    return results


def test_the_tuned_transfer_is_the_same_through_both_fmi_versions(tuned_runs):
    (r2, m2), (r3, m3) = tuned_runs[2], tuned_runs[3]
    assert len(r2.grasps) == len(r3.grasps) == 1
    g2, g3 = r2.grasps[0], r3.grasps[0]
    assert g2.located and g3.located
    for field in ("time_s", "pivot_x_m", "target_distance_m", "gripper_speed_m_s",
                  "energy_input_J", "impact_loss_J"):  # fmt: skip
        a, b = getattr(g2, field), getattr(g3, field)
        assert abs(a - b) <= 1e-9 * max(1.0, abs(a)), (field, a, b)
    assert g3.target_distance_m <= 0.01 and g3.gripper_speed_m_s <= 0.1  # a good grasp
    assert r2.state.shape == r3.state.shape
    difference = float(np.max(np.abs(r2.state - r3.state)))
    print(f"tuned transfer: max |state FMI 2.0 - FMI 3.0| = {difference:.3g} rad, rad/s")
    assert difference <= 1e-9
    assert np.max(np.abs(r2.u - r3.u)) <= 1e-9
    assert m2["config"]["fmi_version"] == 2 and m3["config"]["fmi_version"] == 3


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (4, "fmi_version: must be 2 or 3, got 4"),
        (1, "fmi_version: must be 2 or 3, got 1"),
        ("3", "fmi_version: must be an integer, got '3'"),
        (3.0, "fmi_version: must be an integer, got 3.0"),
        (True, "fmi_version: must be an integer, got True"),
    ],
)
def test_a_bad_fmi_version_is_one_line_naming_the_key(tmp_path, value, message):
    with pytest.raises(ConfigError) as error:
        config.resolve_config({"fmi_version": value})
    assert str(error.value) == message
    toml = tmp_path / "run.toml"
    toml.write_text(f"fmi_version = {value!r}\n".replace("'", '"').replace("True", "true"))
    with pytest.raises(ConfigError) as error:
        config.load_config(toml)
    text = str(error.value)
    assert text.startswith(f"{toml}: fmi_version: ") and "\n" not in text


def test_the_default_is_fmi2_or_the_version_of_the_given_fmu(fmu_path, fmu3_path):
    assert config.resolve_config({}).fmi_version is None  # 2, or --fmu's
    with cosim.FMUPlant(fmu3_path) as plant:
        assert plant.fmi_version == 3
    with cosim.FMUPlant(fmu_path) as plant:
        assert plant.fmi_version == 2
    with pytest.raises(FMUError, match="an FMI 2.0 FMU, but fmi_version = 3 was asked for"):
        cosim.FMUPlant(fmu_path, fmi_version=3)
    with pytest.raises(FMUError, match="fmi_version: must be 2 or 3, got 5"):
        cosim.FMUPlant(fmu_path, fmi_version=5)


def test_the_fmi3_plant_refuses_a_bad_parameter_with_the_fmus_message(fmu3_path):
    with cosim.FMUPlant(fmu3_path) as plant:
        with pytest.raises(ConfigError, match="plant parameter m1 = -1.0: fmi3SetFloat64: m1 "
                                              "must be positive"):  # fmt: skip
            plant.start({"m1": -1.0}, np.array([-np.pi, 0, 0, 0, 0, 0]), grip=False)
