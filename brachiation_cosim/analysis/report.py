"""The ``brachiation-cosim analyze`` sub-command: the controllability and linearization report.

``brachiation-cosim analyze [--trajectory FILE.csv | --preset NAME] [--out DIR]`` runs
:func:`.study.full_study` on a trajectory and writes to DIR:

- ``report.md`` (figures linked from ``figures/``) and ``report.html`` (self-contained, the
  same text with the figures embedded as base64 PNGs);
- ``analysis.json``: the machine-readable results (see :func:`analysis_json`);
- ``figures/*.png``.

The text is generated from the numbers of the study, so it says what this run found.
"""

from __future__ import annotations

import argparse
import base64
import html
import json
import math
import re
from collections import Counter
from pathlib import Path

import numpy as np

from .. import progress
from ..errors import ConfigError
from ..model import RobotParameters, linearize
from . import linear
from .figures import draw_all
from .study import full_study, to_jsonable
from .trajectory import load_trajectory, preset_trajectory

__all__ = ["configure_parser", "command", "analysis_json", "build_document", "write_report"]


# --- command line -----------------------------------------------------------------------------


def configure_parser(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--trajectory",
        metavar="FILE.csv",
        help="a trajectory.csv written by `brachiation-cosim run`",
    )
    source.add_argument(
        "--preset",
        metavar="NAME",
        help="run this preset on the fly (default: paper); 'free-swing' is the open-loop swing",
    )
    parser.add_argument("--out", metavar="DIR", default="analysis", help="output directory")
    fmu = parser.add_mutually_exclusive_group()
    fmu.add_argument(
        "--fmu",
        metavar="FILE.fmu",
        help="plant FMU for the linearization comparison (default: the project's FMU, built "
        "if needed)",
    )
    fmu.add_argument(
        "--no-fmu",
        action="store_true",
        help="skip the FMU: compare the analytic Jacobians with finite differences only",
    )


def _fmu_path(args: argparse.Namespace) -> tuple[Path | None, str]:
    if args.no_fmu:
        return None, "--no-fmu given"
    if args.fmu:
        path = Path(args.fmu)
        if not path.is_file():
            raise ConfigError(f"--fmu: no such file {path}")
        return path, ""
    try:
        from ..fmu import default_fmu_path
    except ImportError:
        return None, "the FMU module is not available"
    try:
        return Path(default_fmu_path()), ""
    except Exception as exc:  # noqa: BLE001 - a missing compiler must not stop the report
        return None, f"the FMU could not be built ({' '.join(str(exc).split())})"


def command(args: argparse.Namespace) -> int:
    with progress.stage("trajectory"):
        if args.trajectory:
            trajectory = load_trajectory(args.trajectory)
        else:
            trajectory = preset_trajectory(args.preset or "paper")
    out = Path(args.out)
    fmu_path, why_not = _fmu_path(args)
    params = trajectory.params or RobotParameters()
    with progress.stage("linearisations and controllability along it"):
        study = full_study(trajectory, params, fmu_path)
    if fmu_path is None:
        study["fmu_note"] = why_not
    with progress.stage("report and figures"):
        paths = write_report(study, out)
    summary = study_summary(study)
    print(f"analysis of {trajectory.source}")
    print(
        f"  ctrb rank along the trajectory: min {summary['min_rank']} "
        f"({summary['deficient_samples']} of {summary['samples']} samples below 6)"
    )
    print(f"  start pose: ctrb rank {study['start_pose']['ctrb_rank']} of 6")
    print(f"  2-sample gripper reach (eq. 7): at most {1e3 * summary['reach_fd_max']:.2f} mm")
    for key, (value, _) in study["linearization_comparison"].max_disagreement.items():
        print(f"  {key}: max relative disagreement {value:.2e}")
    for name, path in paths.items():
        print(f"  wrote {path}  ({name})")
    return 0


# --- summaries --------------------------------------------------------------------------------


