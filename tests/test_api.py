"""The flat Python API (brachiation_cosim.api) and the README's example of it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import brachiation_cosim as bc
from brachiation_cosim.errors import ConfigError

README = Path(__file__).resolve().parent.parent / "README.md"


def test_the_readme_python_example_runs_and_prints_what_it_says(fmu_path, monkeypatch,
                                                               capsys) -> None:
    monkeypatch.setenv("BRACHIATION_FMU", str(fmu_path))
    (block,) = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    expected = [line[2:] for line in block.splitlines() if line.startswith("# ")]
    exec(compile(block, "README.md", "exec"), {})
    assert capsys.readouterr().out.splitlines() == expected


def test_run_simulation_takes_a_document_a_config_and_keys(fmu_path, tmp_path) -> None:
    outcome = bc.run_simulation({"stop_time": 0.3}, preset="paper", fmu_path=fmu_path,
                                out=tmp_path)
    assert outcome.config.preset == "paper" and outcome.success is False
    assert (tmp_path / "metrics.json").is_file()
    again = bc.run_simulation(outcome.config, stop_time=0.2, fmu_path=fmu_path)
    assert again.config.stop_time == 0.2 and again.metrics["samples"] == 20
    with pytest.raises(ConfigError, match="colour"):
        bc.run_simulation({"colour": 1})


def test_the_version_is_the_installed_one() -> None:
    from importlib.metadata import version

    assert bc.__version__ == version("brachiation-cosim")
