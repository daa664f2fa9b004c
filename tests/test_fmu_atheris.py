"""Coverage-guided fuzzing (atheris) of the FMU's parsers of outside data: a short run.

What is checked: starting from the seed corpus ``fuzz/corpus/fmu`` (copied: the repository's
corpus is not modified), 3000 inputs (libFuzzer seed 1) to ``fmi2DeSerializeFMUstate`` (raw
bytes, and bytes behind a valid header and checksum), ``fmi2Instantiate`` (instance name,
GUID, resource location), ``fmi2SetDebugLogging`` and ``fmi2SetString`` give no crash and no
violated property (``fuzz/atheris_fmu.py``: a valid status, a message for every error, only
valid inputs accepted, finite outputs), and the C code's coverage reaches the fuzzer (its
``cov:`` counter grows beyond the seeds'); the seed corpus's gcov line coverage of the
serialized-state parser is measured (a floor, so that the seeds keep reaching it).

Budget: about 15 s. The long run is ``python -m fuzz.atheris_fmu --seconds 300 CORPUS``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SEEDS = REPO / "fuzz" / "corpus" / "fmu"


@pytest.fixture(scope="module", autouse=True)
def _needs_atheris_and_gcc() -> None:
    pytest.importorskip("atheris")
    if shutil.which("gcc") is None:
        pytest.skip("gcc not found")


def test_a_short_atheris_run_finds_nothing_and_is_guided_by_the_c_coverage(
    tmp_path: Path,
) -> None:
    corpus = tmp_path / "corpus"
    shutil.copytree(SEEDS, corpus)
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "fuzz.atheris_fmu",
            "--runs",
            "3000",
            "--seed",
            "1",
            "--seconds",
            "60",
            str(corpus),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert result.returncode == 0, result.stderr[-4000:]
    assert "C coverage feedback: on" in result.stderr
    assert "Done 3000 runs" in result.stderr, result.stderr[-2000:]
    assert not list(tmp_path.glob("crash-*")) and not list(tmp_path.glob("timeout-*"))
    coverage = [int(c) for c in re.findall(r"cov: (\d+)", result.stderr)]
    assert coverage and coverage[-1] > coverage[0], coverage  # new C code was reached


def test_the_seed_corpus_covers_the_serialized_state_parser(tmp_path: Path) -> None:
    sys.path.insert(0, str(REPO))
    from fuzz.atheris_fmu import line_coverage

    parsers = line_coverage([SEEDS], tmp_path)["parsers"]
    assert parsers["checksum"]["executed_percent"] == 100.0
    assert parsers["fmi2DeSerializeFMUstate"]["executed_percent"] >= 50.0, parsers
    assert parsers["model_check_data"]["executed_percent"] >= 50.0, parsers
