"""docs/outputs.md documents every column of trajectory.csv and every key of metrics.json.

A real run writes the files (the grasp-window preset with the energy reference, so that the
optional keys appear too; the paper's preset for ``relaxed_state_bounds``); each name must
appear in the page between backticks.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from brachiation_cosim.config import resolve_config
from brachiation_cosim.run import execute

PAGE = Path(__file__).resolve().parent.parent / "docs" / "outputs.md"


def _documented() -> set[str]:
    return set(re.findall(r"`([^`]+)`", PAGE.read_text(encoding="utf-8")))


@pytest.mark.parametrize(
    ("preset", "document"),
    [("grasp_window", {"energy_reference": True}), ("paper", {"stop_time": 0.2})],
)
def test_every_output_is_documented(preset, document, tmp_path, fmu_path, monkeypatch):
    monkeypatch.setenv("BRACHIATION_FMU", str(fmu_path))
    execute(resolve_config(document, preset=preset), tmp_path)
    documented = _documented()
    with open(tmp_path / "trajectory.csv", newline="") as handle:
        columns = next(csv.reader(handle))
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    missing = [c for c in columns if c not in documented]
    missing += [k for k in metrics if k not in documented]
    for grasp in metrics["grasps"]:
        missing += [f"grasps.{k}" for k in grasp if k not in documented]
    missing += [f"controller_step_ms.{k}" for k in metrics["controller_step_ms"]
                if k not in documented]
    assert not missing, f"not in docs/outputs.md: {missing}"
