"""A new attempt's plan computed beside the loop, in a planner process.

After a miss the ``grasp_window`` controller plans a new swing during ``replan_lead`` (0.3 s)
while the loop applies the first torques of the plan's guess (:class:`.grasp_window._Replan`).
With ``replan_worker = "loop"`` the loop runs the line search itself, two iterations a sample
once its torque is out; each such sample takes ~1.5-2.5 ms on this project's 2-core machine.
With ``replan_worker = "process"`` a planner process runs the same line search, to the same
number of iterations, and the loop's samples during the lead only filter and apply the
guess's torques.

Why a process and not a thread: the line search is Python around C kernels and ProxSuite, and
a thread holding the GIL for it doubled the loop's own step time (0.67 to 1.27 ms median,
0.93 ms with a 0.1 ms switch interval; measured). One planner process serves every controller
of a Python process (:func:`shared_planner`); it is started when a controller that uses it is
made, and a lead's time counts from when it is ready, so its start-up (importing numpy,
ProxSuite and the kernels, ~0.3 s) never shortens a plan, as a robot would start its planner
before the run.

Time. The co-simulation runs faster than real time: a lead of 0.3 s passes in a few
milliseconds of the loop's wall time. The planner is given the lead's real time: at the new
swing's start the loop takes the plan the planner has published by then, waiting until the
planner is done or ``replan_lead`` of wall time has passed since the plan was asked for
(counted from when the planner was ready to take it). A real loop would have slept through
its samples meanwhile, so that wait is not computing time: it is not in the sample's
``controller_time_s``. A planner that is slower than the lead therefore truncates the plan
(the best of the line search so far, at least the guess itself) and never delays a sample.
``replan_iteration_delay_s`` makes the planner that slow on purpose (tests).
"""

from __future__ import annotations

import atexit
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..model import RobotParameters
from .grasp_window_problem import _LineSearch, _SwingProblem
from .grasp_window_settings import GraspWindowSettings

__all__ = ["PlanJob", "PlannerProcess", "plan", "shared_planner"]

#: How long the loop waits for a planner process to start before it gives up, s.
START_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class PlanJob:
    """One new attempt's plan: its problem, where it starts and how far to take it."""

    problem: _SwingProblem  # pickled without its QPs: the planner makes its own
    start: NDArray  # the state the swing starts from, shape (6,)
    guess: NDArray  # the first guess of the swing's torques, N m
    iterations: int  # line-search iterations at most


def plan(job: PlanJob, publish: Callable[[int, NDArray, bool], bool]) -> None:
    """Run the line search of ``job``: ``publish(iterations, torques, done)`` after each
    iteration that kept a better plan and once at the end; it returns False to stop early.

    The iterations are those the loop would run (:meth:`.grasp_window._Replan.iterate`):
    the same search from the same guess, blocked like the online step, so the plan equals
    the loop's own to rounding.
    """
    search = _LineSearch(job.problem, job.start, job.guess, blocked=True)
    delay = job.problem.settings.replan_iteration_delay_s  # slow on purpose (tests)
    done = 0
    for _ in range(job.iterations):
        if delay > 0.0:
            time.sleep(delay)
        before = search.torques
        running = search.iterate()
        if running:
            done += 1
        if search.torques is not before and not publish(done, search.torques, False):
            return
        if not running:
            break
    publish(done, search.torques, True)


