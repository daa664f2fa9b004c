"""``brachiation-cosim campaign``: specs, case generation, the Dask runner, resume, report.

The end-to-end tests run real LocalClusters of 2 worker processes on ``campaigns/smoke.toml``
(8 runs: tuned single transfers at 2 l with margins of >= 0.036 m/s on the grasp speed, and
short runs of the paper's controller that never come near the target, so every success value
is far from its threshold).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

from brachiation_cosim.campaign import (  # noqa: E402
    generate_cases,
    load_spec,
    parse_spec,
    read_rows,
    run_campaign,
    run_case,
    wilson_interval,
    write_report,
)
from brachiation_cosim.campaign.report import rate_text  # noqa: E402
from brachiation_cosim.campaign.runner import read_journal, write_table  # noqa: E402
from brachiation_cosim.errors import ConfigError  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SMOKE = REPO / "campaigns" / "smoke.toml"
ROBUSTNESS = REPO / "campaigns" / "robustness.toml"
FIXED = REPO / "campaigns" / "fixed_cases.toml"
#: Columns that differ from run to run of the same case (timings and where it ran).
VOLATILE = {
    "wall_time_s",
    "run_wall_time_s",
    "worker",
    "controller_ms_median",
    "controller_ms_p99",
    "controller_ms_max",
    "deadline_misses",
}


def _env(fmu_path: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["MPLBACKEND"] = "Agg"
    env["BRACHIATION_FMU"] = str(fmu_path)
    return env


def _start_until_rows(
    out: Path, fmu_path: Path, cwd: Path, rows: int, *extra: str
) -> subprocess.Popen:
    """Start the smoke campaign in its own process group; return once the journal holds
    ``rows`` rows (or the process ended, or 240 s passed)."""
    process = subprocess.Popen(
        [sys.executable, "-m", "brachiation_cosim.cli", "campaign", str(SMOKE), "--out",
         str(out), "--workers", "2", *extra],
        cwd=cwd,
        env=_env(fmu_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    journal = out / "runs.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and process.poll() is None:
        if journal.is_file() and journal.read_bytes().count(b"\n") >= rows:
            break
        time.sleep(0.01)
    return process


def _kill_group(process: subprocess.Popen) -> None:
    """SIGKILL whatever the process group left behind (its workers)."""
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _cli(args: list[str], fmu_path: Path, cwd: Path, timeout: float = 300):
    return subprocess.run(
        [sys.executable, "-m", "brachiation_cosim.cli", "campaign", *args],
        cwd=cwd,
        env=_env(fmu_path),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _table(out: Path) -> list[dict]:
    return pq.read_table(out / "runs.parquet").to_pylist()


def _stable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in rows]


def _spec(text: str, tmp_path: Path, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def smoke_run(fmu_path, tmp_path_factory) -> Path:
    """smoke.toml run uninterrupted through the CLI on a LocalCluster of 2 workers."""
    out = tmp_path_factory.mktemp("smoke") / "run"
    done = _cli([str(SMOKE), "--out", str(out), "--workers", "2"], fmu_path, out.parent)
    assert done.returncode == 0, done.stderr
    return out


# --------------------------------------------------------------------------- end to end


def test_smoke_campaign_one_row_per_case(smoke_run) -> None:
    cases = generate_cases(load_spec(SMOKE))
    rows = _table(smoke_run)
    assert [r["case_id"] for r in rows] == [c.id for c in cases]
    assert not [r for r in rows if r["error"]]
    for row, case in zip(rows, cases, strict=True):
        for name, value in case.inputs.items():
            assert row[name] == pytest.approx(value)
        assert json.loads(row["document"]) == case.document
        if "plant" in case.document:  # the FMU got the drawn plant
            assert row["plant_value.m2"] == pytest.approx(case.document["plant"]["m2"])
    tuned = [r for r in rows if r["group"] == "tuned 2 l"]
    paper = [r for r in rows if r["group"] == "paper 0.5 s"]
    # The measured margins (module docstring): every tuned transfer succeeds, no paper run.
    assert all(r["success"] and r["transfers"] == 1 for r in tuned)
    assert not any(r["success"] for r in paper)
    for row in tuned:
        assert len(row["transfer_speed_m_s"]) == 1
        assert row["speed_margin_m_s"] == pytest.approx(0.1 - row["worst_speed_m_s"])
        assert row["torque_margin_Nm"] == pytest.approx(30.0 - row["max_abs_u_Nm"])
        assert row["controller_ms_median"] <= row["controller_ms_p99"] <= row["controller_ms_max"]
    # The journal and the table hold the same rows.
    assert [r["case_id"] for r in read_rows(smoke_run)] == [r["case_id"] for r in rows]


def test_sigkill_of_the_client_then_resume_gives_the_same_table(
    smoke_run, fmu_path, tmp_path
) -> None:
    out = tmp_path / "killed"
    journal = out / "runs.jsonl"
    process = _start_until_rows(out, fmu_path, tmp_path, 2, "--quiet")
    try:
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        _kill_group(process)
    at_kill = read_journal(journal)
    assert 2 <= len(at_kill) < 8, "the campaign must be killed part-way"
    again = _cli([str(SMOKE), "--out", str(out), "--workers", "2"], fmu_path, tmp_path)
    assert again.returncode == 2 and "--resume" in again.stderr  # no silent overwrite
    resumed = _cli(
        [str(SMOKE), "--out", str(out), "--workers", "2", "--resume"], fmu_path, tmp_path
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"({8 - len(at_kill)} now)" in resumed.stdout
    rows = _table(out)
    assert len({r["case_id"] for r in rows}) == len(rows) == 8
    assert _stable(rows) == _stable(_table(smoke_run))
    assert len(read_journal(journal)) == 8  # nothing ran twice


def test_worker_killed_mid_campaign_loses_nothing(
    smoke_run, fmu_path, tmp_path, monkeypatch
) -> None:
    from distributed import Client, LocalCluster

    monkeypatch.setenv("BRACHIATION_FMU", str(fmu_path))
    killed: dict[str, object] = {}

    def kill_a_busy_worker(row: dict, client) -> None:
        if killed:
            return
        busy = {w: keys for w, keys in client.processing().items() if keys}
        if not busy:
            return
        address, keys = next(iter(busy.items()))
        pid = client.run(os.getpid)[address]
        killed.update(pid=pid, keys=[str(k) for k in keys])
        os.kill(pid, signal.SIGKILL)

    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        summary = run_campaign(
            load_spec(SMOKE),
            tmp_path / "run",
            client=client,
            progress=False,
            on_row=kill_a_busy_worker,
        )
    assert killed, "no worker was busy when the first row came back"
    assert summary.complete and summary.errors == 0
    rows = _table(tmp_path / "run")
    assert _stable(rows) == _stable(_table(smoke_run))
    rerun = [r for r in rows if any(k.endswith(r["case_id"]) for k in killed["keys"])]
    assert rerun and all(not r["worker"].endswith(f":{killed['pid']}") for r in rerun)


def test_sigint_ends_cleanly_with_status_130(fmu_path, tmp_path) -> None:
    out = tmp_path / "run"
    journal = out / "runs.jsonl"
    process = _start_until_rows(out, fmu_path, tmp_path, 1)
    try:
        # As a Ctrl-C at a terminal: the whole process group, workers included.
        os.killpg(process.pid, signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
    finally:
        _kill_group(process)
    assert process.returncode == 130, stderr
    assert "--resume" in stderr.splitlines()[-1]
    assert "Traceback" not in stderr
    text = journal.read_text()
    assert text.endswith("\n") and all(json.loads(line) for line in text.splitlines())


# --------------------------------------------------------------------------- bad specs


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ("[vary]\nnoise_stdd = [0.0, 1e-3]\n", "vary.noise_stdd: unknown key"),
        (
            '[vary]\n"plant.m2" = { factor = "uniform", low = -0.2, high = 1.1 }\n',
            "factor range gives negative values for plant.m2",
        ),
        ("[vary]\ntarget_dx = []\n", "vary.target_dx: empty grid"),
    ],
)
def test_bad_spec_exits_2_with_one_line(edit, message, fmu_path, tmp_path) -> None:
    path = _spec('[base]\npreset = "paper"\n' + edit, tmp_path)
    done = _cli([str(path), "--out", str(tmp_path / "out")], fmu_path, tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and str(path) in lines[0], done.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[campaign]\nsamplez = 3\n", "campaign.samplez: unknown key"),
        ("[campaign]\nsamples = 0\n", "campaign.samples: must be an integer >= 1"),
        ("colour = 1\n", "colour: unknown key"),
        (
            '[vary]\n"plant.m2" = { factor = "gauss", mean = 1, std = 0.1 }\n',
            "vary.plant.m2.factor: unknown distribution 'gauss'",
        ),
        (
            '[vary]\n"plant.m2" = { factor = "uniform", low = 1.1, high = 0.9 }\n',
            "vary.plant.m2: low must be below high",
        ),
        (
            '[vary]\nnoise_std = { value = "log-uniform", low = 0.0, high = 1e-3 }\n',
            "vary.noise_std.low: must be > 0 for log-uniform",
        ),
        (
            '[vary]\n"plant.m2" = { factor = "normal", mean = 1.0, std = -0.1 }\n',
            "vary.plant.m2.std: must be >= 0",
        ),
        ('[vary]\n"plant.m2" = { factor = "uniform", low = 0.9 }\n', "vary.plant.m2.high: missing"),
        (
            '[vary]\n"plant.m2" = { factor = "uniform", low = 0.9, high = 1.1, mean = 1 }\n',
            "vary.plant.m2.mean: not a parameter of uniform",
        ),
        ('[vary]\n"plant.m22" = [1.0]\n', "unknown plant parameter 'm22'"),
        ("[vary]\nplant = { m2 = [1.0, 2.0] }\n", "a table needs factor = ... or value ="),
        (
            '[vary]\nfriction = { factor = "uniform", low = 0.0, high = 3.0 }\n',
            "vary.friction: unknown key",
        ),
        (
            '[vary]\nf = { factor = [1.0], applies_to = ["plant.fv1", "plant.fv9"] }\n',
            "unknown plant parameter 'fv9'",
        ),
        (
            '[vary]\n"plant.fv1" = [0.0]\nf = { factor = [2.0], applies_to = ["plant.fv1"] }\n',
            "plant.fv1 is set by both vary.plant.fv1 and vary.f",
        ),
        (
            "[vary]\ntarget_dx = [1.0, -1.0]\n",
            "case g0-p1-s0: target_dx: must be a finite number > 0",
        ),
        ("[base]\nstop_time = -1.0\n", "base: stop_time: must be a finite number > 0"),
        (
            '[vary]\nnoise_std = { value = "normal", mean = 0.0, std = 1e-3 }\n',
            "vary.noise_std: value range gives invalid values for noise_std",
        ),
        ('[base]\npreset = "nonexistent"\n', "preset: unknown preset 'nonexistent'"),
        ('[[group]]\nname = "a"\n[[group]]\nname = "a"\n', "group[1].name: 'a' is used"),
    ],
)
def test_spec_errors_name_the_key(text, message) -> None:
    with pytest.raises(ConfigError) as info:
        document = tomllib.loads(text)
        document.setdefault("base", {}).setdefault("preset", "paper")
        generate_cases(parse_spec(document, source="x.toml"))
    assert message in str(info.value) and "\n" not in str(info.value)
    assert str(info.value).startswith("x.toml: ")


# --------------------------------------------------------------------------- case generation


def test_cases_depend_on_the_spec_alone(tmp_path) -> None:
    spec = load_spec(SMOKE)
    first = [(c.id, c.inputs, c.document) for c in generate_cases(spec)]
    assert first == [(c.id, c.inputs, c.document) for c in generate_cases(load_spec(SMOKE))]
    # Another process (another hash seed) generates the very same cases.
    code = (
        "import json; from brachiation_cosim.campaign import generate_cases, load_spec; "
        f"print(json.dumps([(c.id, c.inputs, c.document) for c in "
        f"generate_cases(load_spec({str(SMOKE)!r}))]))"
    )
    env = dict(os.environ, PYTHONHASHSEED="12345")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    other = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert json.loads(other.stdout) == json.loads(json.dumps(first))
    # Another seed, other draws.
    document = dict(spec.document, campaign={**spec.document["campaign"], "seed": 8})
    moved = [c.inputs["plant.m2"] for c in generate_cases(parse_spec(document))]
    assert moved != [c.inputs["plant.m2"] for c in generate_cases(spec)]


def test_cases_do_not_depend_on_the_workers(smoke_run) -> None:
    """The same cases whatever runs them: the table of the 2-worker run holds exactly the
    generated inputs (a 1-worker run executes the same list; nothing in it reads the
    cluster)."""
    cases = generate_cases(load_spec(SMOKE))
    rows = _table(smoke_run)
    assert [{n: r[n] for n in c.inputs} for r, c in zip(rows, cases, strict=True)] == [
        c.inputs for c in cases
    ]


def test_draws_shared_across_grid_points_and_stable_under_new_variations() -> None:
    text = """
