"""Progress on stderr (brachiation_cosim.progress): silent unless a command asks, one line per
stage on a pipe, a tqdm bar on a terminal, nothing with --quiet."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

from brachiation_cosim import progress

REPO = Path(__file__).resolve().parent.parent


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_library_is_silent_unless_a_command_configured_it(capsys) -> None:
    with progress.bar(3, "planning the swings", "swing") as swings:
        swings.update(3)
    progress.note("nothing")
    captured = capsys.readouterr()
    assert captured.out == captured.err == ""


def test_on_a_pipe_each_stage_writes_one_line_when_it_ends() -> None:
    stream = io.StringIO()
    with progress.reporting(stream=stream):
        with progress.bar(5, "closed loop", "sample") as loop:
            loop.set(grasps=0)
            for _ in range(5):
                loop.update()
            loop.set(grasps=1)
        with progress.stage("report"):
            pass
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("brachiation-cosim: closed loop: 5 samples, grasps 1, ")
    assert lines[0].endswith(" s")
    assert lines[1].startswith("brachiation-cosim: report: ")
    assert not progress.enabled()  # the previous state is back


def test_a_failing_stage_adds_no_line_and_quiet_silences_everything() -> None:
    stream = io.StringIO()
    with progress.reporting(stream=stream):
        try:
            with progress.bar(2, "closed loop", "sample") as loop:
                loop.update()
                raise RuntimeError("the FMU refused")
        except RuntimeError:
            pass
    assert stream.getvalue() == ""
    with progress.reporting(quiet=True, stream=stream):
        with progress.bar(1, "figures", "file") as files:
            files.update()
        progress.note("nothing")
    assert stream.getvalue() == ""


def test_on_a_terminal_a_bar_runs_and_a_line_stays() -> None:
    terminal = _Terminal()
    with progress.reporting(stream=terminal):
        with progress.bar(4, "animation", "frame") as frames:
            for _ in range(4):
                frames.update()
    text = terminal.getvalue()
    assert "animation:   0%" in text and "0/4" in text  # tqdm's bar, drawn at the start
    assert text.rstrip().splitlines()[-1].startswith("brachiation-cosim: animation: 4 frames")


def _cli(*args: str, fmu_path: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg", BRACHIATION_FMU=str(fmu_path))
    return subprocess.run(
        [sys.executable, "-m", "brachiation_cosim.cli", *args], cwd=cwd, env=env,
        capture_output=True, text=True, timeout=300,
    )


def test_run_reports_its_stages_on_stderr_unless_quiet(fmu_path, tmp_path) -> None:
    args = ("run", "--preset", "grasp_window", "--out", str(tmp_path / "a"))
    done = _cli(*args, fmu_path=fmu_path, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    stages = [line.split(":")[1].strip() for line in done.stderr.splitlines()]
    assert stages == ["planning the swings", "closed loop", "figures"], done.stderr
    assert "grasps 1" in done.stderr
    assert done.stdout.splitlines()[1].startswith("result")  # the summary is unchanged
    quiet = _cli(*args[:-1], str(tmp_path / "b"), "--quiet", fmu_path=fmu_path, cwd=tmp_path)
    assert quiet.returncode == 0 and quiet.stderr == ""
