"""The recall dashboard: one server-rendered HTML page with inline SVG (no scripts, no external assets)."""

from __future__ import annotations

from dataclasses import dataclass
from html import escape

import numpy as np

from service.store.evaluation import RecallEvaluation


@dataclass(frozen=True)
class ChartStyle:
    width: int = 520
    height: int = 360
    margin: int = 48
    hit: str = "#1a9850"
    miss: str = "#d73027"
    skipped: str = "#999999"
    database: str = "#4575b4"
    point_radius: float = 3.5


STYLE = ChartStyle()


def _recall_curve_svg(curve: list[float], s: ChartStyle = STYLE) -> str:
    w, h, m = s.width, s.height, s.margin
    n = max(len(curve), 1)

    def px(i: int) -> float:
        return m + (w - 2 * m) * (i / max(n - 1, 1))

    def py(v: float) -> float:
        return h - m - (h - 2 * m) * v / 100.0

    grid = "".join(
        f'<line x1="{m}" y1="{py(v):.1f}" x2="{w - m}" y2="{py(v):.1f}" stroke="#ddd"/>'
        f'<text x="{m - 6}" y="{py(v) + 4:.1f}" text-anchor="end" font-size="11">{v}</text>'
        for v in range(0, 101, 20)
    )
    ticks = "".join(
        f'<text x="{px(i):.1f}" y="{h - m + 16}" text-anchor="middle" font-size="11">{i + 1}</text>'
        for i in range(n) if i == 0 or (i + 1) % 5 == 0
    )
    points = " ".join(f"{px(i):.1f},{py(v):.1f}" for i, v in enumerate(curve))
    dots = "".join(f'<circle cx="{px(i):.1f}" cy="{py(v):.1f}" r="2.5" fill="{s.database}"/>' for i, v in enumerate(curve))
    return (
        f'<svg id="recall-curve" xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" role="img" '
        f'aria-label="recall curve">{grid}{ticks}'
        f'<polyline fill="none" stroke="{s.database}" stroke-width="2" points="{points}"/>{dots}'
        f'<text x="{w / 2}" y="{h - 8}" text-anchor="middle" font-size="12">N (top-N places)</text>'
        f'<text x="14" y="{h / 2}" transform="rotate(-90 14 {h / 2})" text-anchor="middle" font-size="12">'
        f'AR@N (%)</text></svg>'
    )


def _hits_map_svg(ev: RecallEvaluation, s: ChartStyle = STYLE) -> str:
    w, h, m = s.width, s.height, s.margin
    xy = [ev.database_xy] + [np.array([[o.x, o.y] for o in ev.outcomes]).reshape(-1, 2)]
    allxy = np.concatenate(xy) if sum(len(a) for a in xy) else np.zeros((1, 2))
    lo, hi = allxy.min(axis=0), allxy.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 1.0))
    scale = min(w - 2 * m, h - 2 * m) / span
    # centre the drawing in the frame
    ox = m + ((w - 2 * m) - (hi[0] - lo[0]) * scale) / 2
    oy = m + ((h - 2 * m) - (hi[1] - lo[1]) * scale) / 2

    def to_px(x: float, y: float) -> tuple[float, float]:
        return ox + (x - lo[0]) * scale, h - oy - (y - lo[1]) * scale  # north up

    parts = []
    for x, y in ev.database_xy:
        cx, cy = to_px(x, y)
        parts.append(f'<circle cx="{cx:.1f}" cy="{cy:.1f}" r="2" fill="{s.database}" fill-opacity="0.5"/>')
    for o in ev.outcomes:
        cx, cy = to_px(o.x, o.y)
        if not o.has_positive:
            colour, cls = s.skipped, "skipped"
        elif o.first_hit == 1:
            colour, cls = s.hit, "hit"
        else:
            colour, cls = s.miss, "miss"
        if cls == "miss" and o.top1_xy is not None:
            tx, ty = to_px(*o.top1_xy)
            parts.append(f'<line x1="{cx:.1f}" y1="{cy:.1f}" x2="{tx:.1f}" y2="{ty:.1f}" stroke="{s.miss}" '
                         'stroke-opacity="0.4"/>')
        parts.append(f'<circle class="{cls}" cx="{cx:.1f}" cy="{cy:.1f}" r="{s.point_radius}" fill="{colour}"/>')
    bar = 10 ** np.floor(np.log10(span / 4)) if span > 0 else 1.0
    bar_px = bar * scale
    scalebar = (f'<line x1="{m}" y1="{h - 16}" x2="{m + bar_px:.1f}" y2="{h - 16}" stroke="#333" stroke-width="2"/>'
                f'<text x="{m + bar_px + 6:.1f}" y="{h - 12}" font-size="11">{bar:g} m</text>')
    return (f'<svg id="hits-map" xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" role="img" '
            f'aria-label="map of hits and misses"><rect width="{w}" height="{h}" fill="#fafafa"/>'
            f'{"".join(parts)}{scalebar}</svg>')


def render_dashboard(map_name: str, traversal: str, ev: RecallEvaluation, recall_at: tuple[int, ...]) -> str:
    rows = "".join(f"<tr><th>AR@{n}</th><td>{ev.recall_at(n):.1f} %</td></tr>" for n in recall_at)
    legend = (f'<span style="color:{STYLE.hit}">&#9679; found at top-1</span> &nbsp; '
              f'<span style="color:{STYLE.miss}">&#9679; missed (line to the top-1 place)</span> &nbsp; '
              f'<span style="color:{STYLE.skipped}">&#9679; no database place within {ev.radius_m:g} m</span> &nbsp; '
              f'<span style="color:{STYLE.database}">&#9679; database places</span>')
    title = f"gspr recall: {escape(map_name)} / {escape(traversal)}"
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:sans-serif;margin:24px;color:#222}} .row{{display:flex;gap:32px;flex-wrap:wrap}}
figure{{margin:0}} figcaption{{font-weight:bold;margin-bottom:4px}} .legend{{max-width:{STYLE.width}px}}
table{{border-collapse:collapse}} th,td{{padding:4px 12px;border-bottom:1px solid #ddd;text-align:left}}</style>
</head><body>
<h1>{title}</h1>
<p>{len(ev.outcomes)} queries, {ev.evaluated} evaluated at {ev.radius_m:g} m, {len(ev.database_xy)} database places.</p>
<table id="recall-table">{rows}</table>
<div class="row"><figure><figcaption>Recall curve</figcaption>{_recall_curve_svg(ev.curve)}</figure>
<figure><figcaption>Queries (ground-truth positions)</figcaption>{_hits_map_svg(ev)}<p class="legend">{legend}</p></figure></div>
</body></html>
"""
