"""Real-time accounting of the co-simulation master: deadlines, latency, a torque that is late.

A controller here sleeps to stand for its computing time; the sleeps are several times the
deadline or the split they are checked against, so that the machine's own timing noise
(microseconds for these controllers) cannot decide a test.
"""

from __future__ import annotations

import gc
import time

import numpy as np
import pytest

from brachiation_cosim.controllers.base import ControllerStats, Measurement
from brachiation_cosim.cosim import DEADLINE_S, FMUPlant, run_closed_loop
from brachiation_cosim.results import compute_metrics, latency_quantiles_ms, summary_table

SAMPLE_TIME = 0.01
START = np.array([-2.6, 0.4, 0.9, 0.0, 0.0, 0.0])


class SleepyController:
    """Returns ``torques[k]`` at sample k after sleeping ``sleeps[k]`` seconds."""

    def __init__(self, torques: list[float], sleeps: list[float]) -> None:
        self.torques, self.sleeps = torques, sleeps
        self.sample_time = SAMPLE_TIME
        self.stats = ControllerStats()
        self._k = 0
        self.reported_actuation: list[float | None] = []

    def reset(self, measurement: Measurement) -> None:
        self._k = 0

    def compute(self, measurement: Measurement) -> float:
        k = self._k
        self._k += 1
        self.reported_actuation.append(measurement.previous_actuation)
        if self.sleeps[k] > 0:
            time.sleep(self.sleeps[k])
        return self.torques[k]


@pytest.fixture(scope="module")
def plant(fmu_path):
    with FMUPlant(fmu_path) as open_plant:
        yield open_plant


def _run(plant, torques, sleeps, delay, controller=None):
    return run_closed_loop(
        controller or SleepyController(torques, sleeps),
        plant=plant,
        stop_time=len(torques) * SAMPLE_TIME,
        start_state=START,
        actuation_delay=delay,
    )


def test_samples_over_the_deadline_are_counted_as_missed(plant) -> None:
    # 4 of 40 samples sleep 3x the deadline; the others return at once.
    sleeps = [3 * DEADLINE_S if k % 10 == 3 else 0.0 for k in range(40)]
    result = _run(plant, [0.5] * 40, sleeps, "none")
    metrics = compute_metrics(result)
    assert metrics["deadline_s"] == DEADLINE_S
    # Every sleeping sample is a miss, and the count is of the samples over the deadline (a
    # loaded machine may delay one that returns at once, so those are not counted out).
    over = np.flatnonzero(result.controller_time_s > DEADLINE_S)
    assert {3, 13, 23, 33} <= set(over.tolist()) and over.size <= 20
    assert metrics["deadline_misses"] == over.size
    step = metrics["controller_step_ms"]
    assert step["max"] >= 3e3 * DEADLINE_S
    assert step["p50"] < 1e3 * DEADLINE_S
    assert step["p50"] <= step["p95"] <= step["p99"] <= step["p99.9"] <= step["max"]
    # A deadline far beyond the sleeps misses none of them.
    assert compute_metrics(result, deadline_s=1.0)["deadline_misses"] == 0
    assert f"{over.size} of 40 samples over 2 ms" in summary_table(metrics)


def test_latency_quantiles_interpolate_between_samples() -> None:
    times = np.arange(1, 1001) * 1e-6  # 1 .. 1000 us
    q = latency_quantiles_ms(times)
    assert q["p50"] == pytest.approx(0.5005, rel=1e-12)
    assert q["p99.9"] == pytest.approx(0.999001, rel=1e-9)
    assert q["max"] == pytest.approx(1.0, rel=1e-12)


def test_a_measured_delay_applies_each_torque_when_it_is_ready(plant) -> None:
    # Each torque takes ~2 ms to compute; the FMU must see the previous torque until then.
    torques = [2.0, -1.5, 3.0, 0.5, -2.5]
    controller = SleepyController(torques, [2e-3] * 5)
    result = _run(plant, torques, None, "measured", controller)
    ready = result.actuation_time_s
    np.testing.assert_array_equal(ready, np.minimum(result.controller_time_s, SAMPLE_TIME))
    # Each measurement reports when the torque before reached the motor.
    assert controller.reported_actuation == [None, *ready[:-1].tolist()]
    assert np.all(ready >= 2e-3)
    # A sleep may overrun the period on a loaded machine; most steps must still be split.
    assert np.count_nonzero(ready < SAMPLE_TIME) >= 3
    # The same FMU stepped by hand: [t, t + ready) with the torque before, then the new one
    # (or, had it overrun, the torque before throughout); the motor energy is the trapezoid
    # of |u omega2| over each part.
    plant.start({}, START, grip=False)
    before = 0.0
    for k, (u, split) in enumerate(zip(torques, ready, strict=True)):
        t = k * SAMPLE_TIME
        x = plant.read()[0][:6]
        np.testing.assert_array_equal(x, result.state[k])
        parts = [(split, before), (SAMPLE_TIME - split, u)] if split < SAMPLE_TIME else [
            (SAMPLE_TIME, before)]
        assert result.u[k] == parts[-1][1]
        energy, offset, x_start = 0.0, 0.0, x
        for h, torque in parts:
            plant.step(t + offset, h, torque)
            x_end = plant.read()[0][:6]
            energy += 0.5 * h * abs(torque) * (abs(x_start[4]) + abs(x_end[4]))
            offset, x_start = offset + h, x_end
        assert result.motor_energy_J[k] == pytest.approx(energy, rel=1e-12, abs=1e-15)
        before = u
    np.testing.assert_array_equal(plant.read()[0][:6], result.final_state)
    assert compute_metrics(result)["energy_input_J"] == pytest.approx(
        float(np.sum(result.motor_energy_J)), rel=1e-12
    )
    # Without the delay the torque acts 2 ms earlier in every step: a different motion.
    prompt = _run(plant, torques, [0.0] * 5, "none")
    assert np.max(np.abs(prompt.final_state - result.final_state)) > 1e-4


