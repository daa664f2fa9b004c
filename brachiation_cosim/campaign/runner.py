"""Running a campaign on Dask: one task per case, a journal of finished rows, the table.

Files in the campaign directory:

``spec.json`` (+ ``spec.toml``)
    The spec the campaign was started with (``--resume`` refuses another one).
``campaign.json``
    Name, the spec's SHA-256, the number of cases.
``runs.jsonl``
    The journal: one JSON object per finished case, appended (flushed and fsync'd) as soon
    as the case finishes. It is the campaign's record; everything else is made from it.
``runs.parquet``, ``runs.csv``
    The table, one row per case in case order, rewritten from the journal periodically and
    at the end (lists stay lists in Parquet; in the CSV they are JSON text).

The task (:func:`run_case`) is a pure function of the case: a run that raises is a row with
``error`` set, not a lost campaign. A worker process that dies mid-run has its task re-run on
another worker by the scheduler (up to ``distributed.scheduler.allowed-failures`` times; a
case that kills that many workers becomes an error row).
"""

from __future__ import annotations

import datetime
import json
import logging
import math
import os
import socket
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from ..errors import BrachiationError, ConfigError
from .spec import CampaignSpec, Case, generate_cases, parse_spec

__all__ = [
    "CampaignSummary",
    "JOURNAL",
    "TABLE",
    "read_journal",
    "read_rows",
    "run_campaign",
    "run_case",
    "write_table",
]

JOURNAL = "runs.jsonl"
TABLE = "runs.parquet"
TABLE_CSV = "runs.csv"
SPEC_JSON = "spec.json"
SPEC_TOML = "spec.toml"
META = "campaign.json"
#: The table is rewritten from the rows at most this often while the campaign runs, s.
TABLE_INTERVAL_S = 30.0
#: Without a terminal, a progress line is printed each time this fraction more is done.
PROGRESS_STEP = 0.05
#: A failed transfer whose gripper closed farther than this from its target is a miss, m.
MISS_DISTANCE_M = 0.1
#: Environment of LocalCluster workers: one BLAS/OpenMP thread per worker process, so that
#: N single-threaded workers use N cores and do not oversubscribe them.
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: Columns every row has, after the case's own (id, group, inputs): see docs/campaigns.md.
OUTCOME_COLUMNS = (
    "success",
    "grasps_ok",
    "within_limits",
    "reason",
    "cycles_requested",
    "transfers",
    "transfer_distance_m",
    "transfer_speed_m_s",
    "transfer_energy_J",
    "worst_distance_m",
    "worst_speed_m_s",
    "distance_margin_m",
    "speed_margin_m_s",
    "torque_margin_Nm",
    "max_abs_u_Nm",
    "torque_violations",
    "joint_violations",
    "max_abs_theta_rad",
    "energy_input_J",
    "energy_reference_J",
    "energy_ratio",
    "controller_ms_median",
    "controller_ms_p99",
    "controller_ms_max",
    "deadline_misses",
    "qp_failures",
    "fallbacks",
    "simulated_time_s",
    "run_wall_time_s",
    "target_dx_m",
    "wall_time_s",
    "worker",
    "error",
    "document",
)


# --------------------------------------------------------------------------- the task

_threads_limited = False


def _limit_threads() -> None:
    """One BLAS/OpenMP thread in this process (also on clusters whose env we don't set)."""
    global _threads_limited
    if not _threads_limited:
        from threadpoolctl import threadpool_limits

        # Kept for the life of the worker process: BLAS is loaded with numpy, before any task.
        threadpool_limits(limits=1)
        _threads_limited = True


def _number(value: float) -> float | None:
    """A finite float, or None (a run without samples has no latency)."""
    return float(value) if math.isfinite(value) else None


def _worst(values: list[float], wanted: int) -> float | None:
    if wanted > 0:
        return max(values[:wanted]) if len(values) >= wanted else None
    return None


