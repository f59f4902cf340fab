"""Places of a map, its recall against a query traversal, and the recall dashboard."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Security
from fastapi.responses import HTMLResponse
from sqlalchemy import select

from gspr_service.api.deps import (ClientDep, MapDep, ReadSessionDep, StateDep, api_key_query,
                              require_client_or_query_key)
from gspr_service.api.errors import ApiError
from gspr_service.api.schemas.errors import error_responses
from gspr_service.api.schemas.health import RecallReport
from gspr_service.api.schemas.maps import MAX_ID, NAME_PATTERN, PLACES_PAGE_MAX, PlaceOut, PlacePage
from gspr_service.core.security import Principal
from gspr_service.state import ServiceState
from gspr_service.store.evaluation import RecallEvaluation, check_poses, evaluate_traversal
from gspr_service.store.models import Map, Place, Traversal
from gspr_service.store.places import get_traversal
from gspr_service.store.vectors import descriptor_from_bytes
from gspr_service.web.dashboard import dashboard_href, index_href, render_dashboard

router = APIRouter(prefix="/v1/maps/{map}", tags=["maps"])

TraversalParam = Annotated[str, Query(pattern=NAME_PATTERN, description="a query traversal of this map")]
RadiusParam = Annotated[float | None, Query(gt=0, le=1000, description="success radius (m); default 9")]


def _place_out(m: Map, p: Place, traversal: str, descriptor: bool) -> PlaceOut:
    return PlaceOut(id=p.id, map=m.name, traversal=traversal, window_index=p.window_index, window_id=p.window_id,
                    timestamp=p.timestamp, pose=list(p.pose),
                    descriptor=descriptor_from_bytes(p.descriptor).tolist() if descriptor else None)


DescriptorParam = Annotated[bool, Query(description="include the descriptors")]


@router.get("/places", response_model=PlacePage, summary="A map's places, a page at a time (ascending id)",
            responses=error_responses(401, 404, 422))
def list_places(_: ClientDep, m: MapDep, session: ReadSessionDep,
                start: Annotated[int, Query(ge=0, le=MAX_ID, description="first place id to return; 0 from the "
                                                                         "start")] = 0,
                limit: Annotated[int, Query(ge=1, le=PLACES_PAGE_MAX, description="places per page")] = 100,
                descriptor: DescriptorParam = False) -> PlacePage:
    # keyset pagination on the primary key: a page costs the same at any depth, and places added or deleted
    # meanwhile never shift the pages after them
    rows = session.execute(select(Place, Traversal.name).join(Traversal, Traversal.id == Place.traversal_id)
                           .where(Place.map_id == m.id, Place.id >= start).order_by(Place.id)
                           .limit(limit + 1)).all()
    more = len(rows) > limit
    page = [_place_out(m, p, name, descriptor) for p, name in rows[:limit]]
    return PlacePage(places=page, next_start=page[-1].id + 1 if more else None)


@router.get("/places/{place_id}", response_model=PlaceOut, summary="One place of a map",
            responses=error_responses(401, 404, 422))
def get_place(_: ClientDep, m: MapDep, session: ReadSessionDep, place_id: Annotated[int, Path(ge=1, le=MAX_ID)],
              descriptor: DescriptorParam = False) -> PlaceOut:
    p = session.get(Place, place_id)
    if p is None or p.map_id != m.id:
        raise ApiError(404, f"map {m.name!r} has no place {place_id}", "place_id")
    return _place_out(m, p, session.get(Traversal, p.traversal_id).name, descriptor)


def _evaluate(state: ServiceState, session, m: Map, traversal: str, radius: float | None) -> RecallEvaluation:
    t = get_traversal(session, m.id, traversal)
    if t is None:
        raise ApiError(404, f"map {m.name!r} has no traversal {traversal!r}", "traversal")
    if t.role != "query":
        raise ApiError(422, f"traversal {traversal!r} is a database traversal; evaluate a query traversal",
                       "traversal")
    max_n = max(state.settings.recall_curve_max_n, *state.settings.recall_at)
    return evaluate_traversal(session, state.indexes, m, t, radius or state.settings.recall_radius_m, max_n)


@router.get("/metrics/recall", response_model=RecallReport, summary="AR@N of a query traversal against the map",
            responses=error_responses(401, 404, 422))
def recall(_: ClientDep, m: MapDep, state: StateDep, session: ReadSessionDep, traversal: TraversalParam,
           radius: RadiusParam = None) -> RecallReport:
    ev = _evaluate(state, session, m, traversal, radius)
    return RecallReport(map=m.name, traversal=traversal, radius_m=ev.radius_m, queries=len(ev.outcomes),
                        evaluated=ev.evaluated, recall={str(n): ev.recall_at(n) for n in state.settings.recall_at},
                        curve=ev.curve)


@router.get("/dashboard", response_class=HTMLResponse, summary="Recall dashboard (HTML with inline SVG)",
            responses={200: {"content": {"text/html": {"schema": {"type": "string"}}}, "description": "The page"},
                       **error_responses(401, 404, 422)})
def dashboard(_: Annotated[Principal, Depends(require_client_or_query_key)], m: MapDep, state: StateDep,
              session: ReadSessionDep, traversal: TraversalParam, radius: RadiusParam = None,
              verify: Annotated[bool, Query(description="register each query against its top-1 place and show "
                                                    "the pose error (one registration per query)")] = False,
              api_key: Annotated[str | None, Security(api_key_query)] = None) -> HTMLResponse:
    ev = _evaluate(state, session, m, traversal, radius)
    if verify:
        ev = check_poses(session, m, ev)
    again = None if verify else dashboard_href(m.name, traversal, api_key, verify=True)
    return HTMLResponse(render_dashboard(m.name, traversal, ev, state.settings.recall_at, index_href(api_key),
                                         again))