def test_a_torque_not_ready_within_its_period_takes_effect_at_the_next_sample(plant) -> None:
    torques = [1.0, 2.0, 3.0, 4.0]
    sleeps = [0.0, 1.5 * SAMPLE_TIME, 0.0, 0.0]
    result = _run(plant, torques, sleeps, "measured")
    assert result.actuation_time_s[1] == SAMPLE_TIME
    # Sample 1 held torque 1.0 over its whole step; torque 2.0 acts from the start of step 2
    # until torque 3.0 is ready.
    assert result.u[1] == 1.0
    plant.start({}, START, grip=False)
    plant.step(0.0, result.actuation_time_s[0], 0.0)
    plant.step(result.actuation_time_s[0], SAMPLE_TIME - result.actuation_time_s[0], 1.0)
    plant.step(SAMPLE_TIME, SAMPLE_TIME, 1.0)
    split = result.actuation_time_s[2]
    plant.step(2 * SAMPLE_TIME, split, 2.0)
    plant.step(2 * SAMPLE_TIME + split, SAMPLE_TIME - split, 3.0)
    np.testing.assert_array_equal(plant.read()[0][:6], result.state[3])


class CatchingUpController(SleepyController):
    """Sleeps in ``catch_up`` (the master's wait for work beside the loop), not in compute."""

    def __init__(self, torques: list[float], waits: list[float]) -> None:
        super().__init__(torques, [0.0] * len(torques))
        self.waits = waits
        self.caught_up: list[float] = []

    def catch_up(self, measurement: Measurement) -> None:
        k = int(round(measurement.time / SAMPLE_TIME))
        self.caught_up.append(measurement.time)
        if self.waits[k] > 0:
            time.sleep(self.waits[k])


@pytest.mark.parametrize("delay", ["none", "measured"])
def test_a_controllers_catch_up_is_not_computing_time(plant, delay) -> None:
    # Samples 5 and 15 wait 10x the deadline before they compute (as for a planner beside
    # the loop, which a real loop would have let run while it slept): not counted as the
    # samples' computing time, nor as the torque's delay.
    waits = [10 * DEADLINE_S if k in (5, 15) else 0.0 for k in range(20)]
    controller = CatchingUpController([0.5] * 20, waits)
    result = _run(plant, [0.5] * 20, [0.0] * 20, delay, controller)
    assert len(controller.caught_up) == 20  # before every sample's compute
    assert result.controller_time_s[[5, 15]].max() < 5 * DEADLINE_S
    assert result.actuation_time_s[[5, 15]].max() < 5 * DEADLINE_S
    assert result.wall_time_s >= 20 * DEADLINE_S  # the waits did happen


class GarbageMakingController(SleepyController):
    """Makes ``cycles`` reference cycles per sample and records, through gc.callbacks, the
    collections that start while it computes and those that start at all."""

    def __init__(self, samples: int, cycles: int) -> None:
        super().__init__([0.0] * samples, [0.0] * samples)
        self.cycles = cycles
        self.computing = False
        self.during_compute = 0
        self.collections = 0
        self.collector_states: list[tuple[bool, int]] = []

    def on_collection(self, phase: str, info: dict) -> None:
        if phase == "start":
            self.collections += 1
            self.during_compute += self.computing

    def compute(self, measurement: Measurement) -> float:
        self.computing = True
        for _ in range(self.cycles):
            node: dict = {}
            node["self"] = node  # a cycle: only the cyclic collector frees it
        self.collector_states.append((gc.isenabled(), gc.get_freeze_count()))
        self.computing = False
        return super().compute(measurement)


def test_garbage_is_collected_between_samples_not_while_the_controller_computes(plant) -> None:
    # 400 cycles a sample pass generation 0's threshold (700 allocations) every ~2 samples:
    # left automatic, about half of the 40 samples would collect inside compute.
    controller = GarbageMakingController(40, 400)
    gc.callbacks.append(controller.on_collection)
    enabled_before = gc.isenabled()
    try:
        gc.enable()
        _run(plant, [0.0] * 40, [0.0] * 40, "none", controller)
    finally:
        gc.callbacks.remove(controller.on_collection)
    assert controller.collections >= 10  # the cycles were collected, in the loop's idle time
    assert controller.during_compute == 0
    # The automatic collector is off and the set-up's heap frozen while the loop runs...
    assert all(not enabled and frozen > 0 for enabled, frozen in controller.collector_states)
    # ...and both are as they were afterwards.
    assert gc.isenabled() and gc.get_freeze_count() == 0
    if not enabled_before:
        gc.disable()


def test_the_collector_is_restored_when_the_controller_fails(plant) -> None:
    class Failing(SleepyController):
        def compute(self, measurement: Measurement) -> float:
            raise RuntimeError("controller failed")

    gc.enable()
    with pytest.raises(Exception, match="controller failed"):
        _run(plant, [0.0] * 5, [0.0] * 5, "none", Failing([0.0] * 5, [0.0] * 5))
    assert gc.isenabled() and gc.get_freeze_count() == 0
