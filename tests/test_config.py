"""Presets, TOML configuration files and their validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from brachiation_cosim.config import (
    PSD_RELATIVE_TOLERANCE,
    PaperLMPCSettings,
    available_presets,
    check_psd,
    load_config,
    resolve_config,
)
from brachiation_cosim.controllers.paper_lmpc import PaperLMPC
from brachiation_cosim.errors import ConfigError
from brachiation_cosim.model import PAPER_START_STATE, gripper_position, rungs_start_state


def test_paper_preset_is_the_paper() -> None:
    config = resolve_config(preset="paper")
    assert config.controller == "paper_lmpc"
    assert config.stop_time == 3.0
    assert config.start_state == (-math.pi, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert config.target_distance == pytest.approx(2 * config.model.l)
    settings = config.settings
    assert isinstance(settings, PaperLMPCSettings)
    assert (settings.horizon, settings.sample_time, settings.R) == (2, 0.01, 1.0)
    np.testing.assert_array_equal(settings.Q, [[5.0, 0.0], [0.0, 150.0]])
    assert config.model.tau_max == 30.0
    controller = config.build_controller()
    assert isinstance(controller, PaperLMPC)
    assert controller.horizon == 2 and controller.tau_max == 30.0
    assert controller.target_dx == pytest.approx(1.0)
    assert "paper" in available_presets()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "run.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_valid_file_overrides_the_preset(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        """
stop_time = 1.5
target_dx = 0.9
noise_std = 0.001
[model]
m2 = 2.1
[plant]
m2 = 2.2
[paper_lmpc]
horizon = 5
Q = [[1, 0], [0, 10]]
R = 0.5
""",
    )
    config = load_config(path)
    assert config.stop_time == 1.5
    assert config.target_distance == 0.9
    assert config.model.m2 == 2.1 and config.plant == {"m2": 2.2}
    assert config.settings.horizon == 5 and config.settings.R == 0.5
    assert config.settings.sample_time == 0.01  # untouched keys keep the preset's value
    assert config.build_controller().horizon == 5


BAD_FILES = [
    ("colour = 1", "colour: unknown key"),
    ("stop_time = 'long'", "stop_time: must be a number"),
    ("stop_time = -1.0", "stop_time: must be a finite number > 0"),
    ("[paper_lmpc]\nhorizon = -2", "paper_lmpc.horizon: must be in 1..1000"),
    ("[paper_lmpc]\nhorizon = 0", "paper_lmpc.horizon: must be in 1..1000"),
    ("[paper_lmpc]\nhorizon = 10000000", "paper_lmpc.horizon: must be in 1..1000"),
    ("seed = -1", "seed: must be an integer in 0 .. 2**63 - 1"),
    ("[paper_lmpc]\nhorizon = 2.5", "paper_lmpc.horizon: must be an integer"),
    ("[paper_lmpc]\nsample_time = 0.0", "paper_lmpc.sample_time: must be > 0"),
    ("[paper_lmpc]\nQ = [[1, 0], [0, -1]]", "paper_lmpc.Q: not positive semi-definite"),
    ("[paper_lmpc]\nQ = [[1, 2], [2, 1]]", "paper_lmpc.Q: not positive semi-definite"),
    ("[paper_lmpc]\nQ = [[1, 0.5], [0, 1]]", "paper_lmpc.Q: must be symmetric"),
    ("[paper_lmpc]\nQ = [[1, 0, 0], [0, 1, 0]]", "paper_lmpc.Q: must be a 2x2 matrix"),
    ("[paper_lmpc]\nR = 0", "paper_lmpc.R: must be > 0"),
    ("[paper_lmpc]\ngain = 3", "paper_lmpc.gain: unknown key"),
    ("[model]\nm2 = -1", "model: parameter m2 must be positive"),
    ("[model]\nmass = 1", "model.mass: unknown key"),
    ("[plant]\nm2 = 'heavy'", "plant.m2: must be a number"),
    ("start_state = [0, 0, 0]", "start_state: must have 6 entries"),
    ("start_state = 'ladder'", "start_state: must be 6 numbers or 'rungs'"),
    ("start_state = 'rungs'\ntarget_dx = 1.2", "start_state: 'rungs' needs target_dx <= 2 l"),
    ("grip = 1", "grip: must be true or false"),
    ("controller = 'fuzzy'", "controller: unknown controller kind 'fuzzy'"),
    ("preset = 'nope'", "preset: unknown preset 'nope'"),
    ("stop_time = [", "invalid TOML"),
    ("deadline_s = 0.0", "deadline_s: must be a finite number > 0"),
    ("energy_reference_durations = []", "energy_reference_durations: must be a non-empty"),
    ("energy_reference_durations = [1.0, -0.5]", "energy_reference_durations: must be a"),
    ("actuation_delay = 'later'", "actuation_delay: must be one of none, one-sample, measured"),
]


@pytest.mark.parametrize(("text", "message"), BAD_FILES)
def test_bad_files_name_the_file_and_the_key(tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text_of_error = str(info.value)
    assert message in text_of_error
    assert str(path) in text_of_error
    assert "\n" not in text_of_error


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.toml")


def test_psd_tolerance_accepts_round_off_and_rejects_more() -> None:
    # A PSD matrix typed with rounding: smallest eigenvalue ~ -1e-17 relative -> accepted.
    v = np.array([1.0, 1.0]) / math.sqrt(2)
    almost = 150.0 * np.outer(v, v)  # eigenvalues 150 and ~0 (round-off either sign)
    check_psd("Q", almost, 2)
    negative = almost - 150.0 * 10 * PSD_RELATIVE_TOLERANCE * np.eye(2)
    with pytest.raises(ConfigError, match="not positive semi-definite"):
        check_psd("Q", negative, 2)
    with pytest.raises(ConfigError, match="finite"):
        check_psd("Q", [[math.inf, 0], [0, 1]], 2)


def test_rungs_start_hangs_from_two_points_one_spacing_apart() -> None:
    config = resolve_config({"target_dx": 0.8}, preset="tuned")
    assert config.start_state == "rungs"
    state = np.array(config.initial_state)
    np.testing.assert_allclose(state[3:], 0.0)
    # free gripper on the line one spacing behind the pivot, body hanging straight down
    np.testing.assert_allclose(gripper_position(state[:3], config.model), [-0.8, 0.0], atol=1e-12)
    assert state[0] + state[1] == pytest.approx(-math.pi / 2)
    # at 2 l the two-rung pose is the paper's start pose
    stretched = resolve_config(preset="tuned")
    np.testing.assert_array_equal(stretched.initial_state, PAPER_START_STATE)
    with pytest.raises(ValueError, match="spacing=1.2"):
        rungs_start_state(1.2, config.model)
