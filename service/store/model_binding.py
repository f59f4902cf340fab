"""Which model a map's descriptors belong to (``maps.model_id``, gspr.gdg.identity), and the checks where
descriptors meet a map: a descriptor of another model scores meaninglessly low instead of failing, so every
path that adds or compares descriptors names its model and a mismatch is refused (409, both ids named).

A map is bound once: at creation to the server's model, or, for maps created before ids existed (or on a
server whose pipeline did not load), by the first window query, ingested window or batch of described places
that names a model. The server refuses to start against a map bound to another model (``bound_elsewhere``).
"""

from __future__ import annotations

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from gspr_service.core.errors import Conflict
from gspr_service.store.models import Map


def check_model(m: Map, model_id: str | None, field: str = "model_id") -> None:
    """Refuse ``model_id`` for a map bound to another model (no-op when either is unknown)."""
    _check(m.name, m.model_id, model_id, field)


def _check(name: str, held: str | None, model_id: str | None, field: str) -> None:
    if model_id and held and model_id != held:
        raise Conflict(field, f"map {name!r} holds descriptors of model {held}, not {model_id}; "
                              "descriptors of different models are not comparable")


def check_server_model(server_model_id: str | None, model_id: str | None, field: str = "model_id") -> None:
    """Refuse binding a map to another model than the server's (it would then refuse to start against it)."""
    if model_id and server_model_id and model_id != server_model_id:
        raise Conflict(field, f"this server describes with model {server_model_id}, not {model_id}")


def require_model(session: Session, m: Map, model_id: str | None, field: str = "model_id") -> None:
    """:func:`check_model`, then bind an unbound map to ``model_id`` in ``session`` (committed with the caller's
    write). The update is conditional, so of two concurrent first uses with different models one is refused."""
    check_model(m, model_id, field)
    if not model_id or m.model_id is not None:
        return
    bound = session.execute(update(Map).where(Map.id == m.id, Map.model_id.is_(None)).values(model_id=model_id))
    if bound.rowcount == 0:  # bound meanwhile: check against what it was bound to
        _check(m.name, session.scalar(select(Map.model_id).where(Map.id == m.id)), model_id, field)


def bound_elsewhere(session: Session, model_id: str) -> list[tuple[str, str]]:
    """(map name, model id) of every map bound to a model other than ``model_id``."""
    rows = session.execute(select(Map.name, Map.model_id).where(Map.model_id.is_not(None),
                                                                 Map.model_id != model_id).order_by(Map.name))
    return [(name, mid) for name, mid in rows]