class PlannerProcess:
    """A planner process and the loop's end of its connection.

    :meth:`submit` asks for a plan, :meth:`collect` takes it (see the module docstring for
    the time it allows). A later :meth:`submit` replaces an earlier job.
    """

    def __init__(self) -> None:
        parent, child = socket.socketpair()
        package_root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [package_root, *filter(None, [env.get("PYTHONPATH")])]
        )
        # Small matrices: one BLAS thread, as in the loop (threads.py).
        for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env[name] = "1"
        self._owner = os.getpid()  # a forked child must not share this connection
        self._process = subprocess.Popen(
            [sys.executable, "-m", "brachiation_cosim.controllers.replan_worker",
             str(child.fileno())],
            pass_fds=(child.fileno(),), env=env, stdin=subprocess.DEVNULL,
        )
        child.close()
        self._socket = parent
        self._connection = Connection(os.dup(parent.fileno()))
        self._lock = threading.Lock()
        self._ready: float | None = None  # when the process was ready (time.monotonic)
        self._job = 0
        self._submitted = 0.0
        self._latest: tuple[int, NDArray, bool] | None = None

    def _receive(self, timeout: float) -> bool:
        """Take one message if one comes within ``timeout`` s; False if none did."""
        try:
            if not self._connection.poll(max(timeout, 0.0)):
                return False
            message = self._connection.recv()
        except (EOFError, OSError):
            raise RuntimeError(
                f"the planner process has ended (status {self._process.poll()})"
            ) from None
        if message[0] == "ready":
            self._ready = message[1]
        elif message[0] == "plan" and message[1] == self._job:
            self._latest = message[2:]
        elif message[0] == "error":
            raise RuntimeError(f"the planner process failed: {message[1]}")
        return True

    def _send(self, message: tuple) -> None:
        try:
            self._connection.send(message)
        except OSError:
            raise RuntimeError(
                f"the planner process has ended (status {self._process.poll()})"
            ) from None

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while self._ready is None:
            if self._process.poll() is not None:
                raise RuntimeError(
                    f"the planner process exited with status {self._process.returncode}"
                )
            if time.monotonic() > deadline:
                raise RuntimeError(f"the planner process did not start in {START_TIMEOUT_S} s")
            self._receive(0.1)

    def submit(self, job: PlanJob) -> None:
        """Ask for the plan of ``job`` (it replaces any job still running)."""
        with self._lock:
            self._job += 1
            self._latest = None
            self._send(("plan", self._job, job))
            self._submitted = time.monotonic()

    def collect(self, budget_s: float) -> tuple[NDArray | None, int, bool]:
        """The plan of the last job: ``(torques, iterations, done)``, waiting until the
        planner is done or ``budget_s`` has passed since the job was submitted (or since the
        planner was ready, if later); torques None if it published none by then."""
        with self._lock:
            self._wait_ready()
            deadline = max(self._submitted, self._ready) + budget_s
            while self._latest is None or not self._latest[2]:
                left = deadline - time.monotonic()
                if left <= 0.0 or not self._receive(left):
                    break
            # Stop the planner, if still at it, and ignore what it sends for this job.
            self._send(("cancel", self._job))
            self._job += 1
            if self._latest is None:
                return None, 0, False
            iterations, torques, done = self._latest
            self._latest = None
            return torques, iterations, done

    def cancel(self) -> None:
        """Drop the last job (the planner stops at its next iteration)."""
        with self._lock:
            self._send(("cancel", self._job))
            self._job += 1
            self._latest = None

    def close(self) -> None:
        """End the process."""
        try:
            self._connection.send(("exit",))
        except OSError:
            pass
        try:
            self._process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._connection.close()
        self._socket.close()


_shared: PlannerProcess | None = None
_shared_lock = threading.Lock()


def shared_planner() -> PlannerProcess:
    """The planner process of this Python process, started on first use (and ended at exit);
    a new one after the last has ended, or in a child forked from the process that owns it."""
    global _shared
    with _shared_lock:
        if (
            _shared is None
            or _shared._owner != os.getpid()
            or _shared._process.poll() is not None
        ):
            _shared = PlannerProcess()
            atexit.register(_shared.close)
        return _shared


def _run_job(connection: Connection, job_id: int, job: PlanJob) -> tuple | None:
    """Plan one job, sending each better plan; the message that cut it short, if any."""
    interrupted = None

    def publish(iterations: int, torques: NDArray, done: bool) -> bool:
        nonlocal interrupted
        connection.send(("plan", job_id, iterations, np.asarray(torques), done))
        if connection.poll():
            interrupted = connection.recv()  # a cancel or a new job: this one is over
            return False
        return True

    try:
        plan(job, publish)
    except Exception as error:  # noqa: BLE001 - reported to the loop, which raises
        connection.send(("error", f"{type(error).__name__}: {error}"))
    return interrupted


def _warm_up() -> None:
    """Two iterations of a short plan, so that the first job does not load the kernels and
    make ProxSuite's first QPs in its lead (the first job took ~185 ms instead of ~45 ms
    without this; measured)."""
    settings = GraspWindowSettings()
    problem = _SwingProblem(settings, RobotParameters(), 0.9, guard_from_start=True)
    start = np.array([-2.0, 0.4, -1.0, 0.0, 0.0, 0.0])
    guess = np.zeros(settings.approach_samples + settings.guard_samples + 10)
    plan(PlanJob(problem, start, guess, 2), lambda iterations, torques, done: True)


def _serve(connection: Connection) -> None:
    """The planner process: plan each job as it comes, until told to exit or the loop's end
    of the connection closes."""
    _warm_up()
    # Its clock is the loop's (CLOCK_MONOTONIC is system-wide).
    connection.send(("ready", time.monotonic()))
    message = connection.recv()
    while message[0] != "exit":
        interrupted = None
        if message[0] == "plan":  # else a cancel of a job already done
            interrupted = _run_job(connection, message[1], message[2])
        message = interrupted if interrupted is not None else connection.recv()


def main(argv: list[str] | None = None) -> None:
    """Entry point of the planner process: ``python -m ... FD`` (the connection's socket)."""
    argv = sys.argv[1:] if argv is None else argv
    connection = Connection(int(argv[0]))
    try:
        _serve(connection)
    except (EOFError, OSError):
        pass  # the loop has gone


if __name__ == "__main__":
    main()