[campaign]
samples = 3
seed = 11
[base]
preset = "paper"
[vary]
noise_std = [0.0, 1e-3]
"plant.m2" = { factor = "uniform", low = 0.9, high = 1.1 }
friction = { factor = "log-uniform", low = 0.5, high = 2.0, applies_to = ["plant.fv1",
                                                                          "plant.fv3"] }
"""
    cases = generate_cases(parse_spec(tomllib.loads(text)))
    assert len(cases) == 6
    by_id = {c.id: c for c in cases}
    for s in range(3):
        a, b = by_id[f"g0-p0-s{s}"], by_id[f"g0-p1-s{s}"]
        assert a.inputs["plant.m2"] == b.inputs["plant.m2"]  # the same plant at each point
        assert a.document["plant"]["m2"] == pytest.approx(2.0 * a.inputs["plant.m2"])
        friction = a.inputs["friction"]
        assert 0.5 <= friction <= 2.0
        assert (
            a.document["plant"]["fv1"]
            == a.document["plant"]["fv3"]
            == pytest.approx(0.01 * friction)
        )
        assert "fv2" not in a.document["plant"]
    document = tomllib.loads(text)
    document["vary"]["seed"] = {"value": "integer", "low": 0, "high": 9}
    more = generate_cases(parse_spec(document))
    assert [c.inputs["plant.m2"] for c in more] == [c.inputs["plant.m2"] for c in cases]
    assert all(isinstance(c.document["seed"], int) and 0 <= c.document["seed"] <= 9 for c in more)


def test_factor_multiplies_the_controllers_model_and_stop_time_follows_cycles() -> None:
    text = """
