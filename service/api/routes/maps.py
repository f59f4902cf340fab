"""Admin: create, list, inspect and delete maps."""

from __future__ import annotations

from fastapi import APIRouter, Response
from sqlalchemy import select

from gspr_service.api.deps import AdminDep, MapDep, SessionDep, StateDep
from gspr_service.api.errors import ApiError
from gspr_service.api.schemas.errors import error_responses
from gspr_service.api.schemas.maps import MapCreate, MapList, MapOut
from gspr_service.api.schemas.verification import VerificationThresholds
from gspr_service.state import ServiceState
from gspr_service.store.models import Map
from gspr_service.store.model_binding import check_server_model
from gspr_service.store.places import delete_map_rows, get_map, map_counts, map_thresholds, set_map_thresholds

router = APIRouter(prefix="/v1/admin/maps", tags=["admin: maps"])

AUTH = (401, 403)


def map_out(state: ServiceState, session, m: Map) -> MapOut:
    n_t, n_p = map_counts(session, m.id)
    return MapOut(name=m.name, descriptor_dim=m.descriptor_dim, model_id=m.model_id, description=m.description,
                  created_at=m.created_at,
                  traversals=n_t, places=n_p, searchable=state.indexes.size(m.id, m.descriptor_dim))


@router.post("", status_code=201, response_model=MapOut, summary="Create a map",
             responses=error_responses(*AUTH, 409, 413, 422))
def create_map(body: MapCreate, _: AdminDep, state: StateDep, session: SessionDep) -> MapOut:
    if get_map(session, body.name) is not None:
        raise ApiError(409, f"a map named {body.name!r} exists", "name")
    dim = body.descriptor_dim or state.settings.descriptor_dim
    server = state.model_id if dim == state.settings.descriptor_dim else None  # a map of another size: not its
    check_server_model(server, body.model_id, "body.model_id")
    m = Map(name=body.name, descriptor_dim=dim, description=body.description, model_id=body.model_id or server)
    session.add(m)
    session.commit()
    return map_out(state, session, m)


@router.get("", response_model=MapList, summary="List maps", responses=error_responses(*AUTH))
def list_maps(_: AdminDep, state: StateDep, session: SessionDep) -> MapList:
    maps = session.scalars(select(Map).order_by(Map.name)).all()
    return MapList(maps=[map_out(state, session, m) for m in maps])


@router.get("/{map}", response_model=MapOut, summary="Inspect a map", responses=error_responses(*AUTH, 404, 422))
def get_map_route(_: AdminDep, m: MapDep, state: StateDep, session: SessionDep) -> MapOut:
    return map_out(state, session, m)


@router.delete("/{map}", status_code=204, summary="Delete a map with its traversals, places and jobs",
               responses=error_responses(*AUTH, 404, 422))
def delete_map(_: AdminDep, m: MapDep, state: StateDep, session: SessionDep) -> Response:
    map_id = m.id
    delete_map_rows(session, m)
    session.commit()
    state.indexes.drop(map_id)
    return Response(status_code=204)


def _thresholds_out(stored: dict | None) -> VerificationThresholds:
    from gspr.verify import VerifyThresholds

    values = VerifyThresholds.from_dict(stored) if stored else VerifyThresholds()
    return VerificationThresholds(**values.to_dict(), stored=stored is not None)


@router.get("/{map}/verification", response_model=VerificationThresholds,
            summary="The thresholds a map's window queries are verified with (its own or the defaults)",
            responses=error_responses(*AUTH, 404, 422))
def get_verification(_: AdminDep, m: MapDep, session: SessionDep) -> VerificationThresholds:
    return _thresholds_out(map_thresholds(session, m.id))


@router.put("/{map}/verification", response_model=VerificationThresholds,
            summary="Store a map's verification thresholds (calibrated on validation data)",
            responses=error_responses(*AUTH, 404, 413, 422))
def put_verification(body: VerificationThresholds, _: AdminDep, m: MapDep, session: SessionDep) -> VerificationThresholds:
    if body.confident_fitness < body.unknown_fitness:
        raise ApiError(422, "must be at least unknown_fitness", "body.confident_fitness")
    values = body.model_dump(exclude={"stored"})
    set_map_thresholds(session, m.id, values)
    session.commit()
    return _thresholds_out(values)