def _reason(metrics: dict[str, Any], wanted: int) -> str:
    """Why a run failed, in a few words ('' when it succeeded)."""
    criterion = metrics["success_criterion"]
    d_ok, v_ok = criterion["distance_m"], criterion["speed_m_s"]
    reasons = []
    if not metrics["success"]:
        grasps = metrics["grasps"]
        if wanted > 0:
            for grasp in grasps[:wanted]:
                if grasp["success"]:
                    continue
                d, v = grasp["target_distance_m"], grasp["gripper_speed_m_s"]
                if d > MISS_DISTANCE_M:
                    what = f"miss ({d:.3g} m from the target)"
                elif d > d_ok:
                    what = f"off target ({d * 1e3:.1f} mm)"
                else:
                    what = f"too fast ({v:.3f} m/s)"
                reasons.append(f"transfer {grasp['index']}: {what}")
                break
            else:
                # Every grasp made was good: either one is missing, or only a bound failed.
                if len(grasps) < wanted:
                    reasons.append(f"transfer {len(grasps) + 1}: no grasp")
        else:
            reasons.append(
                f"never within {d_ok:g} m at <= {v_ok:g} m/s (closest "
                f"{metrics['min_target_distance_m']:.3g} m at "
                f"{metrics['gripper_speed_at_min_m_s']:.3g} m/s)"
            )
    if metrics["torque_violations"]:
        reasons.append(f"|u| above tau_max in {metrics['torque_violations']} samples")
    if metrics["joint_violations"]:
        reasons.append(f"joints beyond +-pi in {metrics['joint_violations']} samples")
    return "; ".join(reasons)


def outcome_columns(config: Any, result: Any, metrics: dict[str, Any]) -> dict[str, Any]:
    """The outcome of one run as row columns (numbers from compute_metrics' dict).

    ``success`` is the project's criterion of a transfer: every requested grasp within
    ``success_distance_m`` of its target at <= ``success_speed_m_s`` (``grasps_ok``, the
    metrics' own ``success``), and ``|u| <= tau_max`` and the joints within +-pi throughout
    (``within_limits``).
    """
    wanted = int(config.cycles)
    grasps = metrics["grasps"]
    distances = [float(g["target_distance_m"]) for g in grasps]
    speeds = [float(g["gripper_speed_m_s"]) for g in grasps]
    energies = [float(g["energy_input_J"]) for g in grasps]
    if wanted > 0:
        worst_d, worst_v = _worst(distances, wanted), _worst(speeds, wanted)
    else:  # no grasp requested: the closest approach to the target
        worst_d = float(metrics["min_target_distance_m"])
        worst_v = float(metrics["gripper_speed_at_min_m_s"])
    criterion = metrics["success_criterion"]
    within = metrics["torque_violations"] == 0 and metrics["joint_violations"] == 0
    step_ms = metrics["controller_step_ms"]
    reference = metrics.get("energy_reference_J")
    reference = None if reference is None else _number(float(reference))
    columns: dict[str, Any] = {
        "success": bool(metrics["success"] and within),
        "grasps_ok": bool(metrics["success"]),
        "within_limits": bool(within),
        "reason": _reason(metrics, wanted),
        "cycles_requested": wanted,
        "transfers": len(grasps),
        "transfer_distance_m": distances,
        "transfer_speed_m_s": speeds,
        "transfer_energy_J": energies,
        "worst_distance_m": worst_d,
        "worst_speed_m_s": worst_v,
        "distance_margin_m": None if worst_d is None else criterion["distance_m"] - worst_d,
        "speed_margin_m_s": None if worst_v is None else criterion["speed_m_s"] - worst_v,
        "torque_margin_Nm": float(metrics["tau_max_Nm"]) - float(metrics["max_abs_u_Nm"]),
        "max_abs_u_Nm": float(metrics["max_abs_u_Nm"]),
        "torque_violations": int(metrics["torque_violations"]),
        "joint_violations": int(metrics["joint_violations"]),
        "max_abs_theta_rad": float(metrics["max_abs_theta_rad"]),
        "energy_input_J": float(metrics["energy_input_J"]),
        # The least energy of the first transfer for the plant (``energy_reference = true``),
        # and the first transfer's energy over it.
        "energy_reference_J": reference,
        "energy_ratio": (
            energies[0] / reference if reference and energies and math.isfinite(reference)
            else None
        ),
        "controller_ms_median": _number(step_ms["p50"]),
        "controller_ms_p99": _number(step_ms["p99"]),
        "controller_ms_max": _number(step_ms["max"]),
        "deadline_misses": int(metrics["deadline_misses"]),
        "qp_failures": int(metrics["qp_failures"]),
        "fallbacks": int(metrics["fallbacks"]),
        "simulated_time_s": float(metrics["simulated_time_s"]),
        "run_wall_time_s": float(metrics["wall_time_s"]),
        "target_dx_m": float(metrics["target_dx_m"]),
    }
    for name, value in metrics["plant_parameters"].items():
        columns[f"plant_value.{name}"] = float(value)
    return columns