[base]
preset = "tuned"
model = { m2 = 2.5 }
[vary]
cycles = [1, 5]
"plant.m2" = { factor = [0.9] }
"""
    cases = generate_cases(parse_spec(tomllib.loads(text)))
    assert [c.document["plant"]["m2"] for c in cases] == [pytest.approx(2.25)] * 2
    # K transfers get K * TRANSFER_TIME_S (6.5 s) unless stop_time is given, as on the
    # command line.
    assert [c.document["stop_time"] for c in cases] == [6.5, 32.5]
    document = tomllib.loads(text)
    document["base"]["stop_time"] = 4.0
    assert {c.document["stop_time"] for c in generate_cases(parse_spec(document))} == {4.0}


def test_truncated_normal_stays_in_its_window() -> None:
    text = """
[campaign]
samples = 50
[base]
preset = "paper"
[vary]
"plant.m1" = { factor = "normal", mean = 1.0, std = 0.2, low = 0.9, high = 1.1 }
"""
    factors = [c.inputs["plant.m1"] for c in generate_cases(parse_spec(tomllib.loads(text)))]
    assert all(0.9 <= f <= 1.1 for f in factors) and len(set(factors)) == 50


def test_fixed_cases_spec_is_the_former_table() -> None:
    cases = generate_cases(load_spec(FIXED))
    assert len(cases) == 24
    plants = {
        (
            c.group_name,
            c.document["cycles"],
            json.dumps(c.document.get("plant", {}), sort_keys=True),
        )
        for c in cases
    }
    assert len(plants) == 24
    by_group: dict[str, list] = {}
    for case in cases:
        by_group.setdefault(case.group_name, []).append(case)
    assert [c.document["cycles"] for c in by_group["nominal"]] == [1, 5]
    m1 = sorted(c.document["plant"]["m1"] for c in by_group["m1"])
    assert m1 == pytest.approx([0.9, 0.9, 1.1, 1.1])
    friction = sorted(c.document["plant"]["fv2"] for c in by_group["friction"])
    assert friction == pytest.approx([0.0, 0.0, 0.03, 0.03])
    lengths = sorted(c.document["plant"]["l"] for c in by_group["l"])
    assert lengths == pytest.approx([0.475, 0.475, 0.525, 0.525])
    noise = by_group["noise 1e-3 rad (seed 0)"]
    assert all(c.document["noise_std"] == 1e-3 and c.document["seed"] == 0 for c in noise)


def test_robustness_spec() -> None:
    """The Monte Carlo spec: 2 presets x 3 spacings x 2 transfer counts x 100 plants."""
    document = tomllib.loads(ROBUSTNESS.read_text())
    cases = generate_cases(parse_spec(document))
    assert len(cases) == 1200
    assert {c.document["preset"] for c in cases} == {"tuned", "grasp_window"}
    for group, dx, low in (("2 l", 1.0, 1.0), ("1.8 l", 0.9, 0.95), ("1.6 l", 0.8, 0.95)):
        mine = [c for c in cases if c.group_name == group]
        assert len(mine) == 400
        assert {c.document["target_dx"] for c in mine} == {dx}
        assert all(low <= c.inputs["plant.l"] <= 1.05 for c in mine)
        assert all(2 * c.document["plant"]["l"] >= dx for c in mine)  # reachable
        assert sorted({c.document["cycles"] for c in mine}) == [1, 5]
        assert len({c.document["seed"] for c in mine}) == 100  # a seed per plant
    for case in cases:
        plant = case.document["plant"]
        assert plant["fv1"] == plant["fv2"] == plant["fv3"]
        assert 0.0 <= plant["fv1"] <= 0.03
        for name, nominal in (("m1", 1.0), ("m2", 2.0), ("m3", 1.0)):
            assert 0.9 * nominal <= plant[name] <= 1.1 * nominal
        assert case.document["noise_std"] == 1e-3 and case.document["noise_rate_std"] == 1e-2


# --------------------------------------------------------------------------- the task, journal


def test_a_run_that_raises_is_a_row_with_its_error(fmu_path, monkeypatch) -> None:
    monkeypatch.setenv("BRACHIATION_FMU", str(fmu_path))
    case = generate_cases(
        parse_spec(
            tomllib.loads(
                '[base]\npreset = "paper"\nstop_time = 0.05\n'
                '[vary]\n"plant.tolerance" = [1e-10, 0.5]\n'
            )
        )
    )
    good, bad = (run_case(c.to_task()) for c in case)
    assert good["error"] == "" and good["success"] is False
    # The FMU refuses the tolerance (fmpy raises on fmi2SetReal's error status).
    assert "fmi2SetReal" in bad["error"] and bad["success"] is False
    assert bad["reason"] == "error" and bad["plant.tolerance"] == 0.5

    import brachiation_cosim.run as run_module

    def broken(config, out_dir=None, **kwargs):
        raise RuntimeError("the controller gave up")

    monkeypatch.setattr(run_module, "execute", broken)
    row = run_case(case[0].to_task())
    assert row["error"] == "RuntimeError: the controller gave up"
    assert row["case_id"] == "g0-p0-s0" and row["target_dx_m"] == pytest.approx(1.0)


def test_journal_ignores_a_cut_last_line_and_rejects_damage(tmp_path) -> None:
    path = tmp_path / "runs.jsonl"
    rows = [{"case_id": f"g0-p0-s{i}", "group_index": 0, "point": 0, "sample": i} for i in range(3)]
    text = "".join(json.dumps(r) + "\n" for r in rows)
    path.write_text(text + '{"case_id": "g0-p0-s3", "gro')
    assert read_journal(path) == rows
    read_journal(path, repair=True)
    assert path.read_text() == text
    path.write_text(text + '{"case_id": "g0-p0-s3"}')  # complete JSON, newline missing
    assert read_journal(path) == rows
    path.write_text(json.dumps(rows[0]) + "\n{oops\n" + json.dumps(rows[1]) + "\n")
    with pytest.raises(ConfigError, match="line 2 is not a complete row"):
        read_journal(path)


def test_table_has_one_row_per_case_and_one_type_per_column(tmp_path) -> None:
    rows = [
        {
            "case_id": "g0-p1-s0",
            "group_index": 0,
            "point": 1,
            "sample": 0,
            "target_dx": 0.9,
            "speeds": [0.05, 0.06],
            "name": "a",
            "error": "",
        },
        {
            "case_id": "g0-p0-s0",
            "group_index": 0,
            "point": 0,
            "sample": 0,
            "target_dx": 1,
            "speeds": [],
            "name": 3,
            "error": "x",
        },
    ]
    write_table(rows + [dict(rows[0], error="duplicate")], tmp_path)
    table = pq.read_table(tmp_path / "runs.parquet")
    assert table.column("case_id").to_pylist() == ["g0-p0-s0", "g0-p1-s0"]
    assert table.column("target_dx").to_pylist() == [1.0, 0.9]
    assert table.column("speeds").to_pylist() == [[], [0.05, 0.06]]
    assert table.column("name").to_pylist() == ["3", "a"]
    assert table.column("error").to_pylist() == ["x", ""]  # the first row of a case counts
    assert (tmp_path / "runs.csv").read_text().splitlines()[0].startswith("case_id,")


def test_resume_with_another_spec_is_refused(smoke_run, tmp_path) -> None:
    out = tmp_path / "copy"
    shutil.copytree(smoke_run, out)
    document = load_spec(SMOKE).document
    document = dict(document, campaign={**document["campaign"], "seed": 99})
    with pytest.raises(ConfigError, match="was started with another spec"):
        run_campaign(parse_spec(document), out, resume=True, progress=False)


# --------------------------------------------------------------------------- report


def _hand_wilson(k: int, n: int) -> tuple[float, float]:
    z = 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


def test_wilson_interval_known_values() -> None:
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    from scipy.stats import binomtest

    for k, n in ((95, 100), (1, 3), (570, 600), (0, 1), (47, 50)):
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_report_renders_with_the_wilson_numbers(smoke_run, tmp_path) -> None:
    out = tmp_path / "copy"
    shutil.copytree(smoke_run, out)
    for name in ("report.md", "report.html"):
        (out / name).unlink()
    paths = write_report(out)
    html = paths["html"].read_text()
    md = paths["md"].read_text()
    rows = _table(out)
    single = [r for r in rows if r["cycles_requested"] == 1]
    k, n = sum(r["success"] for r in single), len(single)
    low, high = _hand_wilson(k, n)
    text = f"{k}/{n} = {100 * k / n:.1f} % [{100 * low:.1f}, {100 * high:.1f}]"
    assert text in html and text in md
    assert rate_text(k, n) == text
    # Self-contained: figures inline, nothing fetched.
    assert html.count("data:image/png;base64,") >= 2
    assert "http://" not in html and "https://" not in html and "<link" not in html
    assert "<script" not in html
    assert "Slowest runs" in html and "Failed runs (4)" in html
    assert (out / "figures" / "margins.png").stat().st_size > 0
    # --report-only regenerates it from the directory.
    (out / "report.html").unlink()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "brachiation_cosim.cli",
            "campaign",
            str(SMOKE),
            "--out",
            str(out),
            "--report-only",
        ],
        env=_env(Path("unused")),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert text in (out / "report.html").read_text()


# --------------------------------------------------------------------------- caches


def test_concurrent_first_use_of_the_caches_is_safe(tmp_path) -> None:
    """4 processes start at once on an empty cache: each builds or finds the FMU and the C
    kernels; all succeed and the cache ends with one valid file of each."""
    env = {k: v for k, v in os.environ.items() if k != "BRACHIATION_FMU"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    code = """
