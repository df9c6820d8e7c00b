"""The report's figures, drawn with matplotlib from the numbers alone (numbers.py,
thresholds.py): each one a PNG and an SVG that a paper can include. Nothing here computes a
count; a figure shows the numbers the page's tables give.

matplotlib's object interface (`Figure`, no pyplot): no backend or global state is chosen for
the caller, and a figure is freed as soon as it is saved."""

from __future__ import annotations

import io
import itertools
from collections.abc import Iterator
from typing import Any

import matplotlib
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

PASS, FAIL, UNKNOWN, LINE = "#4c78a8", "#e45756", "#bab0ac", "#222222"
FRAMES = "#54a24b"
PAST = "#9ecae9"  # a shot past a check
STAGE_COLOURS = ["#4c78a8", "#f58518", "#e45756", "#72b7b2", "#54a24b", "#eeca3b", "#b279a2",
                 "#ff9da6", "#9d755d"]
DPI = 110
CHAR_IN = 0.068  # inches a character of a label takes, about (9 pt DejaVu Sans)
# SVG text kept as text (searchable, editable, and half the time of drawing each glyph's path)
STYLE = {"svg.hashsalt": "wsvdcurate", "svg.fonttype": "none", "font.size": 9,
         "axes.spines.top": False, "axes.spines.right": False}


def save(figure: Figure) -> dict[str, bytes]:
    """The figure as PNG and SVG bytes (the SVG without a date, so a rerun gives the same)."""
    found = {}
    for kind in ("png", "svg"):
        buffer = io.BytesIO()
        figure.savefig(buffer, format=kind, dpi=DPI,
                       metadata={"Date": None} if kind == "svg" else {"Software": None})
        found[kind] = buffer.getvalue()
    return found


def _frame(width: float, height: float, left: float = 0.8, right: float = 0.25,
           top: float = 0.45, bottom: float = 0.55) -> Figure:
    """A figure with fixed margins, in inches. (matplotlib's layout engines measure every label
    again at each save: with them a figure took twice as long to draw.)"""
    figure = Figure(figsize=(width, height))
    figure.subplots_adjust(left=left / width, right=1 - right / width, top=1 - top / height,
                           bottom=bottom / height)
    return figure


def _label_margin(labels: list[str]) -> float:
    """The left margin, inches, that bar labels need."""
    return 0.3 + CHAR_IN * max((len(label) for label in labels), default=4)


def _hspace(figure: Figure, panels: int, gap: float) -> float:
    """subplots' hspace (a share of a panel's height) for `gap` inches between panels."""
    params = figure.subplotpars
    height = (params.top - params.bottom) * figure.get_figheight()
    return gap * panels / max(height - gap * (panels - 1), 0.1)


def funnel_figure(steps: list[dict[str, Any]]) -> Figure:
    """One bar a step, a panel per unit (sources, videos, shots), count and share on each."""
    units = [u for u in ("sources", "videos", "shots") if any(s["unit"] == u for s in steps)]
    rows = [[s for s in steps if s["unit"] == u] for u in units]
    height = 0.6 + 0.55 * len(units) + 0.3 * sum(len(r) for r in rows)
    figure = _frame(8, height, left=_label_margin([s["step"] for s in steps]), top=0.4,
                    bottom=0.45)
    axes = figure.subplots(len(units), 1, squeeze=False, gridspec_kw={
        "height_ratios": [len(r) for r in rows], "hspace": _hspace(figure, len(units), 0.55)})[:, 0]
    for ax, unit, of in zip(axes, units, rows, strict=True):
        names = [s["step"] for s in of][::-1]
        counts = [s["count"] for s in of][::-1]
        colours = [PAST if s["step"].startswith("past") else PASS for s in of][::-1]
        ax.barh(names, counts, color=colours)
        top = max(counts) or 1
        for y, s in enumerate(of[::-1]):
            share = f" ({s['share_of_previous']:.0%})" if "share_of_previous" in s else ""
            ax.text(s["count"] + top * 0.01, y, f"{s['count']:,}{share}", va="center")
        ax.set_xlim(0, top * 1.25)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel(unit)
    frames = next((s["count"] for s in steps if s["unit"] == "frames"), 0)
    figure.suptitle(f"From sources to frames: {frames:,} frames kept")
    return figure