def _fmt(value: float, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return str(value)
    if value == 0:
        return "0"
    if 1e-3 <= abs(value) < 1e4:
        return f"{value:.{digits}g}"
    return f"{value:.{max(digits - 1, 1)}e}"


def _mm(value_m: float, reference_m: float | None = None) -> str:
    """A length in mm; 0 when it is below 1e-9 of ``reference_m`` (rounding, not geometry)."""
    if reference_m is not None and abs(value_m) <= 1e-9 * abs(reference_m):
        return "0"
    return _fmt(1e3 * value_m)


def _complex(value) -> str:
    re_, im = (value.real, value.imag) if isinstance(value, complex) else value
    if abs(im) < 1e-12:
        return _fmt(re_, 4)
    sign = "+" if im >= 0 else "-"
    return f"{_fmt(re_, 4)} {sign} {_fmt(abs(im), 4)}j"


def study_summary(study: dict) -> dict:
    """The handful of numbers the report's summary quotes."""
    traj = study["trajectory"]
    fd = traj["forward_difference"]
    ranks = np.asarray(fd["ctrb_rank"])
    time = np.asarray(traj["time_s"])
    sv = np.asarray(fd["ctrb_singular_values"])
    reach_fd = traj["two_sample_reach_forward_difference"]
    reach_zoh = traj["two_sample_reach_zoh"]
    gram = study["gramian"]["from_start"]
    gram_fast = study["gramian"]["from_fastest"]
    full_rank_at = [int(n) for n, r in zip(gram["horizon"], gram["rank"], strict=True) if r == 6]
    full_rank_fast = [
        int(n) for n, r in zip(gram_fast["horizon"], gram_fast["rank"], strict=True) if r == 6
    ]
    # The state that dominates the weakest mode most often (first of its dominant states).
    states = Counter(label.split("/")[0] for label in fd["pbh_weakest_states"]).most_common(1)[0]
    disc = {r["sample_time_s"]: r for r in study["discretization_comparison"]["rows"]}
    T = traj["sample_time_s"]
    nearest = min(disc, key=lambda t: abs(math.log(t / T)))
    return {
        "samples": int(len(ranks)),
        "min_rank": int(ranks.min()),
        "deficient_samples": int(np.sum(ranks < 6)),
        "deficient_times": time[ranks < 6],
        "median_smallest_sv": float(np.median(sv[:, -1])),
        "median_condition": float(np.median(sv[:, 0] / sv[:, -1])),
        "median_weakest_pbh": float(np.median(fd["pbh_weakest_sigma"])),
        "weakest_states": states[0],
        "weakest_states_share": states[1] / len(ranks),
        "reach_fd_max": float(np.max(reach_fd["max_reach_m"])),
        "reach_fd_median": float(np.median(reach_fd["max_reach_m"])),
        "reach_fd_thin_max": float(np.max(reach_fd["thinnest_half_width_m"])),
        "reach_zoh_max": float(np.max(reach_zoh["max_reach_m"])),
        "reach_zoh_thin_max": float(np.max(reach_zoh["thinnest_half_width_m"])),
        "gramian_full_rank_from_start": full_rank_at[0] if full_rank_at else None,
        "gramian_full_rank_from_fastest": full_rank_fast[0] if full_rank_fast else None,
        "disc_at_T": disc[nearest],
    }


def analysis_json(study: dict) -> dict:
    """The machine-readable result: everything of the study that is not a figure."""
    traj = study["trajectory"]
    comparison = study["linearization_comparison"]

    def point(entry: dict) -> dict:
        keys = (
            "name",
            "state",
            "torque_Nm",
            "residual_acceleration",
            "ctrb_rank",
            "ctrb_singular_values",
            "ctrb_tolerance",
            "ctrb_condition",
            "continuous_ctrb_rank",
            "continuous_ctrb_singular_values",
            "eigenvalues",
            "damping",
            "unstable_eigenvalues",
            "weakest_mode",
            "pbh_discrete",
            "stabilizable",
            "lqr",
            "continuous_gramian",
        )
        result = {key: entry[key] for key in keys}
        for extra in (
            "acceleration_rad_s2",
            "gripper_position_m",
            "two_sample_reach_m",
            "unscaled_continuous_ctrb_rank",
            "uncontrollable_left_null_space",
            "predicted_left_null_space",
            "null_space_max_principal_angle_rad",
        ):
            if extra in entry:
                result[extra] = entry[extra]
        return result

    fd = traj["forward_difference"]
    document = {
        "settings": {
            "state_scale": linear.state_scale(),
            "input_scale_Nm": study["parameters"]["tau_max"],
            "rank_tolerance": "sigma_max * max(rows, cols) * eps (numpy.linalg.matrix_rank)",
            "pbh_relative_tolerance": linear.PBH_RELATIVE_TOLERANCE,
            "discretization_along_trajectory": "forward difference, eq. 7 (also ZOH)",
            "discretization_at_points": "exact zero-order hold",
            "parameters": study["parameters"],
        },
        "trajectory": {
            "source": traj["source"],
            "samples": traj["samples"],
            "sample_time_s": traj["sample_time_s"],
            "time_s": traj["time_s"],
            "ctrb_rank": fd["ctrb_rank"],
            "ctrb_smallest_singular_value": np.asarray(fd["ctrb_singular_values"])[:, -1],
            "ctrb_singular_values": fd["ctrb_singular_values"],
            "ctrb_rank_zoh": traj["zoh"]["ctrb_rank"],
            "pbh_weakest_sigma": fd["pbh_weakest_sigma"],
            "pbh_weakest_eigenvalue": fd["pbh_weakest_eigenvalue"],
            "two_sample_gripper_reach_m": traj["two_sample_reach_forward_difference"],
            "two_sample_gripper_reach_zoh_m": traj["two_sample_reach_zoh"],
        },
        "gramian": {
            "full_swing_samples": study["gramian"]["full_swing_samples"],
            **{
                key: {
                    "start_index": part["start_index"],
                    "horizon": part["horizon"],
                    "rank": part["rank"],
                    "condition": part["condition"],
                    "eigenvalues": part["eigenvalues"],
                }
                for key, part in study["gramian"].items()
                if isinstance(part, dict)
            },
        },
        "gripper_reach": study["gripper_reach"],
        "equilibria": [point(entry) for entry in study["equilibria"]],
        "equilibrium_family": study["equilibrium_family"],
        "start_pose": point(study["start_pose"]),
        "linearization_comparison": {
            **comparison.as_dict(),
            "per_sample": comparison.per_sample,
            "time_s": comparison.time,
            "figure": "figures/linearization_comparison.png",
        },
        "discretization_comparison": {
            **study["discretization_comparison"],
            "figure": "figures/discretization_error.png",
        },
    }
    if "fmu_note" in study:
        document["linearization_comparison"]["fmu_note"] = study["fmu_note"]
    return to_jsonable(document)


# --- the document -----------------------------------------------------------------------------


def _table(header: list[str], rows: list[list[str]]) -> tuple:
    return ("table", header, rows)


def build_document(study: dict, figures: dict[str, Path]) -> list[tuple]:
    """The report as blocks: ("h", level, text), ("p", text), ("ul", items), ("table", ...),
    ("img", path, caption). Rendered to Markdown and HTML by :func:`write_report`."""
    s = study_summary(study)
    traj = study["trajectory"]
    params = study["parameters"]
    T = traj["sample_time_s"]
    tau = params["tau_max"]
    start = study["start_pose"]
    hanging = study["equilibria"][0]
    comparison = study["linearization_comparison"]
    disc = s["disc_at_T"]
    gram = study["gramian"]
    eqs = study["equilibria"]
    family_minima = [
        m for b in study["equilibrium_family"]["branches"].values() for m in b["local_minima"]
    ]
    n_lost = sum(not m["controllable"] for m in family_minima)
    n_lost_unstable = sum(not m["controllable"] and m["unstable"] for m in family_minima)
    n_ctrb = sum(e["ctrb_rank"] == 6 for e in eqs)
    n_stab = sum(bool(e["stabilizable"]) for e in eqs)
    weak_z = complex(*hanging["weakest_mode"]["eigenvalue"])
    hanging_freq = abs(np.log(weak_z).imag) / T  # discrete eigenvalue back to rad/s
    slowest_freq = min(abs(complex(*e)) for e in to_jsonable(hanging["eigenvalues"]))
    angle = start["null_space_max_principal_angle_rad"]
    momentum_match = angle is not None and angle < 1e-6
    target = np.array([2 * params["l"], 0.0])  # the paper preset's target, x = 2 l on the line
    start_gripper = np.asarray(start["gripper_position_m"])
    target_distance = float(np.linalg.norm(target - start_gripper))
    reach_x, reach_y = (float(v) for v in start["two_sample_reach_m"])
    blocks: list[tuple] = [("h", 1, "Controllability and linearization of the brachiation robot")]

    worst = max(v for v, _ in comparison.max_disagreement.values())
    blocks += [
        ("h", 2, "Summary"),
        (
            "ul",
            [
                f"Trajectory: {traj['source']}; {traj['samples']} samples at T = {_fmt(T)} s.",
                f"The three linearizations agree to {_fmt(worst)} (largest relative "
                f"disagreement of [f_x, f_u] over {comparison.as_dict()['samples_compared']} "
                "samples).",
                f"The paper's forward difference (eq. 7) is off the exact zero-order hold by "
                f"{_fmt(100 * disc['A_relative_error'])} % of the increment A - I and "
                f"{_fmt(100 * disc['B_relative_error'])} % of B at T = "
                f"{_fmt(disc['sample_time_s'])} s; the error is first order in T relative to "
                "the increment (second order in absolute terms).",
                f"Along the trajectory, (A(k), B(k)) has full rank 6 at "
                f"{s['samples'] - s['deficient_samples']} of {s['samples']} samples; the "
                f"exceptions ({s['deficient_samples']}) are at t = "
                f"{', '.join(_fmt(t) for t in s['deficient_times'][:8]) or 'none'} s. Full rank "
                f"is not strength: the median condition number of the (scaled) controllability "
                f"matrix is {_fmt(s['median_condition'])}.",
                f"One input cannot steer six states in two samples: W_2 has rank "
                f"{int(gram['from_start']['rank'][1])}, and W_N reaches rank 6 only at N = "
                f"{s['gramian_full_rank_from_start']} from the start "
                f"({s['gramian_full_rank_from_fastest']} mid-swing).",
                f"Within 2 samples (the paper's LMPC horizon, used here whatever controller "
                f"ran the trajectory), full torque ({_fmt(tau)} N m) moves "
                f"the free gripper by at most {_fmt(1e3 * s['reach_fd_max'])} mm in the "
                f"prediction model (eq. 7; median {_fmt(1e3 * s['reach_fd_median'])} mm)"
                + (
                    ", and only along one line: with forward differences the reachable set of "
                    "the gripper in 2 samples is a segment."
                    if _mm(s["reach_fd_thin_max"], s["reach_fd_max"]) == "0"
                    else f"; the reachable set is at most {_mm(s['reach_fd_thin_max'])} mm thin."
                ),
                f"At the start pose (-pi, 0, 0) the linearization has rank "
                f"{start['ctrb_rank']} of 6"
                + (
                    ": the torque at joint 2 cannot change the momenta conjugate to the two "
                    "passive joints to first order"
                    if start["ctrb_rank"] == 4 and momentum_match
                    else ""
                )
                + (
                    "; the pair is stabilizable there."
                    if start["stabilizable"]
                    else "; the pair is not stabilizable there"
                    + ("." if start["lqr"]["designed"] else " and a discrete LQR design fails.")
                ),
                f"Of the {len(eqs)} equilibria tabulated, {n_ctrb} are controllable (rank 6) and "
                f"{n_stab} stabilizable; along the held-body family of equilibria "
                f"{n_lost} isolated points have an uncontrollable mode ({n_lost_unstable} of "
                f"them unstable, so not stabilizable); the weakest mode at the hanging pose "
                "oscillates at "
                f"{_fmt(hanging_freq)} rad/s (the slowest of its modes: {_fmt(slowest_freq)} "
                f"rad/s), relative PBH sigma {_fmt(hanging['weakest_mode']['pbh_sigma_min'])}.",
            ],
        ),
    ]

    blocks += [
        ("h", 2, "Setup, scaling and tolerances"),
        (
            "p",
            f"Parameters: m1 = {params['m1']} kg, m2 = {params['m2']} kg, m3 = {params['m3']} "
            f"kg, l = {params['l']} m, g = {params['g']} m/s^2, viscous friction "
            f"{params['fv1']}, {params['fv2']}, {params['fv3']} N m s/rad, tau_max = {tau} N m. "
            f"All ranks and singular values are of scaled pairs: angles in units of pi rad, "
            f"rates in units of {_fmt(linear.RATE_SCALE)} rad/s, torque in units of tau_max. "
            "The numerical rank counts singular values above sigma_max * n * eps (the "
            "floating-point limit, numpy's matrix_rank default); a mode is uncontrollable in "
            f"the PBH test when sigma_min([lambda I - A, B]) / sigma_max < sqrt(eps) = "
            f"{_fmt(linear.PBH_RELATIVE_TOLERANCE)} (computed eigenvalues are only that "
            "accurate for a multiple eigenvalue). Along the trajectory the pairs are the "
            "paper's forward difference (eq. 7), the pairs an N = 2 LMPC predicts with; at "
            "equilibria the exact zero-order hold.",
        ),
    ]

    note = comparison.note + (f" ({study['fmu_note']})" if "fmu_note" in study else "")
    blocks += [
        ("h", 2, "Three linearizations compared"),
        (
            "p",
            "The Jacobians of f at every compared sample, from the Python model's analytic "
            "chain rule, from the FMU's own directional derivatives (Model Exchange, one seed "
            "per state and the input), and by central differences (step eps^(1/3) max(|z|, 1)). "
            f"Note: {note}.",
        ),
        _table(
            ["pair", "largest relative disagreement", "at t (s)"],
            [
                [key, _fmt(value), _fmt(when)]
                for key, (value, when) in comparison.max_disagreement.items()
            ],
        ),
        ("img", figures["linearization_comparison"], "Per-sample disagreement."),
    ]

    disc_rows = study["discretization_comparison"]["rows"]
    slopes = study["discretization_comparison"]["slopes"]
    blocks += [
        ("h", 2, "Forward difference against the exact zero-order hold"),
        (
            "p",
            "Eq. 7 takes A = I + T f_x and B = T f_u. The exact ZOH is "
            "expm(T [[f_x, f_u], [0, 0]]). The difference is T^2 f_x^2 / 2 in A and "
            "T^2 f_x f_u / 2 in B to leading order; in particular eq. 7's B has no angle "
            "rows, so in the prediction model a torque reaches the angles one sample late. "
            f"Fitted log-log slopes (T <= 0.01 s): |dA| {_fmt(slopes['A_error'])}, |dB| "
            f"{_fmt(slopes['B_error'])}, relative |dA|/|A - I| {_fmt(slopes['A_relative_error'])}"
            f", |dB|/|B| {_fmt(slopes['B_relative_error'])} (maximum over "
            f"{study['discretization_comparison']['samples']} samples spread over the "
            "trajectory, scaled units).",
        ),
        _table(
            ["T (s)", "|dA|", "|dA| / |A - I|", "|dB|", "|dB| / |B|"],
            [
                [
                    _fmt(r["sample_time_s"]),
                    _fmt(r["A_error"]),
                    _fmt(r["A_relative_error"]),
                    _fmt(r["B_error"]),
                    _fmt(r["B_relative_error"]),
                ]
                for r in disc_rows[::2]
            ],
        ),
        ("img", figures["discretization_error"], "Discretization error against T."),
    ]

    fd = traj["forward_difference"]
    same_rank = int(np.sum(np.asarray(traj["zoh"]["ctrb_rank"]) == np.asarray(fd["ctrb_rank"])))
    blocks += [
        ("h", 2, "Controllability along the trajectory"),
        (
            "p",
            f"At every sample, the controllability matrix of the scaled (A(k), B(k)). Its "
            f"smallest singular value has median {_fmt(s['median_smallest_sv'])} against a "
            f"largest of order 1: the sixth direction is reachable in six samples only with "
            f"inputs about {_fmt(1 / max(s['median_smallest_sv'], 1e-300))} times tau_max. "
            f"The PBH test names the weakest mode; its relative sigma has median "
            f"{_fmt(s['median_weakest_pbh'])}, and at {_fmt(100 * s['weakest_states_share'])} %"
            f" of the samples its largest component is {s['weakest_states']}. The ZOH pairs "
            f"give the same ranks at {same_rank} of {s['samples']} samples.",
        ),
        ("img", figures["ctrb_singular_values"], "Controllability singular values and rank."),
    ]

    rows = []
    for key, part in (
        ("from the first sample", gram["from_start"]),
        ("mid-swing (fastest sample)", gram["from_fastest"]),
    ):
        for N in (1, 2, 3, 4, 6, 10, 20, gram["full_swing_samples"]):
            if N > len(part["rank"]):
                continue
            eig = np.asarray(part["eigenvalues"][N - 1])
            rows.append(
                [
                    key,
                    str(N),
                    _fmt(N * T),
                    str(int(part["rank"][N - 1])),
                    _fmt(eig[0]),
                    _fmt(eig[-1]),
                    _fmt(part["condition"][N - 1]),
                ]
            )
    blocks += [
        ("h", 2, "Reachability over a horizon: the Gramian of the time-varying system"),
        (
            "p",
            "W_N = sum_j Phi(k+N, k+j+1) B(k+j) B(k+j)^T Phi(k+N, k+j+1)^T for the forward-"
            "difference pairs along the trajectory (computed directly: python-control's gram "
            "only covers the infinite-horizon Gramian of a stable time-invariant system). Its "
            "range is what N inputs can reach; with one input, rank W_N <= N. The full swing "
            f"is {gram['full_swing_samples']} samples, the period of the slowest mode at the "
            "hanging pose.",
        ),
        _table(["start", "N", "N T (s)", "rank", "lambda_max", "lambda_min", "condition"], rows),
        ("img", figures["gramian_eigenvalues"], "Gramian eigenvalues against the horizon."),
    ]

    reach_rows = []
    reach = study["gripper_reach"]
    for label, key in (("first sample", ""), ("fastest sample", "_from_fastest")):
        fd_rows = {r["horizon"]: r for r in reach["forward_difference" + key]["rows"]}
        zoh_rows = {r["horizon"]: r for r in reach["zoh" + key]["rows"]}
        for N in sorted(fd_rows):
            a, b = fd_rows[N], zoh_rows[N]
            reach_rows.append(
                [
                    label,
                    str(N),
                    _fmt(N * T),
                    _mm(a["max_reach_m"]),
                    _mm(a["thinnest_half_width_m"], a["max_reach_m"]),
                    _mm(b["max_reach_m"]),
                    _mm(b["thinnest_half_width_m"], b["max_reach_m"]),
                ]
            )
    _, f_x0, f_u0 = linearize(np.asarray(start["state"]), 0.0, RobotParameters(**params))
    accel_text = ", ".join(_fmt(v) for v in np.asarray(f_u0)[3:, 0])
    blocks += [
        ("h", 2, "What a 2-sample horizon can steer"),
        (
            "p",
            "The paper's LMPC predicts 2 samples ahead with eq. 7. In that model the angles at "
            "k+1 do not depend on u(k) at all (B has no angle rows), and the angles at k+2 "
            "depend on u(k) only, through T^2 D^-1 P: u(k+1) acts on the rates only. The "
            "gripper terms of the cost therefore see one direction, J D^-1 P, of length "
            f"T^2 tau_max |J D^-1 P|. At the start pose D^-1 P = ({accel_text}) rad/s^2 "
            "per N m, and full torque moves the gripper by "
            f"{_mm(reach_x, max(reach_x, reach_y))} mm horizontally and "
            f"{_mm(reach_y)} mm vertically in {_fmt(2 * T)} s (all "
            "links lie along the line, so the gripper Jacobian has no x component). Along the "
            "whole trajectory "
            f"the 2-sample reach is at most {_fmt(1e3 * s['reach_fd_max'])} mm (eq. 7) or "
            f"{_fmt(1e3 * s['reach_zoh_max'])} mm (exact ZOH, where the reachable set is a "
            f"parallelogram at most {_fmt(1e3 * s['reach_zoh_thin_max'])} mm thin). The "
            f"target (x = 2 l on the line) is {_fmt(target_distance)} m away from the start "
            "gripper: the horizon sees "
            "a gradient, never the goal, and it cannot plan the swing that gravity must do.",
        ),
        _table(
            [
                "from",
                "N",
                "N T (s)",
                "eq. 7: farthest (mm)",
                "eq. 7: thinnest (mm)",
                "ZOH: farthest (mm)",
                "ZOH: thinnest (mm)",
            ],
            reach_rows,
        ),
        (
            "p",
            "Linear reach with |du| <= tau_max on every sample of the horizon (farthest point "
            "and half-width in the thinnest direction of the reachable set; 0 means below "
            "1e-9 of the farthest, i.e. rounding). At the first sample the gripper Jacobian "
            "has no x row, so every first-order displacement is vertical whatever N. Beyond a "
            "few tens of samples the linearization itself stops being valid.",
        ),
        ("img", figures["gripper_reach"], "Gripper reach in 2 samples, and against N."),
    ]

    eq_rows = []
    for e in study["equilibria"]:
        w = e["weakest_mode"]
        lqr = e["lqr"]
        eq_rows.append(
            [
                e["name"],
                ", ".join(_fmt(v, 4) for v in np.asarray(e["state"])[:3]),
                _fmt(e["torque_Nm"]),
                str(e["unstable_eigenvalues"]),
                f"{e['ctrb_rank']} / {e['continuous_ctrb_rank']}",
                _fmt(w["pbh_sigma_min"]),
                f"{_complex(w['eigenvalue'])} ({'/'.join(w['dominant_states'])})",
                "yes" if e["stabilizable"] else "no",
                _fmt(lqr["spectral_radius"], 5) if lqr["designed"] else "failed",
            ]
        )
    damp_rows = [
        [_complex(d["pole"]), _fmt(d["natural_frequency_rad_s"]), _fmt(d["damping_ratio"])]
        for d in hanging["damping"]
    ]
    family = study["equilibrium_family"]
    fam_rows = []
    for label, branch in family["branches"].items():
        weakest = np.asarray(branch["pbh_weakest_sigma"])
        at = float(np.degrees(np.asarray(family["body_angle_rad"])[np.argmin(weakest)]))
        unstable = sorted({int(v) for v in branch["unstable_eigenvalues"]})
        fam_rows.append(
            [
                label,
                str(int(np.min(branch["ctrb_rank"]))),
                _fmt(float(weakest.min())),
                _fmt(at),
                ", ".join(map(str, unstable)),
            ]
        )
    gram_h = hanging["continuous_gramian"]
    lost = [
        (label, m)
        for label, branch in family["branches"].items()
        for m in branch["local_minima"]
        if not m["controllable"]
    ]
    lost_unstable = [entry for entry in lost if entry[1]["unstable"]]
    blocks += [
        ("h", 2, "Equilibria"),
        (
            "p",
            "At rest the equations reduce to G(theta) = P u. Joint 3 is passive, so arm 3 "
            "must be vertical (g3 = 0); joint 1 is passive, so (m1/2 + m2 + m3) cos(theta1) "
            "+ (m2/2) cos(theta1 + theta2) = 0; and the motor holds the body at any absolute "
            "angle phi = theta1 + theta2 with u = m2 g l cos(phi) / 2 (|u| <= "
            f"{_fmt(params['m2'] * params['g'] * params['l'] / 2)} N m). So the equilibria are "
            "a one-parameter family in phi with four branches (arm 1 below or above the "
            "line, arm 3 up or down); with u = 0 it contains the eight poses with every link "
            "vertical. Each row: ctrb rank of the ZOH / continuous pair, the weakest mode "
            "(relative PBH sigma, discrete eigenvalue, dominant states), stabilizability (PBH "
            "on the modes with |z| >= 1) and the spectral radius of a discrete LQR design "
            "(Q = I, R = 1 in scaled units; below 1 is the check).",
        ),
        _table(
            [
                "equilibrium",
                "theta (rad)",
                "u (N m)",
                "unstable",
                "rank",
                "weakest PBH",
                "weakest mode",
                "stabilizable",
                "LQR rho",
            ],
            eq_rows,
        ),
        (
            "p",
            "Damping at the hanging pose (control.damp of the continuous pair): the three "
            "pendulum modes are very lightly damped by the joint friction. Its infinite-horizon "
            f"Gramian ({gram_h['method']}) has eigenvalues from "
            f"{_fmt(gram_h['eigenvalues'][0]) if gram_h['eigenvalues'] is not None else '-'}"
            " down to "
            f"{_fmt(gram_h['eigenvalues'][-1]) if gram_h['eigenvalues'] is not None else '-'}"
            " (scaled); the other equilibria are unstable, and their Gramian does not exist.",
        ),
        _table(["pole (1/s)", "natural frequency (rad/s)", "damping ratio"], damp_rows),
        (
            "img",
            figures["equilibria_eigenvalues"],
            "Open-loop eigenvalues (weakest PBH mode circled).",
        ),
        ("img", figures["lqr_closed_loop"], "Closed-loop eigenvalues of the LQR designs."),
        (
            "p",
            f"The held-body family, swept over phi on a {len(family['body_angle_rad'])}-point "
            "grid: the smallest relative PBH sigma and where it occurs, and the numbers of "
            "unstable eigenvalues seen on the branch.",
        ),
        _table(["branch", "min rank", "min weakest PBH", "at phi (deg)", "unstable"], fam_rows),
        ("img", figures["equilibrium_family"], "Weakest PBH sigma along the held-body family."),
        (
            "p",
            "Refining every local minimum of that curve between its grid neighbours shows "
            f"{len(lost)} isolated equilibria where a mode is uncontrollable (relative PBH "
            f"sigma below sqrt(eps)); {len(lost_unstable)} of them with an unstable mode, "
            "i.e. not stabilizable. This is generic for a one-parameter family: for a real "
            "eigenvalue the input coupling w^T B of its left eigenvector is a real function of "
            "phi, and where it changes sign it passes through zero."
            if lost
            else "Refining every local minimum of that curve between its grid neighbours "
            "finds no equilibrium of the family where a mode becomes uncontrollable.",
        ),
    ]
    if lost:
        blocks.append(
            _table(
                ["branch", "phi (deg)", "PBH sigma", "mode s (1/s)", "states", "unstable"],
                [
                    [
                        label,
                        _fmt(math.degrees(m["body_angle_rad"]), 6),
                        _fmt(m["pbh_sigma_min"]),
                        _complex(m["continuous_eigenvalue"]),
                        "/".join(m["dominant_states"]),
                        "yes" if m["unstable"] else "no",
                    ]
                    for label, m in lost
                ],
            )
        )

    acc = np.asarray(start["acceleration_rad_s2"])
    start_weakest = _complex(start["weakest_mode"]["eigenvalue"])
    weak_value = complex(*start["weakest_mode"]["eigenvalue"])
    multiplicity = sum(
        abs(complex(*m["eigenvalue"]) - weak_value) < 1e-6 for m in start["pbh_discrete"]
    )
    blocks += [
        ("h", 2, "At the paper's start pose"),
        (
            "p",
            "The start pose (-pi, 0, 0) at rest is not an equilibrium: gravity accelerates the "
            f"joints at ({', '.join(_fmt(v) for v in acc)}) rad/s^2, so the LMPC linearizes "
            "around a moving point and keeps the affine term. Every link lies along the "
            "line, so the gravity torques do not change with the angles to first order and "
            "f_x = [[0, I], [0, -D^-1 F_v]]. The controllability matrix has rank "
            f"{start['ctrb_rank']} (ZOH) / {start['continuous_ctrb_rank']} (continuous) of 6; "
            "singular values (ZOH, scaled): "
            f"{', '.join(_fmt(v) for v in start['ctrb_singular_values'])}. "
            f"The {6 - start['continuous_ctrb_rank']} missing directions are the left null "
            "space of the controllability matrix; theory predicts "
            "it to be spanned by (fv_i e_i, D e_i) for the passive joints i = 1, 3, i.e. the "
            "quantities p_i + fv_i theta_i with p = D omega, the momenta conjugate to theta1 "
            "and theta3, which an internal torque at joint 2 cannot change. The computed null "
            f"space matches that prediction to a principal angle of {_fmt(angle)} rad. "
            "What the linearization can reach: the 4-dimensional complement (the body joint "
            "and the rates it drives); what it cannot: any change of those two momenta. They "
            "change only through gravity, which here acts as a constant (the affine term), not "
            f"as feedback. The weakest PBH mode is z = {start_weakest}"
            f" with relative sigma {_fmt(start['weakest_mode']['pbh_sigma_min'])} and PBH "
            f"defect {start['weakest_mode']['pbh_defect']} (of its multiplicity "
            f"{multiplicity}): on the unit circle and uncontrollable, so the pair is not "
            "stabilizable and dlqr fails "
            f"({start['lqr']['message'] or 'no message'}).",
        ),
    ]
    return blocks


# --- rendering --------------------------------------------------------------------------------


def _markdown(blocks: list[tuple], base: Path) -> str:
    lines: list[str] = []
    for block in blocks:
        kind = block[0]
        if kind == "h":
            lines += ["#" * block[1] + " " + block[2], ""]
        elif kind == "p":
            lines += [block[1], ""]
        elif kind == "ul":
            lines += [f"- {item}" for item in block[1]] + [""]
        elif kind == "table":
            header, rows = block[1], block[2]
            lines.append("| " + " | ".join(header) + " |")
            lines.append("|" + "|".join("---" for _ in header) + "|")
            lines += ["| " + " | ".join(row) + " |" for row in rows]
            lines.append("")
        elif kind == "img":
            rel = Path(block[1]).relative_to(base).as_posix()
            lines += [f"![{block[2]}]({rel})", "", f"*{block[2]}*", ""]
    return "\n".join(lines)


def _inline(text: str) -> str:
    escaped = html.escape(text)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", escaped)


_STYLE = (
    "body{font-family:sans-serif;max-width:1000px;margin:2em auto;line-height:1.45;"
    "padding:0 1em}table{border-collapse:collapse;margin:1em 0;font-size:90%}"
    "td,th{border:1px solid #bbb;padding:3px 7px;text-align:left}th{background:#eee}"
    "img{max-width:100%}figcaption{font-style:italic;font-size:90%}"
)


def _html(blocks: list[tuple]) -> str:
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>Controllability and linearization report</title>",
        f"<style>{_STYLE}</style></head><body>",
    ]
    for block in blocks:
        kind = block[0]
        if kind == "h":
            parts.append(f"<h{block[1]}>{_inline(block[2])}</h{block[1]}>")
        elif kind == "p":
            parts.append(f"<p>{_inline(block[1])}</p>")
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in block[1]) + "</ul>")
        elif kind == "table":
            head = "".join(f"<th>{_inline(h)}</th>" for h in block[1])
            body = "".join(
                "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in row) + "</tr>"
                for row in block[2]
            )
            parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif kind == "img":
            data = base64.b64encode(Path(block[1]).read_bytes()).decode("ascii")
            parts.append(
                f'<figure><img alt="{html.escape(block[2])}" src="data:image/png;base64,{data}">'
                f"<figcaption>{_inline(block[2])}</figcaption></figure>"
            )
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(study: dict, out: Path) -> dict[str, Path]:
    """Write figures, report.md, report.html and analysis.json to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures = draw_all(study, out / "figures")
    blocks = build_document(study, figures)
    paths = {
        "report.md": out / "report.md",
        "report.html": out / "report.html",
        "analysis.json": out / "analysis.json",
    }
    paths["report.md"].write_text(_markdown(blocks, out))
    paths["report.html"].write_text(_html(blocks))
    document = analysis_json(study)
    document["figures"] = {name: path.relative_to(out).as_posix() for name, path in figures.items()}
    paths["analysis.json"].write_text(json.dumps(document, indent=1))
    return paths
