"""The ``tuned`` controller's configuration: the ``[tuned]`` keys, its preset and its gaits.

:class:`TunedSettings` is the flat, validated table of the ``[tuned]`` TOML keys. The keys
that differ between gaits and between the first and the later swings of a run (``later_*``,
``bent_*``) are read in one place, :meth:`TunedSettings.gait`, which turns them into the
:class:`GaitSettings` of the gait a spacing needs; the controller picks it once, at
construction:

* the **stretched gait** (target_dx = 2 l): the grasp pose is the stretched arm, a
  singularity of the gripper position, passed with the arms scissoring; the later swings
  end above their line and are tracked with a tight gripper weight and a capture guard;
* the **bent gait** (target_dx < 2 l): a regular grasp pose, where the arms stop; every
  swing ends ``bent_end_margin`` above its capture height with the body straight down.

A gait holds the settings of its first and of its later swings (:class:`SwingSettings`), its
prediction model, its period and its fallback chains: the end margins it is planned with
(:data:`BENT_MARGIN_FALLBACK`, :meth:`TunedSettings.fallbacks`) and the attempts of the
re-plan at a grasp (:class:`ReplanAttempt`, :data:`STRETCHED_REPLAN_ATTEMPTS`,
:data:`BENT_REPLAN_ATTEMPTS`). :func:`swing_problem` is the planning problem of one of its
swings. The reasons for the values, and the measurements behind them:
docs/tuned_controller.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

from ..errors import ConfigError
from .swing_planner import SwingProblem

__all__ = [
    "BENT_MARGIN_FALLBACK",
    "BENT_REFINE_DEFECT",
    "BENT_REPLAN_ACCEPT_DEFECT",
    "BENT_REPLAN_ATTEMPTS",
    "PREDICTION_MODELS",
    "PRESETS",
    "REPLAN_ACCEPT_DEFECT",
    "STRETCHED_REPLAN_ATTEMPTS",
    "GaitSettings",
    "ReplanAttempt",
    "SwingSettings",
    "TunedSettings",
    "swing_problem",
    "tuned_settings",
]

#: Values of ``TunedSettings.prediction`` (see there).
PREDICTION_MODELS = ("auto", "rk4", "taylor2")

#: The bent gait's end-margin fallback, m, in the order tried: a bent gait that is not found
#: in full with ``bent_end_margin`` is planned again with the margin raised by each of these
#: in turn (a raised margin at or above ``capture_tolerance`` is skipped), until one finds
#: it in full; the plans that find the most swings are kept (:meth:`TunedSettings.fallbacks`,
#: ``tuned._gait``). Why: some bent gaits are found only with a larger margin, which closes
#: the grasps faster, so it is not the default (docs/tuned_controller.md, "A 0.2 mm end
#: margin").
BENT_MARGIN_FALLBACK = (1e-4,)

#: The stretched gait's re-plans are used when their terminal residual (rad, rad/s) is below
#: this: the tracking MPC absorbs residuals of this size (the gripper error it implies is
#: ~l times it).
REPLAN_ACCEPT_DEFECT = 5e-3
#: The bent gait's re-plans must meet the planner's tolerance (rad, rad/s): its grasp timing
#: is sensitive, and a re-plan accepted a little above it ends off in height and moves the
#: next capture by a sample (docs/tuned_controller.md, "Re-plans start from the seed's own
#: problem").
BENT_REPLAN_ACCEPT_DEFECT = SwingProblem.tolerance
#: A bent quick re-plan that ends within this residual (rad, rad/s) of its terminal
#: condition is iterated on with the full budget before it is planned afresh.
BENT_REFINE_DEFECT = 5e-2


@dataclass(frozen=True)
class ReplanAttempt:
    """One attempt of the re-plan at a grasp (``tuned.TunedController._replan``).

    The attempts of a gait are tried in order until one gives a swing to use; if none does,
    the stored offline swing is tracked.

    Attributes
    ----------
    kind : {"quick", "refine", "fresh", "walk"}
        ``"quick"``: at most ``replan_iterations`` SQP iterations of the seed's problem from
        the measured start, warm-started from the seed's torques replayed with its LQR
        feedback; ``"refine"``: the full iteration budget, warm-started from the attempt
        before (its states, torques and terminal shift); ``"fresh"``: the swing planned
        afresh from the measured start as the bent gait's offline swings are
        (:func:`.swing_continuation.plan_bent_swing`), ending as high as the stored swing;
        ``"walk"``: the seed's start walked over to the measured one
        (:func:`.swing_continuation.continue_start`, full iteration budget; slow, seconds).
    accept_defect : float or None
        The attempt's swing is used when its terminal residual is below this, rad and
        rad/s; None: when the planner converged (and, for a walk, arrived).
    tried_below : float or None
        The attempt is tried only when the attempt before it left a terminal residual below
        this, rad and rad/s; None: always.
    """

    kind: Literal["quick", "refine", "fresh", "walk"]
    accept_defect: float | None = None
    tried_below: float | None = None


#: The stretched gait's re-plan at a grasp, in the order tried: the quick re-plan, used
#: below ``REPLAN_ACCEPT_DEFECT``; then the seed's start walked to the measured one (the
#: stretched swings are found by start continuation offline too: docs/tuned_controller.md,
#: "Re-planning at a grasp").
STRETCHED_REPLAN_ATTEMPTS = (
    ReplanAttempt("quick", accept_defect=REPLAN_ACCEPT_DEFECT),
    ReplanAttempt("walk"),
)
#: The bent gait's re-plan at a grasp, in the order tried: the quick re-plan, used below
#: ``BENT_REPLAN_ACCEPT_DEFECT``; if it got within ``BENT_REFINE_DEFECT``, the same
#: problem with the full budget, used below ``BENT_REPLAN_ACCEPT_DEFECT``; then the swing
#: planned afresh, as the offline bent swings are (a walk of the start stalls there:
#: docs/tuned_controller.md, "Re-plans start from the seed's own problem").
BENT_REPLAN_ATTEMPTS = (
    ReplanAttempt("quick", accept_defect=BENT_REPLAN_ACCEPT_DEFECT),
    ReplanAttempt(
        "refine", accept_defect=BENT_REPLAN_ACCEPT_DEFECT, tried_below=BENT_REFINE_DEFECT
    ),
    ReplanAttempt("fresh"),
)


@dataclass(frozen=True)
class SwingSettings:
    """How one swing of a gait is planned and tracked (the first or the later swings).

    Attributes
    ----------
    end_height : float
        Planned height of the gripper above the swing's support line at its end, m
        (:attr:`.swing_planner.SwingProblem.terminal_height`; negative: below it).
    q_gripper_position : float
        The MPC's weight of the gripper position in the grasp window, 1/m^2.
    capture_guard : float
        In the grasp window, up to and including the planned end, the MPC keeps the sampled
        gripper height at least this far below the capture height (the support line), m;
        0: no bound.
    reference_drop : float
        In the grasp window the MPC's gripper-height reference lies this far below the
        planned one, m, so that it reaches the line at the planned end (0 without a guard).
    """

    end_height: float
    q_gripper_position: float
    capture_guard: float = 0.0
    reference_drop: float = 0.0


@dataclass(frozen=True)
class GaitSettings:
    """The settings of one gait, derived from :class:`TunedSettings` (:meth:`TunedSettings.gait`).

    Attributes
    ----------
    name : {"stretched", "bent"}
        The gait: the stretched grasp pose (target_dx = 2 l) or a bent one (target_dx < 2 l).
    terminal_body_angle : float
        Absolute body angle planned at every grasp, rad.
    carry_shift : bool
        The planner's continuations carry the augmented-Lagrangian shift from step to step
        (:attr:`.swing_planner.SwingProblem.carry_shift`).
    prediction : {"taylor2", "rk4"}
        The MPC's prediction model (``TunedSettings.prediction``, ``"auto"`` resolved).
    first : SwingSettings
        The first swing of the run (released from the start pose; its capture height lies
        ``capture_tolerance`` below its line).
    later : SwingSettings
        Every later swing (released at a grasp; its capture height is its line).
    period : int
        Swings beyond the offline list repeat its last ``period`` swings in turn (1: the
        stretched gait's list ends at its fixed point, :data:`.gait.PERIODIC_TOLERANCE`; 2:
        the bent gait's swings alternate between ending with the body fast and slowly,
        docs/tuned_controller.md, "A gait of period two").
    seeds_across_swings : bool
        A swing re-planned at one grasp may seed the re-plan of another stored swing: the
        stretched gait's later swings solve one problem; each bent swing solves its own
        (approach and rate weights found by its continuation), so only its own re-plans seed
        it.
    replan_attempts : tuple of ReplanAttempt
        The re-plan at a grasp, in the order tried.
    end_margin_raises : tuple of float
        Raises of ``bent_end_margin`` the gait is planned again with, in order, when it is
        not found in full, m (:meth:`TunedSettings.fallbacks`; empty: none).
    """

    name: Literal["stretched", "bent"]
    terminal_body_angle: float
    carry_shift: bool
    prediction: Literal["taylor2", "rk4"]
    first: SwingSettings
    later: SwingSettings
    period: int
    seeds_across_swings: bool
    replan_attempts: tuple[ReplanAttempt, ...]
    end_margin_raises: tuple[float, ...] = ()

    def swing(self, grasps: int) -> SwingSettings:
        """The settings of the swing that follows ``grasps`` grasps of the run."""
        return self.first if grasps == 0 else self.later

    @property
    def guarded(self) -> bool:
        """Whether any swing of the gait bounds the gripper height (``capture_guard``)."""
        return self.first.capture_guard > 0 or self.later.capture_guard > 0


@dataclass(frozen=True)
class TunedSettings:
    """Keys of the ``[tuned]`` table.

    The gait-specific keys (``later_*``, ``bent_*``) are read by :meth:`gait` only.

    Attributes
    ----------
    sample_time : float
        T, s.
    horizon : int
        MPC prediction horizon, samples (>= 2).
    swing_duration : float
        Planned duration of every swing, s (release to grasp; <= 3 s).
    terminal_speed : float
        Planned upward gripper speed at the grasp, m/s (0 < v < 0.1).
    terminal_body_angle : float
        Absolute body angle planned at the grasp, rad (-pi/2: hanging straight down).
        Stretched gait (target_dx = 2 l).
    plan_torque_limit : float
        Torque bound of the planned swing, N m (below tau_max: room for feedback).
    q_angle, q_rate : float
        MPC/LQR weights of the angle (1/rad^2) and rate (s^2/rad^2) errors.
    r_torque : float
        Weight of the torque error, 1/(N m)^2, > 0.
    terminal_scale : float
        Multiplier of the Riccati cost-to-go used as the MPC's terminal weight (>= 0).
    prediction : str
        The MPC's prediction model: ``"rk4"`` (:func:`.tuned_reference.rk4_prediction_model`,
        the planner's RK4 step linearised exactly), ``"taylor2"``
        (:func:`.tuned_reference.prediction_model`, second order in T) or ``"auto"``: rk4
        for the bent gait, whose grasp speed depends on the gripper's apex following the
        plan closely, taylor2 for the stretched one, whose grasp settings are tuned with it
        (docs/tuned_controller.md, "The MPC predicts with the planner's RK4 step").
    max_iter : int
        ProxSuite iteration limit.
    replan_iterations : int
        SQP iteration budget of the re-planning at a grasp (0: use the precomputed swing).
    approach_samples, approach_weight : int, float
        Slow final approach of the planned swing (see :class:`.swing_planner.SwingProblem`).
    grasp_window : int
        Samples before the planned grasp from which the gripper's position and velocity are
        weighted as outputs of the MPC (and on past the planned end).
    q_gripper_position, q_gripper_velocity : float
        Their weights, 1/m^2 and s^2/m^2 (the position weight: the stretched gait's first
        swing; see ``later_q_gripper_position``).
    later_q_gripper_position : float
        Weight of the gripper position in the grasp window of the stretched gait's second
        and later swings and of every swing of the bent gait, 1/m^2.
    later_capture_guard : float
        Stretched gait, from the second swing on: the gripper's sampled height is kept this
        far below the capture height (the support line) at every stage of the grasp window
        up to the planned end, and its height reference is lowered by ``later_end_height``
        so that it reaches the line at the planned end, m (0: neither). Why: the arms reach
        the stretched pose only at the planned end, and a capture before it leaves the new
        holding arm above the line (theta1 < -pi after the relabelling;
        docs/tuned_controller.md, "The grasp window of the later swings").
    later_end_height : float
        Stretched gait: end height of the second and later swings above their support line,
        m. The FMU closes the gripper when it rises through ``-capture_tolerance`` in the
        world frame and the new pivot holds there, so from the second swing on the capture
        height is the support line itself, and a swing planned to end on it is captured late
        or not at all (docs/tuned_controller.md, "Capture height after the first grasp").
    capture_tolerance : float
        The plant's capture tolerance as the controller assumes it, m (the FMU parameter
        ``capture_tolerance``): the first swing's capture height lies this far below its line.
        Used by the bent gait.
    bent_end_margin : float
        Bent gait (target_dx < 2 l, a regular grasp pose): every swing ends this far above its
        capture height, m. At a regular pose the arms must stop at the grasp, so the gripper
        decelerates hard and its speed at the capture is set by how far before its end it is
        captured: a larger margin closes faster, a margin too small risks an apex below the
        capture height, a miss (docs/tuned_controller.md, "A 0.2 mm end margin").
    bent_body_angle : float
        Bent gait: the absolute body angle planned at every grasp, rad (in place of
        ``terminal_body_angle``). Straight down (the default) matches the two-rung start
        (``start_state = "rungs"``, the body hanging), so that each swing starts nearly where
        the one before did (docs/tuned_controller.md, "Spacings below 2 l").
    bent_carry_shift : bool
        Bent gait: the planner's continuations carry the augmented-Lagrangian shift from step
        to step (:attr:`.swing_planner.SwingProblem.carry_shift`, see
        :func:`.swing_continuation.plan_bent_swing`; docs/tuned_controller.md, "The multiplier
        travels with the continuation"). The stretched gait never carries it.
    """

    sample_time: float = 0.01
    horizon: int = 30
    swing_duration: float = 1.0
    terminal_speed: float = 0.04
    terminal_body_angle: float = -0.6
    plan_torque_limit: float = 20.0
    q_angle: float = 100.0
    q_rate: float = 0.1
    r_torque: float = 0.01
    terminal_scale: float = 1.0
    prediction: str = "auto"
    max_iter: int = 60
    replan_iterations: int = 10
    approach_samples: int = 10
    approach_weight: float = 1e3
    grasp_window: int = 20
    q_gripper_position: float = 1e4
    q_gripper_velocity: float = 1e2
    later_end_height: float = 4e-4
    later_q_gripper_position: float = 1e6
    later_capture_guard: float = 1e-4
    capture_tolerance: float = 1e-3
    bent_end_margin: float = 2e-4
    bent_body_angle: float = -math.pi / 2
    bent_carry_shift: bool = True

    def validate(self) -> None:
        """Raise ConfigError naming the first bad key."""
        if not self.sample_time > 0:
            raise ConfigError(f"sample_time: must be > 0, got {self.sample_time}")
        if self.horizon < 2:
            raise ConfigError(f"horizon: must be >= 2, got {self.horizon}")
        if not 10 * self.sample_time <= self.swing_duration <= 3.0:
            raise ConfigError(
                f"swing_duration: must be in [10 T, 3 s], got {self.swing_duration}"
            )
        if not 0 < self.terminal_speed < 0.1:
            raise ConfigError(f"terminal_speed: must be in (0, 0.1) m/s, got {self.terminal_speed}")
        if not -math.pi < self.terminal_body_angle < math.pi:
            raise ConfigError("terminal_body_angle: must be in (-pi, pi)")
        if not self.plan_torque_limit > 0:
            raise ConfigError(f"plan_torque_limit: must be > 0, got {self.plan_torque_limit}")
        for name in ("q_angle", "q_rate", "terminal_scale"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if not self.r_torque > 0:
            raise ConfigError(f"r_torque: must be > 0, got {self.r_torque}")
        if self.prediction not in PREDICTION_MODELS:
            raise ConfigError(
                f"prediction: must be one of {', '.join(PREDICTION_MODELS)}, got "
                f"{self.prediction!r}"
            )
        if self.max_iter < 1:
            raise ConfigError(f"max_iter: must be >= 1, got {self.max_iter}")
        if self.approach_samples < 0:
            raise ConfigError(f"approach_samples: must be >= 0, got {self.approach_samples}")
        if self.approach_weight < 0:
            raise ConfigError(f"approach_weight: must be >= 0, got {self.approach_weight}")
        for name in ("grasp_window", "q_gripper_position", "q_gripper_velocity"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if not self.later_q_gripper_position >= 0:
            raise ConfigError(
                f"later_q_gripper_position: must be >= 0, got {self.later_q_gripper_position}"
            )
        if not 0 <= self.later_capture_guard < 0.01:
            raise ConfigError(
                f"later_capture_guard: must be in [0, 0.01) m, got {self.later_capture_guard}"
            )
        if not 0 <= self.later_end_height < 0.01:
            raise ConfigError(
                f"later_end_height: must be in [0, 0.01) m, got {self.later_end_height}"
            )
        if not 0 < self.capture_tolerance < 0.01:
            raise ConfigError(
                f"capture_tolerance: must be in (0, 0.01) m, got {self.capture_tolerance}"
            )
        if not 0 <= self.bent_end_margin < self.capture_tolerance:
            raise ConfigError(
                f"bent_end_margin: must be in [0, capture_tolerance) m, got {self.bent_end_margin}"
            )
        if not -math.pi < self.bent_body_angle < math.pi:
            raise ConfigError("bent_body_angle: must be in (-pi, pi)")
        if self.replan_iterations < 0:
            raise ConfigError(f"replan_iterations: must be >= 0, got {self.replan_iterations}")

    def gait(self, bent: bool) -> GaitSettings:
        """The settings of the bent gait (``bent``: target_dx < 2 l) or the stretched one.

        Stretched: the first swing ends on its line with the loose ``q_gripper_position``
        and no guard; the later ones end ``later_end_height`` above theirs, with
        ``later_q_gripper_position``, ``later_capture_guard`` and the height reference
        lowered by ``later_end_height`` (with a guard). Bent: every swing ends
        ``bent_end_margin`` above its capture height (``-capture_tolerance`` in the first
        swing's frame, the line in the later ones') with ``later_q_gripper_position``, no
        guard, the body at ``bent_body_angle`` and the RK4 prediction model under
        ``prediction = "auto"``.
        """
        tight = self.later_q_gripper_position
        if bent:
            margin = self.bent_end_margin
            return GaitSettings(
                name="bent",
                terminal_body_angle=self.bent_body_angle,
                carry_shift=self.bent_carry_shift,
                prediction="taylor2" if self.prediction == "taylor2" else "rk4",
                first=SwingSettings(margin - self.capture_tolerance, tight),
                later=SwingSettings(margin, tight),
                period=2,
                seeds_across_swings=False,
                replan_attempts=BENT_REPLAN_ATTEMPTS,
                end_margin_raises=BENT_MARGIN_FALLBACK,
            )
        guard = self.later_capture_guard
        return GaitSettings(
            name="stretched",
            terminal_body_angle=self.terminal_body_angle,
            # Not carried: its start continuation fails with the shift carried
            # (docs/tuned_controller.md, "The multiplier travels with the continuation").
            carry_shift=False,
            prediction="rk4" if self.prediction == "rk4" else "taylor2",
            first=SwingSettings(0.0, self.q_gripper_position),
            later=SwingSettings(
                self.later_end_height, tight, capture_guard=guard,
                reference_drop=self.later_end_height if guard > 0 else 0.0,
            ),
            period=1,
            seeds_across_swings=True,
            replan_attempts=STRETCHED_REPLAN_ATTEMPTS,
        )

    def fallbacks(self, bent: bool) -> tuple[TunedSettings, ...]:
        """The settings a gait not found in full is planned again with, in the order tried.

        ``bent_end_margin`` raised by each of the gait's ``end_margin_raises`` in turn,
        those that stay below ``capture_tolerance`` (none for the stretched gait).
        """
        raised = (self.bent_end_margin + step for step in self.gait(bent).end_margin_raises)
        return tuple(
            replace(self, bent_end_margin=margin) for margin in raised
            if margin < self.capture_tolerance
        )


def tuned_settings(**changes: float) -> TunedSettings:
    """The default settings with some keys changed (validated)."""
    settings = replace(TunedSettings(), **changes)
    settings.validate()
    return settings


def swing_problem(
    settings: TunedSettings,
    target_dx: float,
    start: tuple[float, ...],
    first: bool = True,
    bent: bool = False,
) -> SwingProblem:
    """The planning problem of a swing with these settings, from ``start`` (rad, rad/s).

    ``first``: the first swing of the run (else a later one); ``bent``: a swing of the bent
    gait (else of the stretched one; see :meth:`TunedSettings.gait`). ``target_dx``, m.
    """
    gait = settings.gait(bent)
    swing = gait.first if first else gait.later
    return SwingProblem(
        start_state=start,
        target_dx=target_dx,
        duration_s=settings.swing_duration,
        sample_time_s=settings.sample_time,
        torque_limit=settings.plan_torque_limit,
        terminal_speed=settings.terminal_speed,
        terminal_body_angle=gait.terminal_body_angle,
        approach_samples=settings.approach_samples,
        approach_weight=settings.approach_weight,
        terminal_height=swing.end_height,
        carry_shift=gait.carry_shift,
    )


#: The ``tuned`` preset (merged into config.available_presets() through ``tuned.PRESETS``).
PRESETS = {
    "tuned": {
        "controller": "tuned",
        "stop_time": 3.0,
        # At the default spacing 2 l the two-rung pose is the paper's start pose.
        "start_state": "rungs",
        "grip": True,
        "cycles": 1,
        "tuned": {},
    },
}
