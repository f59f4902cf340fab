"""The recall dashboard: server-rendered HTML pages with inline SVG (no scripts, no external assets).

An index page lists the maps and their traversals with links to each query traversal's page; a traversal's
page shows its AR@N, the recall curve (N up to the database size: past it every query has seen every place),
a map of the queries with metre axes and a scale bar, and one row per query (rank of the first true place,
top-1 score, how far the top-1 place lies from the query's true position; with ``?verify=true`` also the top-1
registration and the pose error it gives).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from html import escape
from urllib.parse import quote, urlencode

import numpy as np

from gspr_service.store.evaluation import QueryOutcome, RecallEvaluation


@dataclass(frozen=True)
class ChartStyle:
    width: int = 520
    height: int = 360
    margin: int = 48
    hit: str = "#1a9850"
    miss: str = "#d73027"
    skipped: str = "#999999"
    database: str = "#4575b4"
    axis: str = "#333333"
    point_radius: float = 3.5


STYLE = ChartStyle()


@dataclass(frozen=True)
class TraversalSummary:
    name: str
    role: str
    places: int


@dataclass(frozen=True)
class MapSummary:
    name: str
    descriptor_dim: int
    model_id: str | None
    traversals: list[TraversalSummary]


PAGE_STYLE = """body{font-family:sans-serif;margin:24px;color:#222} .row{display:flex;gap:32px;flex-wrap:wrap}
figure{margin:0} figcaption{font-weight:bold;margin-bottom:4px} .legend{max-width:%dpx}
table{border-collapse:collapse} th,td{padding:4px 12px;border-bottom:1px solid #ddd;text-align:left}
td.num{text-align:right;font-variant-numeric:tabular-nums}""" % STYLE.width


def _page(title: str, body: str) -> str:
    return (f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8"><title>{title}</title>\n'
            f"<style>{PAGE_STYLE}</style>\n</head><body>\n<h1>{title}</h1>\n{body}\n</body></html>\n")


def nice_step(span: float, ticks: int = 5) -> float:
    """A 1, 2 or 5 x 10^k step that cuts ``span`` into about ``ticks`` intervals."""
    if span <= 0:
        return 1.0
    raw = span / ticks
    base = 10 ** math.floor(math.log10(raw))
    return next(f * base for f in (1, 2, 5, 10) if f * base >= raw)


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
    step = max(1, int(nice_step(n)))
    ticks = "".join(
        f'<text x="{px(i):.1f}" y="{h - m + 16}" text-anchor="middle" font-size="11">{i + 1}</text>'
        for i in range(n) if i == 0 or (i + 1) % step == 0 or i == n - 1
    )
    points = " ".join(f"{px(i):.1f},{py(v):.1f}" for i, v in enumerate(curve))
    dots = "".join(f'<circle cx="{px(i):.1f}" cy="{py(v):.1f}" r="2.5" fill="{s.database}"/>'
                   for i, v in enumerate(curve))
    return (
        f'<svg id="recall-curve" xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" role="img" '
        f'aria-label="recall curve" data-points="{len(curve)}">{grid}{ticks}'
        f'<polyline fill="none" stroke="{s.database}" stroke-width="2" points="{points}"/>{dots}'
        f'<text x="{w / 2}" y="{h - 8}" text-anchor="middle" font-size="12">N (top-N places)</text>'
        f'<text x="14" y="{h / 2}" transform="rotate(-90 14 {h / 2})" text-anchor="middle" font-size="12">'
        f'AR@N (%)</text></svg>'
    )


def _outcome_class(o: QueryOutcome) -> str:
    if not o.has_positive:
        return "skipped"
    return "hit" if o.first_hit == 1 else "miss"


def _hits_map_svg(ev: RecallEvaluation, s: ChartStyle = STYLE) -> str:
    w, h, m = s.width, s.height, s.margin
    xy = [ev.database_xy] + [np.array([[o.x, o.y] for o in ev.outcomes]).reshape(-1, 2)]
    allxy = np.concatenate(xy) if sum(len(a) for a in xy) else np.zeros((1, 2))
    lo, hi = allxy.min(axis=0), allxy.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 1.0))
    pad = 3 * s.point_radius  # markers stay clear of the axes
    scale = min(w - 2 * m, h - 2 * m) / span * (1 - 2 * pad / min(w - 2 * m, h - 2 * m))  # px per metre, both axes
    ox = m + ((w - 2 * m) - (hi[0] - lo[0]) * scale) / 2  # centre the drawing in the frame
    oy = m + ((h - 2 * m) - (hi[1] - lo[1]) * scale) / 2

    def to_px(x: float, y: float) -> tuple[float, float]:
        return ox + (x - lo[0]) * scale, h - oy - (y - lo[1]) * scale  # north up

    parts = []
    # axes: x (east) along the bottom, y (north) along the left, ticks every nice step in map metres
    step = nice_step(span)
    x0, x1 = lo[0] - (ox - m) / scale, lo[0] + (w - m - ox) / scale  # map metres at the frame's edges
    y0, y1 = lo[1] - (oy - m) / scale, lo[1] + (h - m - oy) / scale
    parts.append(f'<g id="axes" stroke="{s.axis}" shape-rendering="crispEdges">'
                 f'<line x1="{m}" y1="{h - m}" x2="{w - m}" y2="{h - m}"/><line x1="{m}" y1="{m}" x2="{m}" '
                 f'y2="{h - m}"/></g>')
    for v in np.arange(math.ceil(x0 / step) * step, x1 + 1e-9, step):
        cx, _ = to_px(v, 0.0)
        parts.append(f'<line x1="{cx:.1f}" y1="{h - m}" x2="{cx:.1f}" y2="{h - m + 4}" stroke="{s.axis}"/>'
                     f'<text class="tick-x" x="{cx:.1f}" y="{h - m + 15}" text-anchor="middle" '
                     f'font-size="10">{v:g}</text>')
    for v in np.arange(math.ceil(y0 / step) * step, y1 + 1e-9, step):
        _, cy = to_px(0.0, v)
        parts.append(f'<line x1="{m - 4}" y1="{cy:.1f}" x2="{m}" y2="{cy:.1f}" stroke="{s.axis}"/>'
                     f'<text class="tick-y" x="{m - 6}" y="{cy + 3:.1f}" text-anchor="end" font-size="10">{v:g}'
                     f'</text>')
    parts.append(f'<text x="{w / 2}" y="{h - m + 30}" text-anchor="middle" font-size="12">x (m)</text>'
                 f'<text x="12" y="{h / 2}" transform="rotate(-90 12 {h / 2})" text-anchor="middle" '
                 f'font-size="12">y (m)</text>')
    for x, y in ev.database_xy:
        cx, cy = to_px(x, y)
        parts.append(f'<circle cx="{cx:.1f}" cy="{cy:.1f}" r="2" fill="{s.database}" fill-opacity="0.5"/>')
    for o in ev.outcomes:
        cx, cy = to_px(o.x, o.y)
        cls = _outcome_class(o)
        colour = {"skipped": s.skipped, "hit": s.hit, "miss": s.miss}[cls]
        if cls == "miss" and o.top1_xy is not None:
            tx, ty = to_px(*o.top1_xy)
            parts.append(f'<line x1="{cx:.1f}" y1="{cy:.1f}" x2="{tx:.1f}" y2="{ty:.1f}" stroke="{s.miss}" '
                         'stroke-opacity="0.4"/>')
        parts.append(f'<circle class="{cls}" cx="{cx:.1f}" cy="{cy:.1f}" r="{s.point_radius}" fill="{colour}"/>')
    bar = nice_step(span, 4)
    bar_px = bar * scale
    scalebar = (f'<g id="scale-bar"><line x1="{w - m - bar_px:.1f}" y1="{m - 16}" x2="{w - m}" y2="{m - 16}" '
                f'stroke="{s.axis}" stroke-width="3"/>'
                f'<text x="{w - m - bar_px / 2:.1f}" y="{m - 22}" text-anchor="middle" font-size="11">{bar:g} m'
                f'</text></g>')
    return (f'<svg id="hits-map" xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" role="img" '
            f'aria-label="map of hits and misses"><rect width="{w}" height="{h}" fill="#fafafa"/>'
            f'{"".join(parts)}{scalebar}</svg>')


def _fmt(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _pose_cells(o: QueryOutcome) -> str:
    if o.pose is None:
        return '<td>-</td><td class="num">-</td><td class="num">-</td><td class="num">-</td>'
    if not o.pose.verified:
        return (f'<td title="{escape(o.pose.reason or "")}">no: {escape(o.pose.reason or "")}</td>'
                '<td class="num">-</td><td class="num">-</td><td class="num">-</td>')
    return (f'<td>yes</td><td class="num">{_fmt(o.pose.fitness, 2)}</td>'
            f'<td class="num">{_fmt(o.pose.translation_error_m, 2)}</td>'
            f'<td class="num">{_fmt(o.pose.yaw_error_deg, 2)}</td>')


def _query_table(ev: RecallEvaluation) -> str:
    """One row per query: the rank of its first place within the radius (searched up to the curve's N),
    its top-1 place's score and distance from the query's true position; with ``verify``, the top-1
    registration's fitness and the pose error it gives."""
    checked = any(o.pose is not None for o in ev.outcomes)
    rows = []
    for o in ev.outcomes:
        cls = _outcome_class(o)
        rank = str(o.first_hit) if o.first_hit is not None else ("-" if cls == "skipped" else "not found")
        rows.append(f'<tr class="q-{cls}"><td class="num">{o.window_index if o.window_index is not None else "-"}'
                    f'</td><td class="num">{o.place_id}</td><td class="num">{rank}</td>'
                    f'<td class="num">{_fmt(o.top1_score, 3)}</td><td class="num">{_fmt(o.top1_m, 1)}</td>'
                    f"<td>{cls}</td>{_pose_cells(o) if checked else ''}</tr>")
    head = ("<tr><th>window</th><th>place</th><th>rank of first true place</th><th>top-1 score</th>"
            "<th>top-1 metres off</th><th>outcome</th>"
            + ("<th>top-1 verified</th><th>fitness</th><th>pose error (m)</th><th>yaw error (deg)</th>"
               if checked else "") + "</tr>")
    return f'<table id="query-table">{head}{"".join(rows)}</table>'


def render_dashboard(map_name: str, traversal: str, ev: RecallEvaluation, recall_at: tuple[int, ...],
                     index_href: str | None = None, verify_href: str | None = None) -> str:
    """A query traversal's page; ``verify_href`` (when the page was not verified) links to the same page with
    each query registered against its top-1 place."""
    rows = "".join(f"<tr><th>AR@{n}</th><td>{ev.recall_at(n):.1f} %</td></tr>" for n in recall_at)
    legend = (f'<span style="color:{STYLE.hit}">&#9679; found at top-1</span> &nbsp; '
              f'<span style="color:{STYLE.miss}">&#9679; missed (line to the top-1 place)</span> &nbsp; '
              f'<span style="color:{STYLE.skipped}">&#9679; no database place within {ev.radius_m:g} m</span> &nbsp; '
              f'<span style="color:{STYLE.database}">&#9679; database places</span>')
    title = f"gspr recall: {escape(map_name)} / {escape(traversal)}"
    n_db = len(ev.database_xy)
    curve = ev.curve[: max(1, min(len(ev.curve), n_db))]
    back = f'<p><a href="{escape(index_href)}">all maps</a></p>\n' if index_href else ""
    verify_note = (f'<p><a href="{escape(verify_href)}">Verify each query against its top-1 place</a> for the pose '
                   "error (one registration per query).</p>\n" if verify_href else "")
    body = (f"{back}<p>{len(ev.outcomes)} queries, {ev.evaluated} evaluated at {ev.radius_m:g} m, {n_db} database "
            f"places.</p>\n<table id=\"recall-table\">{rows}</table>\n"
            f'<div class="row"><figure><figcaption>Recall curve (N up to the {n_db} database places)</figcaption>'
            f"{_recall_curve_svg(curve)}</figure>\n"
            f"<figure><figcaption>Queries (ground-truth positions, metres in the map frame)</figcaption>"
            f'{_hits_map_svg(ev)}<p class="legend">{legend}</p></figure></div>\n'
            f"<h2>Queries</h2>\n{verify_note}{_query_table(ev)}")
    return _page(title, body)


def dashboard_href(map_name: str, traversal: str, api_key: str | None, verify: bool = False) -> str:
    params = {"traversal": traversal} | ({"verify": "true"} if verify else {}) | ({"api_key": api_key} if api_key
                                                                                 else {})
    return f"/v1/maps/{quote(map_name)}/dashboard?{urlencode(params)}"


def index_href(api_key: str | None) -> str:
    return "/v1/dashboard" + (f"?{urlencode({'api_key': api_key})}" if api_key else "")


def render_index(maps: list[MapSummary], api_key: str | None = None) -> str:
    """Every map with its traversals; a query traversal links to its recall page (carrying the browser's
    ``api_key`` along, since a browser sends no header)."""
    rows = []
    for m in maps:
        for i, t in enumerate(m.traversals or [TraversalSummary("-", "-", 0)]):
            cell = escape(t.name)
            if t.role == "query":
                cell = f'<a href="{escape(dashboard_href(m.name, t.name, api_key))}">{cell}</a>'
            head = (f'<td rowspan="{max(len(m.traversals), 1)}">{escape(m.name)}</td>'
                    f'<td rowspan="{max(len(m.traversals), 1)}" class="num">{m.descriptor_dim}</td>'
                    f'<td rowspan="{max(len(m.traversals), 1)}">{escape(m.model_id or "-")}</td>') if i == 0 else ""
            rows.append(f"<tr>{head}<td>{cell}</td><td>{escape(t.role)}</td><td class=\"num\">{t.places}</td></tr>")
    head = ("<tr><th>map</th><th>descriptor dim</th><th>model id</th><th>traversal</th><th>role</th>"
            "<th>places</th></tr>")
    body = (f"<p>{len(maps)} map{'' if len(maps) == 1 else 's'}. A query traversal's name opens its recall page.</p>\n"
            f'<table id="maps-table">{head}{"".join(rows)}</table>')
    return _page("gspr maps", body)
