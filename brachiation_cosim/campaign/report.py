"""The campaign report: ``report.md`` (figures beside it) and a self-contained ``report.html``.

Success rates come with Wilson score intervals (95 %), overall, per group, per spacing and
per number of transfers when those vary, and per varied parameter (numbers binned into
:data:`BINS` equal-width bins, other values one row each). When the number of requested
transfers varies, every rate is given per number of transfers (a single transfer and five in
a row are different questions). Figures: success against each varied parameter, histograms of
the grasp-speed and distance margins. Tables of the slowest runs and of the failed runs with
their reason or error.

When the runs carry the plant's minimum-energy reference (``energy_reference = true``), a
table gives per group, over the successful runs, the first transfer's motor energy, the
reference and their ratio (median and quartiles).

Figures are drawn on matplotlib's Agg canvas (no pyplot state) and embedded in the HTML as
base64 PNG, so ``report.html`` needs no other file.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from .runner import TABLE, read_rows, spec_of

__all__ = ["BINS", "wilson_interval", "write_report"]

#: Equal-width bins of a varied number with more distinct values than this.
BINS = 5
#: z of a two-sided 95 % interval.
Z_95 = 1.959963984540054
#: Rows of the slowest-runs table; the failed-runs table lists at most FAILED_ROWS.
SLOWEST_ROWS = 10
FAILED_ROWS = 100
FIGURE_DPI = 100


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    Parameters
    ----------
    successes, trials : int
        k of n (0 <= k <= n).
    z : float
        Standard-normal quantile (default: 95 % two-sided).

    Returns
    -------
    (low, high) : tuple of float
        Bounds of the proportion, in [0, 1]; (nan, nan) when ``trials`` is 0.
    """
    if not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return (math.nan, math.nan)
    n = float(trials)
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denominator
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def rate_text(successes: int, trials: int) -> str:
    """``"k/n = 95.0 % [88.8, 97.8]"`` (the Wilson 95 % interval, in percent)."""
    if trials == 0:
        return "-"
    low, high = wilson_interval(successes, trials)
    return (
        f"{successes}/{trials} = {100.0 * successes / trials:.1f} % "
        f"[{100.0 * low:.1f}, {100.0 * high:.1f}]"
    )


# --------------------------------------------------------------------------- grouping


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _bins(rows: list[dict[str, Any]], name: str) -> list[tuple[str, float, list[dict]]]:
    """(label, position, rows) per bin of a column: equal-width bins, or one per value."""
    present = [r for r in rows if r.get(name) is not None]
    values = [r[name] for r in present]
    if not values:
        return []
    distinct = sorted({json.dumps(v, sort_keys=True) for v in values})
    if all(_is_number(v) for v in values) and len(distinct) > BINS:
        numbers = np.array(values, dtype=float)
        edges = np.linspace(numbers.min(), numbers.max(), BINS + 1)
        index = np.clip(np.searchsorted(edges, numbers, side="right") - 1, 0, BINS - 1)
        out = []
        for b in range(BINS):
            members = [r for r, i in zip(present, index, strict=True) if i == b]
            label = f"{edges[b]:.4g} – {edges[b + 1]:.4g}"
            out.append((label, 0.5 * (edges[b] + edges[b + 1]), members))
        return out
    if all(_is_number(v) for v in values):
        keys = sorted({float(v) for v in values})
        return [(_fmt(k), k, [r for r in present if float(r[name]) == k]) for k in keys]
    return [
        (
            _fmt(json.loads(k)),
            float(i),
            [r for r in present if json.dumps(r[name], sort_keys=True) == k],
        )
        for i, k in enumerate(distinct)
    ]


def _splits(rows: list[dict[str, Any]]) -> list[tuple[str, list[dict]]]:
    """The columns of every rate table: per number of transfers when it varies, else all."""
    counts = sorted(
        {r.get("cycles_requested") for r in rows if r.get("cycles_requested") is not None}
    )
    if len(counts) > 1:
        return [
            (
                f"{c} transfer{'s' if c != 1 else ''}" if c else "no grasp requested",
                [r for r in rows if r.get("cycles_requested") == c],
            )
            for c in counts
        ]
    return [("all runs", rows)]


