"""Robustness of the ``tuned`` controller to plant/model mismatch (issue 4), written as a table.

The controller keeps its nominal model (the project's defaults); the plant FMU gets the
changed parameters (``plant_parameters`` of the master) or the measured angles get Gaussian
noise (seeded). For every case a single transfer and a run of ``--cycles`` transfers are
simulated; a transfer succeeds when the gripper closes within 0.01 m of its target with a
speed of at most 0.1 m/s (the master's grasp events), the torque never exceeds tau_max and no
joint leaves [-pi, pi].

Usage::

    python benchmarks/robustness.py [--out docs/robustness.md] [--cycles 5] [--quick]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from brachiation_cosim import cosim, model
from brachiation_cosim.controllers.tuned import TunedController, TunedSettings

#: Success thresholds of issue 4.
SUCCESS_DISTANCE_M = 0.01
SUCCESS_SPEED_M_S = 0.1


@dataclass(frozen=True)
class Case:
    """One row of the table: a plant change or measurement noise."""

    name: str
    plant: dict[str, float]
    noise_std: float = 0.0


def cases() -> list[Case]:
    """The issue's cases: each mass +-10 %, friction x0 and x3, length +-5 %, angle noise."""
    nominal = model.RobotParameters()
    rows = [Case("nominal", {})]
    for name in ("m1", "m2", "m3"):
        for factor in (0.9, 1.1):
            rows.append(Case(f"{name} x{factor:g}", {name: getattr(nominal, name) * factor}))
    for factor in (0.0, 3.0):
        rows.append(
            Case(
                f"friction x{factor:g}",
                {f"fv{i}": getattr(nominal, f"fv{i}") * factor for i in (1, 2, 3)},
            )
        )
    for factor in (0.95, 1.05):
        rows.append(Case(f"l x{factor:g}", {"l": nominal.l * factor}))
    rows.append(Case("noise 1e-3 rad (seed 0)", {}, noise_std=1e-3))
    return rows


@dataclass
class Outcome:
    """Result of one run."""

    grasps: list[cosim.GraspEvent]
    wanted: int
    max_abs_u: float
    torque_violations: int
    joint_violations: int
    qp_failures: int
    #: largest excursion of a joint angle beyond +-pi, rad (0 if none)
    max_beyond_pi: float = 0.0

    @property
    def transfers_ok(self) -> int:
        ok = 0
        for grasp in self.grasps:
            if (
                grasp.target_distance_m <= SUCCESS_DISTANCE_M
                and grasp.gripper_speed_m_s <= SUCCESS_SPEED_M_S
            ):
                ok += 1
            else:
                break
        return ok

    @property
    def success(self) -> bool:
        return (
            self.transfers_ok >= self.wanted
            and self.torque_violations == 0
            and self.joint_violations == 0
        )

    def failure_mode(self) -> str:
        """Why the first failed transfer failed: 'miss', 'off target', 'too fast' or ''."""
        for grasp in self.grasps:
            if grasp.target_distance_m > 0.1:
                return "miss (the gripper did not reach the line near the target)"
            if grasp.target_distance_m > SUCCESS_DISTANCE_M:
                return "off target (closed near, but beyond 0.01 m)"
            if grasp.gripper_speed_m_s > SUCCESS_SPEED_M_S:
                return "too fast (on target, speed > 0.1 m/s)"
        return "no grasp" if len(self.grasps) < self.wanted else ""

    def describe(self) -> str:
        if not self.grasps:
            return "no grasp"
        first_bad = next(
            (
                g
                for g in self.grasps
                if not (
                    g.target_distance_m <= SUCCESS_DISTANCE_M
                    and g.gripper_speed_m_s <= SUCCESS_SPEED_M_S
                )
            ),
            None,
        )
        text = f"{self.transfers_ok}/{self.wanted} ok"
        if first_bad is not None:
            text += (
                f"; first failure: {first_bad.target_distance_m * 1e3:.1f} mm, "
                f"{first_bad.gripper_speed_m_s:.2f} m/s"
            )
        if self.joint_violations:
            text += (
                f"; {self.joint_violations} samples beyond +-pi (by up to "
                f"{self.max_beyond_pi:.2g} rad)"
            )
        return text