import numpy as np
from fmpy import read_model_description
from brachiation_cosim import native
from brachiation_cosim.fmu import default_fmu_path
from brachiation_cosim.model import RobotParameters
path = default_fmu_path()
assert read_model_description(str(path)).coSimulation is not None
assert native.available(), native.unavailable_reason()
native.gripper_output_map(np.zeros((6, 1)), RobotParameters())
print(path, native.library_path())
"""
    processes = [
        subprocess.Popen(
            [sys.executable, "-c", code],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(4)
    ]
    outputs = [p.communicate(timeout=600) for p in processes]
    for process, (_, stderr) in zip(processes, outputs, strict=True):
        assert process.returncode == 0, stderr
    assert len({stdout for stdout, _ in outputs}) == 1
    files = sorted(p.name for p in (tmp_path / "brachiation-cosim").iterdir())
    assert len(files) == 2, files
    assert files[0].startswith("BrachiationRobot-") and files[0].endswith(".fmu")
    assert files[1].startswith("brachiation-native-")
    import ctypes
    import zipfile

    with zipfile.ZipFile(tmp_path / "brachiation-cosim" / files[0]) as archive:
        assert archive.testzip() is None
    library = ctypes.CDLL(str(tmp_path / "brachiation-cosim" / files[1]))
    assert library.bc_gripper_output_map is not None


def test_energy_ratio_of_a_run_and_its_report_table(fmu_path, monkeypatch) -> None:
    """A run with ``energy_reference = true`` carries the plant's least energy and the first
    transfer's energy over it; the report's energy table shows them. The nominal grasp at
    1.8 l without noise closes at ~0.06 m/s, 1-2 mm from its target (a margin of ~0.04
    m/s), so the row is a success with a transfer energy."""
    from brachiation_cosim.campaign.report import _energy_table

    monkeypatch.setenv("BRACHIATION_FMU", str(fmu_path))
    (case,) = generate_cases(
        parse_spec(
            tomllib.loads(
                '[base]\npreset = "grasp_window"\ncycles = 1\ntarget_dx = 0.9\n'
                "stop_on_failure = true\nenergy_reference = true\n"
                '[vary]\n"plant.m2" = [2.0]\n'
            )
        )
    )
    row = run_case(case.to_task())
    assert row["error"] == "" and row["success"] is True
    reference = row["energy_reference_J"]
    assert math.isfinite(reference) and reference > 0.0
    assert row["energy_ratio"] == pytest.approx(row["transfer_energy_J"][0] / reference)
    failed = {**row, "success": False}
    table = _energy_table([
        ("1.8 l", [row, failed]), ("no reference", [{"success": True, "energy_ratio": None}])
    ])
    assert [cells[0] for cells in table["rows"]] == ["1.8 l"]
    assert table["rows"][0][1] == "1"
    assert table["rows"][0][4].startswith(f"{row['energy_ratio']:.3g} [")
    assert _energy_table([("failed", [failed])]) is None


def test_a_run_whose_grasps_all_passed_fails_only_by_its_bounds():
    from brachiation_cosim.campaign.runner import _reason

    grasp = {"index": 1, "success": True, "target_distance_m": 0.002, "gripper_speed_m_s": 0.05}
    metrics = {
        "success": False,
        "success_criterion": {"distance_m": 0.01, "speed_m_s": 0.1},
        "grasps": [dict(grasp, index=k) for k in range(1, 6)],
        "torque_violations": 0,
        "joint_violations": 17,
    }
    assert _reason(metrics, 5) == "joints beyond +-pi in 17 samples"
    # One grasp short: that one is named.
    metrics["grasps"] = metrics["grasps"][:4]
    assert _reason(metrics, 5) == "transfer 5: no grasp; joints beyond +-pi in 17 samples"