def _k_n(rows: Iterable[dict[str, Any]]) -> tuple[int, int]:
    rows = list(rows)
    return sum(1 for r in rows if r.get("success")), len(rows)


def _rate_table(
    title: str, label: str, buckets: list[tuple[str, list[dict]]], splits: list[str]
) -> dict[str, Any]:
    """A table: one row per bucket, one column of 'k/n = rate [CI]' per split."""
    body = []
    for name, members in buckets:
        cells = [name]
        for split in splits:
            k, n = _k_n(r for r in members if split == "all runs" or r["_split"] == split)
            cells.append(rate_text(k, n))
        body.append(cells)
    return {"title": title, "header": [label, *splits], "rows": body}


def _energy_table(buckets: list[tuple[str, list[dict]]]) -> dict[str, Any] | None:
    """Per bucket, over the successful runs that carry the plant's minimum-energy reference
    (``energy_reference = true``): the first transfer's motor energy, the reference and
    their ratio, median [quartiles]; None without such runs."""
    body = []
    for name, members in buckets:
        measured = [
            r for r in members if r.get("success") and r.get("energy_ratio") is not None
        ]
        if not measured:
            continue

        def spread(values: list[float], digits: int) -> str:
            q1, q2, q3 = np.percentile(values, [25, 50, 75])
            return f"{q2:.{digits}g} [{q1:.{digits}g}, {q3:.{digits}g}]"

        body.append([
            name,
            str(len(measured)),
            spread([r["transfer_energy_J"][0] for r in measured], 3),
            spread([r["energy_reference_J"] for r in measured], 3),
            spread([r["energy_ratio"] for r in measured], 3),
        ])
    if not body:
        return None
    return {
        "title": "Energy of the first transfer against the least energy for the plant "
        "(successful runs)",
        "header": [
            "group", "runs", "motor energy, J", "least energy (reference), J",
            "ratio",
        ],
        "rows": body,
    }


# --------------------------------------------------------------------------- figures


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=FIGURE_DPI)
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()


