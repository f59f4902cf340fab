"""Route dependencies: service state, database session, caller and role, the map in the path, raw bodies."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Iterator, Literal

from fastapi import Depends, Path, Request, Security
from fastapi.security import APIKeyHeader, APIKeyQuery
from sqlalchemy.orm import Session

from gspr_service.api.errors import ApiError
from gspr_service.api.schemas.maps import NAME_PATTERN
from gspr_service.api.schemas.window import MSGPACK_TYPES
from gspr_service.core.security import Principal
from gspr_service.state import ServiceState
from gspr_service.store.models import Map
from gspr_service.store.places import get_map

api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="client or admin API key")
api_key_query = APIKeyQuery(name="api_key", auto_error=False, description="API key, for pages opened in a browser")


def get_state(request: Request) -> ServiceState:
    return request.app.state.service


StateDep = Annotated[ServiceState, Depends(get_state)]


def get_session(state: StateDep) -> Iterator[Session]:
    with state.sessions() as session:
        yield session


#: closed when the route function returns, before the response is sent: a transaction a route leaves open (a
#: read after its commit takes SQLite's write lock) must not outlive it, nor block the idempotency store that
#: records the response before sending it.
SessionDep = Annotated[Session, Depends(get_session, scope="function")]


def get_read_session(state: StateDep) -> Iterator[Session]:
    with state.read_sessions() as session:
        yield session


#: a session for routes that only read: on SQLite it takes no write lock, so reads never queue on one another.
ReadSessionDep = Annotated[Session, Depends(get_read_session, scope="function")]


def _authenticate(state: ServiceState, key: str | None) -> Principal:
    if not key:
        raise ApiError(401, "an API key is required", "X-API-Key", {"WWW-Authenticate": "ApiKey"})
    principal = state.keys.lookup(key)
    if principal is None:
        raise ApiError(401, "unknown API key", "X-API-Key", {"WWW-Authenticate": "ApiKey"})
    return principal


def require_client(state: StateDep, key: Annotated[str | None, Security(api_key_header)]) -> Principal:
    """Any valid key: client keys query, admin keys may do everything."""
    return _authenticate(state, key)


def require_admin(state: StateDep, key: Annotated[str | None, Security(api_key_header)]) -> Principal:
    principal = _authenticate(state, key)
    if not principal.is_admin:
        raise ApiError(403, "this route needs an admin key", "X-API-Key")
    return principal


def require_client_or_query_key(
    state: StateDep,
    key: Annotated[str | None, Security(api_key_header)],
    query_key: Annotated[str | None, Security(api_key_query)],
) -> Principal:
    """As ``require_client``, also accepting ``?api_key=`` so that a dashboard opens in a browser."""
    return _authenticate(state, key or query_key)


ClientDep = Annotated[Principal, Depends(require_client)]
AdminDep = Annotated[Principal, Depends(require_admin)]

MapName = Annotated[str, Path(alias="map", pattern=NAME_PATTERN, description="map name")]


def map_or_404(map_name: MapName, session: ReadSessionDep) -> Map:
    m = get_map(session, map_name)
    session.commit()  # end the read now
    if m is None:
        raise ApiError(404, f"no map named {map_name!r}", "map")
    session.expunge(m)  # detached: a route may use it with its own (writing) session
    return m


MapDep = Annotated[Map, Depends(map_or_404)]


@dataclass(frozen=True)
class RawBody:
    data: bytes
    format: Literal["msgpack", "json"]


async def raw_window_body(request: Request) -> RawBody:
    """The request body as bytes with its wire format, read under the size limit."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type in MSGPACK_TYPES:
        fmt: Literal["msgpack", "json"] = "msgpack"
    elif content_type == "application/json":
        fmt = "json"
    else:
        raise ApiError(415, f"expected application/msgpack or application/json, got {content_type or 'none'!r}",
                       "Content-Type")
    data = await request.body()
    if not data:
        raise ApiError(422, "is empty", "body")
    return RawBody(data, fmt)


BodyDep = Annotated[RawBody, Depends(raw_window_body)]