def reasons_figure(reasons: list[dict[str, Any]]) -> Figure:
    """Each reason's count, coloured by (and labelled with) the stage that gave it."""
    names = [f"{r['code']} ({r['stage']}, {r['level']})" for r in reasons]
    figure = _frame(8, 1.1 + 0.3 * max(len(reasons), 1), left=_label_margin(names), top=0.35,
                    bottom=0.5)
    ax = figure.subplots()
    stages = list(dict.fromkeys(r["stage"] for r in reasons))
    colour = {s: STAGE_COLOURS[i % len(STAGE_COLOURS)] for i, s in enumerate(stages)}
    ax.barh(names[::-1], [r["count"] for r in reasons][::-1],
            color=[colour[r["stage"]] for r in reasons][::-1])
    for y, r in enumerate(reasons[::-1]):
        ax.text(r["count"], y, f" {r['count']:,}", va="center")
    ax.set_xlim(0, max((r["count"] for r in reasons), default=1) * 1.15)
    ax.set_xlabel("rejections")
    ax.set_title("Reasons, by stage")
    return figure


def _bars(ax: Any, histogram: dict[str, list[float]], threshold: float | None,
          rejects: str) -> None:
    """A histogram, its bins on the failing side of the threshold in FAIL's colour."""
    edges, counts = histogram["edges"], histogram["counts"]
    lefts, widths = edges[:-1], [b - a for a, b in itertools.pairwise(edges)]
    centres = [a + w / 2 for a, w in zip(lefts, widths, strict=True)]
    colours = [PASS if threshold is None else
               (FAIL if (c < threshold if rejects == "below" else c > threshold) else PASS)
               for c in centres]
    ax.bar(lefts, counts, width=widths, align="edge", color=colours, edgecolor="white",
           linewidth=0.3)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    if threshold is not None:
        ax.axvline(threshold, color=LINE, linestyle="--", linewidth=1)


def check_figure(check: dict[str, Any]) -> Figure:
    """A check's metric over the shots it measured, the threshold drawn, the count either
    side; and its curve under it (accepted shots and kept frames as the threshold moves)."""
    figure = _frame(7, 5.6, left=0.75, right=0.75, top=0.55, bottom=1.0)
    top, bottom = figure.subplots(2, 1, sharex=True, gridspec_kw={"hspace": 0.08})
    _bars(top, check["histogram"], check["threshold"], check["rejects"])
    t = check["threshold"]
    what = "shots" if check["code"] != "static" else "kept frames"
    if "fail" in check:
        line = (f"{check['fail']:,} fail ({check['code']}, {check['rejects']} {t:g}), "
                f"{check['pass']:,} pass; within 10 %: {check['near_fail']} fail, "
                f"{check['near_pass']} pass") if t is not None else "no threshold recorded"
        if check["not_measured"]:
            line += f"; {check['not_measured']:,} never measured"
    else:
        line = (f"{check['measured']:,} kept frames (those under {t:g} were dropped and are "
                "not in the tables)") if t is not None else ""
    top.set_title(f"{check['key']}: {check['metric']} over {check['measured']:,} {what}\n{line}")
    top.set_ylabel(what)
    _curve(bottom, check["curve"])
    bottom.set_xlabel(f"{check['metric']} ({check['key']})")
    return figure