def _success_figure(
    name: str, label: str, rows: list[dict[str, Any]], splits: list[tuple[str, list[dict]]]
) -> bytes | None:
    bins = _bins(rows, name)
    if not bins:
        return None
    categorical = not all(_is_number(r[name]) for r in rows if r.get(name) is not None)
    fig = _figure(6.0, 3.4)
    ax = fig.add_subplot()
    offsets = np.linspace(-0.15, 0.15, len(splits)) if len(splits) > 1 else [0.0]
    width = (bins[-1][1] - bins[0][1]) / max(len(bins) - 1, 1) if len(bins) > 1 else 1.0
    for (split, members), offset in zip(splits, offsets, strict=True):
        ids = {id(r) for r in members}
        xs, ys, lows, highs = [], [], [], []
        for _, position, bucket in bins:
            k, n = _k_n(r for r in bucket if id(r) in ids)
            if n == 0:
                continue
            low, high = wilson_interval(k, n)
            xs.append(position + offset * width)
            ys.append(100.0 * k / n)
            # Clamped: at k = 0 or k = n the interval's end equals k/n only to rounding.
            lows.append(max(0.0, 100.0 * (k / n - low)))
            highs.append(max(0.0, 100.0 * (high - k / n)))
        ax.errorbar(xs, ys, yerr=[lows, highs], fmt="o-", capsize=3, label=split)
    if categorical:
        ax.set_xticks([b[1] for b in bins], [b[0] for b in bins])
    ax.set_ylim(-5, 105)
    ax.set_xlabel(label)
    ax.set_ylabel("success, % (Wilson 95 %)")
    ax.grid(True, alpha=0.3)
    if len(splits) > 1:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def _margin_figure(rows: list[dict[str, Any]]) -> bytes | None:
    panels = [
        ("speed_margin_m_s", "grasp-speed margin (success speed - worst speed), m/s", 1.0),
        ("distance_margin_m", "distance margin (success distance - worst distance), mm", 1e3),
    ]
    if not any(r.get(c) is not None for r in rows for c, _, _ in panels):
        return None
    fig = _figure(9.0, 3.2)
    for index, (column, label, scale) in enumerate(panels, 1):
        ax = fig.add_subplot(1, 2, index)
        values = [scale * r[column] for r in rows if r.get(column) is not None]
        ok = [scale * r[column] for r in rows if r.get(column) is not None and r.get("success")]
        bad = [
            scale * r[column] for r in rows if r.get(column) is not None and not r.get("success")
        ]
        if values:
            edges = np.histogram_bin_edges(values, bins=min(30, max(5, len(values) // 3)))
            ax.hist(
                [ok, bad],
                bins=edges,
                stacked=True,
                label=["success", "failure"],
                color=["tab:green", "tab:red"],
            )
        ax.axvline(0.0, color="0.3", lw=0.8, ls="--")
        ax.set_xlabel(label, fontsize=8)
        ax.set_ylabel("runs")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


# --------------------------------------------------------------------------- output


def _md_table(table: dict[str, Any]) -> str:
    lines = [f"### {table['title']}", ""] if table.get("title") else []
    lines.append("| " + " | ".join(table["header"]) + " |")
    lines.append("|" + "---|" * len(table["header"]))
    for row in table["rows"]:
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |")
    return "\n".join(lines) + "\n"


def _html_table(table: dict[str, Any]) -> str:
    title = f"<h3>{html.escape(table['title'])}</h3>\n" if table.get("title") else ""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in table["header"])
    body = "\n".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
        for row in table["rows"]
    )
    return f"{title}<table>\n<tr>{head}</tr>\n{body}\n</table>\n"


_STYLE = """
body { font-family: sans-serif; max-width: 70em; margin: 2em auto; padding: 0 1em; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.6em; text-align: left; }
th { background: #eee; }
img { max-width: 100%; }
"""


def write_report(out_dir: str | Path) -> dict[str, Path]:
    """Write ``report.md`` (with ``figures/*.png``) and ``report.html`` for a campaign dir.

    Parameters
    ----------
    out_dir : path
        A campaign directory (its journal and spec.json).

    Returns
    -------
    dict
        ``{"md": path, "html": path}``.

    Raises
    ------
    ConfigError
        The directory holds no campaign (no spec.json or no finished rows).
    """
    out_dir = Path(out_dir)
    spec = spec_of(out_dir)
    rows = read_rows(out_dir)
    if not rows:
        raise ConfigError(f"{out_dir}: no finished runs to report")
    meta_path = out_dir / "campaign.json"
    meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.is_file() else {}
    total = int(meta.get("cases", len(rows)))
    splits = _splits(rows)
    split_names = [name for name, _ in splits]
    for name, members in splits:
        for row in members:
            row["_split"] = name

    modes = {v.name: v.mode for g in spec.groups for v in g.variations}
    tables = [_rate_table("Success rate", "", [("overall", rows)], split_names)]
    if len(spec.groups) > 1:
        buckets = [(g.name, [r for r in rows if r["group"] == g.name]) for g in spec.groups]
        tables.append(_rate_table("Per group", "group", buckets, split_names))
    # The spacing is often set per group rather than varied; the number of transfers, when
    # it varies, is already the tables' columns.
    if "target_dx" not in spec.varied and len({r.get("target_dx_m") for r in rows}) > 1:
        buckets = [(lab, members) for lab, _, members in _bins(rows, "target_dx_m")]
        tables.append(_rate_table("Per spacing", "target_dx, m", buckets, split_names))
    energy = _energy_table(
        [(g.name, [r for r in rows if r["group"] == g.name]) for g in spec.groups]
    )
    if energy is not None:
        tables.append(energy)
    figures: list[tuple[str, str, bytes]] = []
    cycles_split = len(splits) > 1
    keys = {v.name: v.keys for g in spec.groups for v in g.variations}
    for name in spec.varied:
        if cycles_split and keys.get(name) == ("cycles",):
            continue  # already the columns of every table
        kind = "factor of the nominal value" if modes.get(name) == "factor" else "value"
        label = f"{name} ({kind})"
        buckets = [(lab, members) for lab, _, members in _bins(rows, name)]
        if buckets:
            tables.append(_rate_table(f"Per {name}", label, buckets, split_names))
        png = _success_figure(name, label, rows, splits)
        if png is not None:
            figures.append((f"success_{_slug(name)}.png", f"Success against {name}", png))
    margins = _margin_figure(rows)
    if margins is not None:
        figures.append(("margins.png", "Margins of the grasps (negative: failed)", margins))

    slow = sorted(rows, key=lambda r: -(r.get("wall_time_s") or 0.0))[:SLOWEST_ROWS]
    slow_table = {
        "title": f"Slowest runs (of {len(rows)})",
        "header": [
            "case",
            "group",
            "wall time, s",
            "simulated, s",
            "controller p99, ms",
            "over deadline",
            "transfers",
            "success",
        ],
        "rows": [
            [
                r["case_id"],
                r["group"],
                _fmt(r.get("wall_time_s")),
                _fmt(r.get("simulated_time_s")),
                _fmt(r.get("controller_ms_p99")),
                _fmt(r.get("deadline_misses")),
                _fmt(r.get("transfers")),
                "yes" if r.get("success") else "no",
            ]
            for r in slow
        ],
    }
    failed = [r for r in rows if not r.get("success")]
    failed_table = {
        "title": f"Failed runs ({len(failed)}"
        + (f", the first {FAILED_ROWS}" if len(failed) > FAILED_ROWS else "")
        + ")",
        "header": ["case", "group", *spec.varied, "reason", "error"],
        "rows": [
            [
                r["case_id"],
                r["group"],
                *(_fmt(r.get(n)) for n in spec.varied),
                r.get("reason") or "-",
                r.get("error") or "",
            ]
            for r in failed[:FAILED_ROWS]
        ],
    }
    errors = sum(1 for r in rows if r.get("error"))
    intro = [
        f"Campaign **{spec.name}**: {len(rows)} of {total} runs finished"
        + (
            f" ({total - len(rows)} not run yet: finish with `--resume`)"
            if len(rows) < total
            else ""
        )
        + f"; {errors} raised an error. Spec SHA-256 `{meta.get('spec_sha256', spec.hash)[:16]}`.",
        "",
        "Success: every requested grasp within the run's success distance of its target at no "
        "more than its success speed, |u| <= tau_max and the joints within +-pi throughout. "
        "Rates: k/n = rate [Wilson 95 % interval], in percent. The table of all runs: "
        f"`{TABLE}`.",
    ]
    if spec.description:
        intro.insert(0, spec.description + "\n")

    figure_dir = out_dir / "figures"
    figure_dir.mkdir(exist_ok=True)
    md = [f"# Campaign report: {spec.name}", "", *intro, ""]
    md += [_md_table(t) for t in tables]
    md.append("## Figures\n")
    for file_name, caption, png in figures:
        (figure_dir / file_name).write_bytes(png)
        md.append(f"![{caption}](figures/{file_name})\n")
    md += [_md_table(slow_table), _md_table(failed_table)]
    md_path = out_dir / "report.md"
    md_path.write_text("\n".join(md), encoding="utf-8")

    parts = [
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">',
        f"<title>Campaign report: {html.escape(spec.name)}</title>",
        f"<style>{_STYLE}</style></head><body>",
        f"<h1>Campaign report: {html.escape(spec.name)}</h1>",
    ]
    parts += [f"<p>{html.escape(p)}</p>" for p in intro if p]
    parts += [_html_table(t) for t in tables]
    parts.append("<h2>Figures</h2>")
    for _, caption, png in figures:
        data = base64.b64encode(png).decode("ascii")
        parts.append(
            f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )
    parts += [_html_table(slow_table), _html_table(failed_table), "</body></html>\n"]
    html_path = out_dir / "report.html"
    html_path.write_text("\n".join(parts), encoding="utf-8")
    for row in rows:
        row.pop("_split", None)
    return {"md": md_path, "html": html_path}


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name)
