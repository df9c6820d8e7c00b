"""OUT/report/index.html: the report's numbers as tables beside its figures, on one page that
opens from disk with nothing fetched (its styles are inline, its figures are files beside it,
it runs no script). Every number of the overview carries `data-number="overview.<key>"`, so a
test (or a script) reads the page's numbers back."""

from __future__ import annotations

from html import escape
from typing import Any

STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 0 auto; max-width: 1100px; padding: 1em;
       color: #222; }
h1 { font-size: 1.5em; } h2 { margin-top: 2em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: .5em 0 1em; }
td, th { padding: .2em .7em; border-bottom: 1px solid #eee; text-align: left; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; }
figcaption { color: #555; font-size: .9em; }
.overview { display: flex; flex-wrap: wrap; gap: 1.5em; }
.overview div { background: #f4f6f8; padding: .5em 1em; border-radius: 4px; }
.overview b { display: block; font-size: 1.4em; }
.note { color: #666; }
"""


def _number(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:,.4g}" if abs(value) < 1000 else f"{value:,.0f}"
    if isinstance(value, int):
        return f"{value:,}"
    return escape(str(value))


def _share(value: float | None) -> str:
    return "-" if value is None else f"{value:.1%}"


def table(headers: list[str], rows: list[list[Any]], numbers: set[int] | None = None) -> str:
    """An HTML table; the columns in `numbers` (their indices) right-aligned."""
    numbers = numbers if numbers is not None else set(range(1, len(headers)))
    head = "".join(f"<th>{escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(
        f"<td class=n>{cell}</td>" if i in numbers else f"<td>{cell}</td>"
        for i, cell in enumerate(row)) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def figure(name: str, caption: str) -> str:
    """A figure of the report: its SVG shown, both files linked."""
    return (f'<figure data-figure="{escape(name)}"><img src="{escape(name)}.svg" '
            f'alt="{escape(caption)}"><figcaption>{escape(caption)} '
            f'(<a href="{escape(name)}.png">PNG</a>, <a href="{escape(name)}.svg">SVG</a>)'
            "</figcaption></figure>")


def _overview(o: dict[str, Any]) -> str:
    def tagged(key: str, value: Any) -> str:
        return f'<span data-number="overview.{escape(key)}">{_number(value)}</span>'

    boxes = "".join(f"<div><b>{tagged(k, o[k])}</b>{label}</div>" for k, label in (
        ("videos", "videos"), ("shots", "shots"), ("shots_accepted", "accepted shots"),
        ("frames", "frames kept"), ("overrides", "verdicts by hand")))
    parts = [f"<div class=overview>{boxes}</div>"]
    for key, title in (("by_status", "videos by status"), ("by_format", "videos by format"),
                       ("reasons", "reasons"), ("errors", "errors")):
        if o[key]:
            parts.append(f"<p>{title}: " + ", ".join(
                f"{escape(k)} {tagged(f'{key}.{k}', v)}" for k, v in o[key].items()) + "</p>")
    return "".join(parts)


def _dataset(d: dict[str, Any]) -> str:
    def counts(found: dict[str, int]) -> str:
        return ", ".join(f"{escape(k)} {v:,}" for k, v in list(found.items())[:8]) or "-"

    def spread(q: dict[str, float] | None) -> str:
        return "-" if q is None else (f"median {q['median']:.1f}, 5-95 % {q['p5']:.1f} to "
                                      f"{q['p95']:.1f}, range {q['min']:.1f} to {q['max']:.1f}")

    rows = [
        ["videos", _number(d["videos"])],
        ["videos with clips", _number(d["videos_with_clips"])],
        ["clips (accepted shots)", _number(d["clips"])],
        ["frames kept", _number(d["frames"])],
        ["hours of clips", _number(d["hours_of_clips"])],
        ["hours of video", _number(d["hours_of_video"])],
        ["clip length, mean (s)", _number(d["clip_seconds_mean"])],
        ["clip length, median (s)", _number(d["clip_seconds_median"])],
        ["resolutions (frame)", counts(d["resolutions"])],
        ["resolutions (one view)", counts(d["view_resolutions"])],
        ["formats", counts(d["formats"])],
        ["disparity range (px)", spread(d["disparity_range"])],
        ["smallest disparity (px)", spread(d["disparity_min"])],
        ["largest disparity (px)", spread(d["disparity_max"])],
    ]
    if "origin" in d:
        rows.append(["origin of the clips", counts(d["origin"])])
    if "rectification" in d:
        r = d["rectification"]
        rows.append(["rectified clips", f"{r['applied']:,} corrected, {r['not_applied']:,} not"])
        for name, q in r.items():
            if isinstance(q, dict):
                rows.append([escape(name.removeprefix("rectification_")), spread(q)])
    return table(["", "value"], rows, numbers=set())


def _funnel(steps: list[dict[str, Any]]) -> str:
    rows = [[escape(s["step"]), _number(s["count"]), _share(s.get("share_of_previous")),
             escape(", ".join(f"{k} {v:,}" for k, v in s.get("by", {}).items()))]
            for s in steps]
    return table(["step", "count", "of the step before", "parts"], rows, {1, 2})


def _checks(checks: list[dict[str, Any]]) -> str:
    rows = [[escape(c["key"]), escape(c["code"]), _number(c["threshold"]),
             escape(c["rejects"]), _number(c["measured"]), _number(c.get("fail")),
             _number(c.get("pass")), _number(c.get("near_fail")), _number(c.get("near_pass")),
             _number(c.get("not_measured"))] for c in checks]
    return table(["threshold", "reason", "value", "fails", "measured", "fail", "pass",
                  "near fail", "near pass", "never measured"], rows, {2, 4, 5, 6, 7, 8, 9})


def _groups(groups: list[dict[str, Any]], what: str) -> str:
    rows = [[escape(str(g["group"])), _number(g["videos"]), _number(g["stereo"]),
             _number(g["shots"]), _number(g["accepted"]), _number(g["frames"]),
             _share(g["acceptance"])] for g in groups]
    return table([what, "videos", "stereo", "shots", "accepted", "frames", "acceptance"], rows)


def _cost(cost: dict[str, Any] | None) -> str:
    if cost is None:
        return "<p class=note>The manifests record no timing.</p>"
    rows = [[escape(r["what"]), _number(r["seconds"]), _number(r["per_video"]),
             _number(r["per_kept_frame"])] for r in cost["by"]]
    return (table(["seconds of", "in all", "per video", "per kept frame"], rows)
            + f"<p class=note>Over the {cost['videos_timed']:,} videos whose manifests record "
            "it; `wall` is a video's time from its start to its manifest, in a run of many "
            "at once (no CPU time by stage is recorded).</p>")


def render(title: str, generated: str, numbers: dict[str, Any]) -> str:
    """The page's HTML."""
    checks = [*numbers["checks"], numbers["static"]]
    sources = numbers["per_source"]
    threshold_figures = "".join(figure(f"check-{c['metric']}" if c["code"] != "static"
                                       else "check-static",
                                       f"{c['key']}: the distribution and the curve")
                                for c in checks)
    body = [
        f"<h1>{escape(title)}</h1><p class=note>Made {escape(generated)} from the tables of "
        "OUT (OUT/tables); the numbers are in <a href=numbers.json>numbers.json</a>.</p>",
        _overview(numbers["overview"]),
        "<h2 id=dataset>The dataset</h2>", _dataset(numbers["dataset"]),
        figure("disparity-range", "disparity range of the accepted shots"),
        figure("clip-length", "length of the accepted shots"),
        "<h2 id=funnel>The funnel</h2>", figure("funnel", "from sources to frames kept"),
        _funnel(numbers["funnel"]),
        "<h2 id=reasons>Reasons, by stage</h2>", figure("reasons", "rejections by reason"),
        table(["stage", "reason", "level", "count"], [
            [escape(r["stage"]), escape(r["code"]), escape(r["level"]), _number(r["count"])]
            for r in numbers["reasons"]], {3}),
        "<h2 id=thresholds>Thresholds</h2>", _checks(checks), threshold_figures,
        "<h2 id=formats>Per format</h2>", figure("per-format", "shots by format"),
        _groups(numbers["per_format"], "format"),
        "<h2 id=sources>Per source</h2>", figure("per-site", "shots by site"),
        _groups(sources["site"], "site"),
        *([_groups(sources["uploader"], "uploader")] if "uploader" in sources else []),
        "<h2 id=cost>Cost</h2>", _cost(numbers["cost"]),
    ]
    return ("<!doctype html><html lang=en><head><meta charset=utf-8>"
            f"<title>{escape(title)}</title><style>{STYLE}</style></head><body>"
            + "\n".join(body) + "</body></html>\n")
