"""The dashboard's index page: every map and its traversals, linking to each query traversal's recall page."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Security
from fastapi.responses import HTMLResponse
from sqlalchemy import func, select

from gspr_service.api.deps import ReadSessionDep, api_key_query, require_client_or_query_key
from gspr_service.api.schemas.errors import error_responses
from gspr_service.core.security import Principal
from gspr_service.store.models import Map, Place, Traversal
from gspr_service.web.dashboard import MapSummary, TraversalSummary, render_index

router = APIRouter(tags=["maps"])

HTML_RESPONSE = {200: {"content": {"text/html": {"schema": {"type": "string"}}}, "description": "The page"}}


@router.get("/v1/dashboard", response_class=HTMLResponse, summary="Dashboard index: maps and traversals (HTML)",
            responses={**HTML_RESPONSE, **error_responses(401)})
def dashboard_index(_: Annotated[Principal, Depends(require_client_or_query_key)], session: ReadSessionDep,
                    api_key: Annotated[str | None, Security(api_key_query)] = None) -> HTMLResponse:
    counts = dict(session.execute(select(Place.traversal_id, func.count()).group_by(Place.traversal_id)).all())
    traversals: dict[int, list[TraversalSummary]] = {}
    for t in session.scalars(select(Traversal).order_by(Traversal.map_id, Traversal.role, Traversal.name)):
        traversals.setdefault(t.map_id, []).append(TraversalSummary(t.name, t.role, counts.get(t.id, 0)))
    maps = [MapSummary(m.name, m.descriptor_dim, m.model_id, traversals.get(m.id, []))
            for m in session.scalars(select(Map).order_by(Map.name))]
    return HTMLResponse(render_index(maps, api_key))