def _case_columns(task: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {
        "case_id": task["case_id"],
        "group": task["group"],
        "group_index": task["group_index"],
        "point": task["point"],
        "sample": task["sample"],
    }
    row.update(task["inputs"])
    return row


def run_case(task: dict[str, Any]) -> dict[str, Any]:
    """Run one case (the Dask task): case -> row. Never raises for a failing run.

    Parameters
    ----------
    task : dict
        :meth:`Case.to_task` (the run document and the case's identity).

    Returns
    -------
    dict
        The row: the case's columns, then :data:`OUTCOME_COLUMNS` and ``plant_value.NAME``
        for each plant parameter; ``error`` is ``""`` or ``"Type: message"``.
    """
    from ..config import resolve_config
    from ..run import execute

    started = time.perf_counter()
    _limit_threads()
    row = _case_columns(task)
    row.update(dict.fromkeys(OUTCOME_COLUMNS))
    row["document"] = json.dumps(task["document"], sort_keys=True)
    try:
        config = resolve_config(task["document"], source=f"case {task['case_id']}")
        # Known before the run, so that a run that raises still has its spacing and cycles.
        row["target_dx_m"] = float(config.target_distance)
        row["cycles_requested"] = int(config.cycles)
        result, metrics = execute(config)
        row.update(outcome_columns(config, result, metrics))
        row["error"] = ""
    except Exception as exc:  # noqa: BLE001 - a failing run is a result, not a lost campaign
        message = " ".join(str(exc).split())
        row.update(success=False, grasps_ok=False, reason="error")
        row["error"] = f"{type(exc).__name__}: {message}" if message else type(exc).__name__
    row["wall_time_s"] = time.perf_counter() - started
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def _noop(value: int) -> int:
    """A task that does nothing (the benchmark's measure of the scheduler's overhead)."""
    return value


# --------------------------------------------------------------------------- journal, table


def _plain(value: Any) -> Any:
    """JSON-ready: numpy scalars to Python, non-finite floats to null."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


class Journal:
    """``runs.jsonl``, appended one complete line per row (flushed and fsync'd)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: TextIO | None = path.open("a", encoding="utf-8")

    def append(self, row: dict[str, Any]) -> None:
        assert self._file is not None
        self._file.write(json.dumps(_plain(row), allow_nan=False) + "\n")
        self._file.flush()
        # fsync: a row reported done survives a crash of the machine, not only of us.
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_journal(path: str | Path, *, repair: bool = False) -> list[dict[str, Any]]:
    """The rows of a journal; a truncated last line (a killed writer) is ignored.

    Parameters
    ----------
    path : path
        ``runs.jsonl``.
    repair : bool
        Cut the file after its last complete line, so that appending goes on cleanly.

    Raises
    ------
    ConfigError
        A damaged line before the last one (one line naming the file and the line).
    """
    path = Path(path)
    if not path.is_file():
        return []
    data = path.read_bytes()
    # Every row is written as one line ending in its newline, so a write cut short by a kill
    # is the text after the last newline; a damaged line before it is not ours to guess.
    *complete, tail = data.split(b"\n")
    rows: list[dict[str, Any]] = []
    for number, line in enumerate(complete, 1):
        try:
            row = json.loads(line)
        except ValueError:
            row = None
        if not isinstance(row, dict) or "case_id" not in row:
            raise ConfigError(f"{path}: line {number} is not a complete row (damaged journal)")
        rows.append(row)
    if repair and tail:
        with path.open("r+b") as handle:
            handle.truncate(len(data) - len(tail))
    return rows


def _unique(rows: Iterable[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    by_id: dict[str, dict[str, Any]] = {}
    for row in rows:
        by_id.setdefault(row["case_id"], row)  # the first finished row of a case counts
    return by_id


def _ordered(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    return sorted(_unique(rows).values(), key=lambda r: (r["group_index"], r["point"], r["sample"]))


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    names: dict[str, None] = {}
    for row in rows:
        for key in row:
            names.setdefault(key, None)
    return list(names)


def _column_values(rows: list[dict[str, Any]], name: str) -> list[Any]:
    values = [row.get(name) for row in rows]
    present = [v for v in values if v is not None]
    numbers = [v for v in present if isinstance(v, int | float) and not isinstance(v, bool)]
    # A grid such as [1, 0.9] gives ints and floats: one float column.
    if numbers and len(numbers) == len(present) and any(isinstance(v, float) for v in numbers):
        values = [None if v is None else float(v) for v in values]
    elif len({type(v) for v in present}) > 1 and len(numbers) != len(present):
        # Mixed kinds (a grid of numbers and names): text, so that Parquet gets one type.
        values = [v if v is None or isinstance(v, str) else json.dumps(v) for v in values]
    return values


def write_table(rows: Iterable[dict[str, Any]], out_dir: str | Path) -> list[Path]:
    """``runs.parquet`` and ``runs.csv`` from rows (one per case, in case order; atomic)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out_dir = Path(out_dir)
    ordered = _ordered(rows)
    names = _columns(ordered)
    arrays = {name: _column_values(ordered, name) for name in names}
    table = pa.table({name: pa.array(values) for name, values in arrays.items()})
    written = []
    parquet = out_dir / TABLE
    partial = parquet.with_name(f".{TABLE}.partial")
    pq.write_table(table, partial)
    os.replace(partial, parquet)
    written.append(parquet)
    import csv

    csv_path = out_dir / TABLE_CSV
    partial = csv_path.with_name(f".{TABLE_CSV}.partial")
    with partial.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        for index in range(len(ordered)):
            cells = []
            for name in names:
                value = arrays[name][index]
                if value is None:
                    cells.append("")
                elif isinstance(value, list | dict):
                    cells.append(json.dumps(value))
                elif isinstance(value, float):
                    cells.append(repr(value))
                else:
                    cells.append(str(value))
            writer.writerow(cells)
    os.replace(partial, csv_path)
    written.append(csv_path)
    return written


def read_rows(out_dir: str | Path) -> list[dict[str, Any]]:
    """The campaign's rows (from the journal), one per case, in case order."""
    return _ordered(read_journal(Path(out_dir) / JOURNAL))


# --------------------------------------------------------------------------- progress


class Progress:
    """Runs done/total, failures, estimated time left, on stderr.

    On a terminal a single line is rewritten; otherwise a plain line is printed each time
    another :data:`PROGRESS_STEP` of the campaign is done.
    """

    def __init__(self, total: int, done: int, stream: TextIO | None = None) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.start_done, self.done = total, done, done
        self.failed = self.errors = 0
        self.started = time.perf_counter()
        self._next = done / total + PROGRESS_STEP if total else 1.0

    def line(self) -> str:
        elapsed = time.perf_counter() - self.started
        new = self.done - self.start_done
        left = self.total - self.done
        if new and left:
            eta = elapsed / new * left
            eta_text = f"~{eta / 60:.1f} min left" if eta >= 90 else f"~{eta:.0f} s left"
        else:
            eta_text = "estimating" if left else f"{elapsed:.0f} s"
        errors = f" ({self.errors} errors)" if self.errors else ""
        return f"campaign: {self.done}/{self.total} runs, {self.failed} failed{errors}, {eta_text}"

    def update(self, row: dict[str, Any]) -> None:
        self.done += 1
        self.failed += 0 if row.get("success") else 1
        self.errors += 1 if row.get("error") else 0
        if self.tty:
            self.stream.write("\r" + self.line().ljust(72))
            self.stream.flush()
        elif self.done / self.total >= self._next - 1e-12 or self.done == self.total:
            print(self.line(), file=self.stream, flush=True)
            while self._next <= self.done / self.total + 1e-12:
                self._next += PROGRESS_STEP

    def finish(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


# --------------------------------------------------------------------------- the campaign


@dataclass
class CampaignSummary:
    """What a finished (or interrupted) campaign left in its directory."""

    out_dir: Path
    cases: int
    done: int
    succeeded: int
    errors: int
    ran_now: int
    interrupted: bool = False

    @property
    def complete(self) -> bool:
        return self.done == self.cases


class ClusterError(BrachiationError, RuntimeError):
    """The cluster failed under the campaign (not a run: those are rows); resumable."""


class CampaignInterrupted(KeyboardInterrupt):
    """Ctrl-C during a campaign: the journal is intact; ``summary`` says how far it got."""

    def __init__(self, summary: CampaignSummary) -> None:
        super().__init__("campaign interrupted")
        self.summary = summary


def _package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("brachiation-cosim")
    except PackageNotFoundError:  # a checkout on sys.path, not installed
        return "unknown"


def _meta(spec: CampaignSpec, cases: list[Case]) -> dict[str, Any]:
    return {
        "name": spec.name,
        "spec_sha256": spec.hash,
        "spec_source": spec.source,
        "cases": len(cases),
        "groups": [g.name for g in spec.groups],
        "varied": spec.varied,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "package_version": _package_version(),
    }


def _prepare(
    spec: CampaignSpec, cases: list[Case], out_dir: Path, resume: bool
) -> list[dict[str, Any]]:
    """Check or set up the directory; return the rows already done (resume)."""
    journal = out_dir / JOURNAL
    meta_path = out_dir / META
    if resume and meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{meta_path}: cannot read ({exc})") from None
        if meta.get("spec_sha256") != spec.hash:
            raise ConfigError(
                f"--resume: {out_dir} was started with another spec (its copy: "
                f"{out_dir / SPEC_JSON}); use the same spec or another --out"
            )
        rows = read_journal(journal, repair=True)
        known = {c.id for c in cases}
        stray = [r["case_id"] for r in rows if r["case_id"] not in known]
        if stray:
            raise ConfigError(f"--resume: {journal} has case {stray[0]!r} that the spec lacks")
        return list(_unique(rows).values())
    if journal.is_file() and journal.stat().st_size > 0:
        raise ConfigError(
            f"--out {out_dir}: holds a campaign already ({JOURNAL}); add --resume to finish "
            "it, or choose another directory"
        )
    if resume and journal.is_file() and not meta_path.is_file():
        raise ConfigError(f"--resume: {out_dir} has no {META}")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / SPEC_JSON).write_text(
        json.dumps(spec.document, indent=2, sort_keys=True, default=str) + "\n", encoding="utf-8"
    )
    if spec.source and Path(spec.source).is_file():
        (out_dir / SPEC_TOML).write_text(
            Path(spec.source).read_text(encoding="utf-8"), encoding="utf-8"
        )
    meta_path.write_text(json.dumps(_meta(spec, cases), indent=2) + "\n", encoding="utf-8")
    journal.touch()
    return []


def _warm_caches() -> None:
    """Build the FMU and the C kernels here once, before the local workers start.

    Concurrent first use is safe (both caches write a temporary file and rename it into
    place), but N workers would each compile the same files at once.
    """
    from .. import native
    from ..fmu import default_fmu_path

    default_fmu_path()
    native.available()


def open_client(workers: int | None = None, scheduler: str | None = None):
    """A Dask client: on ``scheduler`` if given, else on a new LocalCluster.

    Returns
    -------
    (Client, LocalCluster or None)
        Close both when done (the cluster is None for an external scheduler).
    """
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {workers}")
    _warm_caches()
    environ = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **WORKER_ENV}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            # No fixed port: several campaigns (or a notebook's cluster) may run at once.
            dashboard_address=":0",
            # Task errors reach the client as exceptions (rows with their error); what the
            # workers would log besides is the noise of a teardown after Ctrl-C.
            silence_logs=logging.CRITICAL,
        )
    client = Client(cluster)
    return client, cluster


def _close(client: Any, cluster: Any) -> None:
    for thing in (client, cluster):
        if thing is not None:
            try:
                thing.close()
            except Exception:  # noqa: BLE001 - shutting down after an interrupt: best effort
                pass


def run_campaign(
    spec: CampaignSpec,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    resume: bool = False,
    progress: bool = True,
    on_row: Callable[[dict[str, Any], Any], None] | None = None,
    cases: list[Case] | None = None,
) -> CampaignSummary:
    """Run (or finish) a campaign into ``out_dir``; the table and the journal are written.

    Parameters
    ----------
    spec : CampaignSpec
        From :func:`~brachiation_cosim.campaign.spec.load_spec`.
    out_dir : path
        The campaign directory.
    workers : int, optional
        Worker processes of the LocalCluster (default: the number of cores).
    scheduler : str, optional
        Address of an existing Dask scheduler (instead of a LocalCluster).
    client : distributed.Client, optional
        An open client to use (neither created nor closed here).
    resume : bool
        Finish the campaign in ``out_dir`` (skip the cases its journal has).
    progress : bool
        Progress on stderr.
    on_row : callable, optional
        ``on_row(row, client)`` after each row is journaled (tests use it).
    cases : list of Case, optional
        The spec's cases if already generated.

    Raises
    ------
    ConfigError
        Bad spec or case, a directory holding another campaign, a scheduler not reachable.
    CampaignInterrupted
        On Ctrl-C, after closing the journal and the cluster.
    """
    from distributed import KilledWorker, as_completed

    out_dir = Path(out_dir)
    cases = generate_cases(spec) if cases is None else cases
    finished = _prepare(spec, cases, out_dir, resume)
    done_ids = {row["case_id"] for row in finished}
    todo = [case for case in cases if case.id not in done_ids]
    rows = list(finished)
    counts = {"ran": 0}
    bar = Progress(len(cases), len(finished)) if progress else None
    journal = Journal(out_dir / JOURNAL)
    own = client is None
    cluster = None
    interrupted = False
    futures: dict[Any, Case] = {}
    try:
        if todo:
            if own:
                client, cluster = open_client(workers, scheduler)
                if cluster is not None:  # our own workers only, not those of a user's cluster
                    from ._plugin import IgnoreInterrupts

                    client.register_plugin(IgnoreInterrupts())
            token = spec.hash[:10]
            futures.update(
                {
                    client.submit(
                        run_case, case.to_task(), key=f"brachiation-{token}-{case.id}", pure=False
                    ): case
                    for case in todo
                }
            )
            last_table = time.perf_counter()
            for future in as_completed(list(futures)):
                case = futures.pop(future)
                try:
                    row = future.result()
                except KilledWorker as exc:
                    # The case took down every worker it was tried on (e.g. a crash in C):
                    # that is its result.
                    row = _case_columns(case.to_task())
                    row.update(dict.fromkeys(OUTCOME_COLUMNS))
                    row.update(
                        success=False,
                        grasps_ok=False,
                        reason="error",
                        error=f"KilledWorker: {' '.join(str(exc).split())}",
                        document=json.dumps(case.document, sort_keys=True),
                    )
                except Exception as exc:  # the scheduler went away, a task was cancelled...
                    raise ClusterError(
                        f"the cluster failed ({type(exc).__name__}: {exc}); the finished runs "
                        f"are in {out_dir / JOURNAL}: finish with --resume"
                    ) from None
                journal.append(row)
                rows.append(row)
                counts["ran"] += 1
                if bar is not None:
                    bar.update(row)
                if on_row is not None:
                    on_row(row, client)
                if time.perf_counter() - last_table > TABLE_INTERVAL_S:
                    write_table(rows, out_dir)
                    last_table = time.perf_counter()
    except KeyboardInterrupt:
        interrupted = True
        # Tearing the cluster down mid-run makes the client's event loop log the callbacks
        # that the interrupt cut short (tracebacks from tornado and distributed, seen on a
        # loaded machine); the summary below says what happened, in one line.
        for name in ("tornado", "distributed", "asyncio"):
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        if not own and futures:  # a client we were lent: leave nothing running on it
            client.cancel(list(futures))
    finally:
        journal.close()
        if bar is not None:
            bar.finish()
        if own:
            _close(client, cluster)
    if not interrupted:
        rows = read_journal(out_dir / JOURNAL)  # the table is made from the record
    unique = _unique(rows)
    if unique:
        write_table(unique.values(), out_dir)
    summary = CampaignSummary(
        out_dir=out_dir,
        cases=len(cases),
        done=len(unique),
        succeeded=sum(1 for r in unique.values() if r.get("success")),
        errors=sum(1 for r in unique.values() if r.get("error")),
        ran_now=counts["ran"],
        interrupted=interrupted,
    )
    if interrupted:
        raise CampaignInterrupted(summary)
    return summary


def spec_of(out_dir: str | Path) -> CampaignSpec:
    """The spec a campaign directory was started with (structure only)."""
    path = Path(out_dir) / SPEC_JSON
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None
    meta_path = Path(out_dir) / META
    name = "campaign"
    if meta_path.is_file():
        name = json.loads(meta_path.read_text(encoding="utf-8")).get("name", name)
    return parse_spec(document, source=str(path), default_name=name)