def _curve(ax: Any, curve: dict[str, Any]) -> None:
    """Accepted shots (with the shots that cannot be known as a band above them) and kept frames
    (with the frames a rerun would make for the shots won back, dashed) against the threshold."""
    points = curve["points"]
    x = [p["threshold"] for p in points]
    accepted = [p["accepted"] for p in points]
    ceiling = [p["accepted"] + p["unknown"] for p in points]
    ax.plot(x, accepted, color=PASS, drawstyle="steps-post", label="accepted shots")
    if any(p["unknown"] for p in points):
        ax.fill_between(x, accepted, ceiling, color=UNKNOWN, alpha=0.6, step="post",
                        label="unknown: a check never measured them")
    ax.set_ylabel("accepted shots")
    ax.set_ylim(bottom=0)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    frames = ax.twinx()
    frames.plot(x, [p["frames"] for p in points], color=FRAMES, drawstyle="steps-post",
                label="kept frames")
    if any(p["frames_to_make"] for p in points):
        frames.plot(x, [p["frames"] + p["frames_to_make"] for p in points], color=FRAMES,
                    linestyle=":", drawstyle="steps-post",
                    label="with the frames a rerun would make (estimate)")
    frames.set_ylabel("kept frames")
    frames.set_ylim(bottom=0)
    frames.spines["right"].set_visible(True)
    if curve["threshold"] is not None:
        ax.axvline(curve["threshold"], color=LINE, linestyle="--", linewidth=1)
    handles = ax.get_legend_handles_labels()
    more = frames.get_legend_handles_labels()
    ax.legend(handles[0] + more[0], handles[1] + more[1], frameon=False, fontsize=7, ncol=2,
              loc="upper center", bbox_to_anchor=(0.5, -0.2))


def histogram_figure(histogram: dict[str, list[float]] | None, title: str, xlabel: str,
                     ylabel: str) -> Figure:
    figure = _frame(7, 2.8, left=0.75, top=0.35, bottom=0.55)
    ax = figure.subplots()
    if histogram is not None:
        _bars(ax, histogram, None, "below")
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return figure


def groups_figure(groups: list[dict[str, Any]], title: str) -> Figure:
    """Shots and accepted shots of each group, with the acceptance."""
    figure = _frame(8, 1.1 + 0.36 * max(len(groups), 1),
                    left=_label_margin([str(g["group"]) for g in groups]), top=0.35, bottom=0.5)
    ax = figure.subplots()
    names = [g["group"] for g in groups][::-1]
    ax.barh(names, [g["shots"] for g in groups][::-1], color=UNKNOWN)
    ax.barh(names, [g["accepted"] for g in groups][::-1], color=PASS)
    for y, g in enumerate(groups[::-1]):
        share = f" ({g['acceptance']:.0%})" if g["acceptance"] is not None else ""
        ax.text(g["shots"], y, f" {g['accepted']:,} of {g['shots']:,}{share}", va="center")
    ax.set_xlim(0, max((g["shots"] for g in groups), default=1) * 1.35 or 1)
    ax.set_xlabel("shots")
    ax.set_title(f"{title}: accepted (blue) of all (grey)")
    return figure


def figures(numbers: dict[str, Any]) -> Iterator[tuple[str, dict[str, bytes]]]:
    """Every figure of the report: (name, {"png": ..., "svg": ...})."""
    dataset = numbers["dataset"]
    drawn = [
        ("funnel", lambda: funnel_figure(numbers["funnel"])),
        ("reasons", lambda: reasons_figure(numbers["reasons"])),
        *((f"check-{c['metric']}", lambda c=c: check_figure(c)) for c in numbers["checks"]),
        ("check-static", lambda: check_figure(numbers["static"])),
        ("disparity-range", lambda: histogram_figure(
            dataset["disparity_range_histogram"], "Disparity range of the accepted shots",
            "disparity range (px at the working width)", "shots")),
        ("clip-length", lambda: histogram_figure(
            dataset["clip_seconds"], "Length of the accepted shots (clips)", "seconds",
            "clips")),
        ("per-format", lambda: groups_figure(numbers["per_format"], "Shots by format")),
        ("per-site", lambda: groups_figure(numbers["per_source"]["site"], "Shots by site")),
    ]
    for name, draw in drawn:
        with matplotlib.rc_context(STYLE):  # (left before the caller runs again)
            made = save(draw())
        yield name, made