#: The explanation under the table (measured when the table was last made; see
#: docs/tuned_controller.md for the experiments behind it).
WHY_CASES_FAIL = """

## Why cases fail

* **Length +-5 %: geometry.** The target is 1.0 m ahead (2 l of the nominal model). With
  l x0.95 the plant's arms reach only 0.95 m, so no controller can grasp there; with l x1.05
  the target needs a bent arm (1.905 l), and the planned gait ends at the stretched pose only
  (spacings below 2 l are not supported): the gripper closes 48 mm off.
* **miss** (m1 x1.1, friction x0): the swing ends with the arms scissoring through the
  stretched pose, where the gripper's height barely changes; with the model error the
  gripper hovers a few mm below the line there (friction x0: 6-8 mm for 0.1 s, measured)
  while the MPC, weighting the joint reference more than that height, tracks the joints, and
  the swing goes on past the target; the gripper closes later, metres away.
* **too fast / off target** (m2 x1.1, m3 x0.9, noise): the final approach (0.04-0.05 m/s
  over the last 0.1 s) leaves little margin; a tracking error of a few mm and a few 0.01
  rad/s at the end of the swing closes the gripper above 0.1 m/s.
* **5 cycles**: see the table for which pass. Each grasp's re-plan uses the nominal model,
  so with a model error every later swing starts off its plan and the errors at the end of
  the swing repeat (a grasp just above 0.1 m/s, or a miss). These runs are chaotic: a run is
  reproducible, but any change of the code moves its rounding, even one that leaves the
  arithmetic alone (OpenBLAS and Eigen pick their kernels by the alignment of the arrays,
  so a change in what Python allocates changes the last bits; measured: torques 1e-4 N m
  apart from the first sample after a change of Python glue only). So m2 x0.9 passed five
  cycles up to session 5, failed in session 6, passed in session 7 and then failed again
  after a change of the planner's equilibration; m3 x1.1 made all five grasps up to
  session 5 and in session 7 with one sample 2e-5 rad beyond -pi. None of these five-cycle
  successes is a margin, and none is a test. The samples beyond +-pi in the cycle column
  otherwise come after the first failed grasp (a few 0.01 rad: the holding arm starts a few
  mrad above the line; several rad: the swing is lost).
* Tried and not taken: weighting the gripper position 100x more in the first swing as well
  makes 10 of the 12 single transfers succeed, but the first grasp then comes before the
  stretched pose and leaves the new holding arm above the line (theta1 < -pi) in every
  5-cycle run.
"""


def run_case(case: Case, cycles: int, plant: cosim.FMUPlant, settings: TunedSettings) -> Outcome:
    """Closed loop through the FMU for one case."""
    params = model.RobotParameters()
    controller = TunedController(params, settings, target_dx=2 * params.l, cycles=cycles)
    result = cosim.run_closed_loop(
        controller,
        plant=plant,
        stop_time=1.3 * cycles + 0.7,
        plant_parameters=case.plant,
        grip=True,
        target_dx=2 * params.l,
        measurement_noise_std=case.noise_std,
        seed=0,
        stop_on_grasps=cycles,
    )
    return Outcome(
        grasps=list(result.grasps),
        wanted=cycles,
        max_abs_u=float(np.max(np.abs(result.u))),
        torque_violations=result.torque_violations,
        joint_violations=result.joint_violations,
        qp_failures=controller.stats.qp_failures,
        max_beyond_pi=float(np.max(np.abs(result.state[:, :3])) - math.pi)
        if result.joint_violations else 0.0,
    )


def table(rows: list[tuple[Case, Outcome, Outcome | None]], cycles: int) -> str:
    """The markdown table."""
    lines = [
        "| case | single transfer | distance, speed at grasp | max abs u (N m) | failure mode | "
        f"{cycles} cycles |",
        "|---|---|---|---|---|---|",
    ]
    for case, single, multi in rows:
        grasp = single.grasps[0] if single.grasps else None
        where = (
            f"{grasp.target_distance_m * 1e3:.1f} mm, {grasp.gripper_speed_m_s:.3f} m/s"
            if grasp is not None
            else "-"
        )
        multi_text = "not run" if multi is None else (
            ("ok" if multi.success else "FAIL") + f" ({multi.describe()})"
        )
        lines.append(
            f"| {case.name} | {'ok' if single.success else 'FAIL'} | {where} | "
            f"{single.max_abs_u:.1f} | {single.failure_mode() or '-'} | {multi_text} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/robustness.md"))
    parser.add_argument("--cycles", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="single transfers only")
    args = parser.parse_args(argv)
    settings = TunedSettings()
    plant = cosim.FMUPlant(None)
    rows = []
    started = time.perf_counter()
    try:
        for case in cases():
            single = run_case(case, 1, plant, settings)
            multi = None if args.quick else run_case(case, args.cycles, plant, settings)
            rows.append((case, single, multi))
            print(
                f"{case.name:28s} single {'ok' if single.success else 'FAIL':4s} "
                f"{single.describe():40s} "
                + ("" if multi is None else f"{args.cycles} cycles: {multi.describe()}"),
                flush=True,
            )
    finally:
        plant.close()
    text = table(rows, args.cycles)
    header = (
        "# Robustness of the `tuned` controller\n\n"
        "Generated by `python benchmarks/robustness.py` "
        f"({time.perf_counter() - started:.0f} s). The controller keeps the nominal model "
        "(m1 = m3 = 1 kg, m2 = 2 kg, l = 0.5 m, fv = 0.01 N m s/rad); the plant FMU gets the "
        "change. Target spacing 2 l; success: gripper closes within 0.01 m of the target at "
        "<= 0.1 m/s, |u| <= 30 N m, joints within +-pi.\n\n"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(header + text + WHY_CASES_FAIL)
    print(f"wrote {args.out}")
    return 0 if all(math.isfinite(r[1].max_abs_u) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
