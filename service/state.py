"""What one running service holds: settings, database, indexes, executor, dispatcher, metrics, keys."""

from __future__ import annotations

import logging
from dataclasses import dataclass

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from gspr_service.core.config import Settings
from gspr_service.core.metrics import ServiceMetrics
from gspr_service.core.security import KeyRing
from gspr_service.jobs.dispatcher import Dispatcher
from gspr_service.jobs.executors import Executor, make_executor
from gspr_service.jobs.work import WorkFn, describe_window
from gspr_service.store.db import DatabaseTimeouts, enable_incremental_vacuum, make_engine, make_sessionmaker
from gspr_service.store.indexes import MapIndexes
from gspr_service.store.migrate import upgrade
from gspr_service.store.model_binding import bound_elsewhere

log = logging.getLogger(__name__)


@dataclass
class ServiceState:
    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    #: sessions for transactions that only read (no SQLite write lock).
    read_sessions: sessionmaker[Session]
    indexes: MapIndexes
    executor: Executor
    dispatcher: Dispatcher
    metrics: ServiceMetrics
    keys: KeyRing
    #: None when the pipeline loaded, else why it did not (reported by /readyz; queries need it).
    pipeline_error: str | None = None
    #: what the workers run, for /readyz.
    work_name: str = ""
    #: the id of the model the workers describe with (gspr.gdg.identity); None when the pipeline is not loaded
    model_id: str | None = None

    @classmethod
    def start(cls, settings: Settings, metrics: ServiceMetrics, work: WorkFn = describe_window) -> "ServiceState":
        """Migrate, rebuild the indexes from the places table, start the executor and the dispatcher."""
        engine = make_engine(settings.resolved_database_url, database_timeouts(settings))
        upgrade(engine)
        enable_incremental_vacuum(engine)
        sessions = make_sessionmaker(engine)
        pipeline_error, model_id = _check_pipeline(settings) if work is describe_window else (None, None)
        if model_id is not None:
            with sessions() as s:
                others = bound_elsewhere(s, model_id)
            if others:
                engine.dispose()
                listed = ", ".join(f"{name!r} ({mid})" for name, mid in others[:5])
                raise RuntimeError(f"maps bound to another model than this server's {model_id}: {listed}; start "
                                   "the server with the model those maps were built with, or give it another "
                                   "database")
        indexes = MapIndexes(engine, settings.index_kind)
        with sessions() as s:
            sizes = indexes.rebuild(s)
        log.info("indexes (%s) rebuilt: %s", indexes.kind, sizes)
        executor = make_executor(settings)
        dispatcher = Dispatcher(sessions, executor, indexes, settings, work, metrics)
        state = cls(settings, engine, sessions, make_sessionmaker(engine, read_only=True), indexes, executor,
                    dispatcher, metrics,
                    KeyRing(settings.client_keys, settings.admin_keys),
                    pipeline_error=pipeline_error, work_name=f"{work.__module__}.{work.__qualname__}",
                    model_id=model_id)
        dispatcher.start()
        return state

    def stop(self) -> None:
        self.dispatcher.stop()
        self.executor.shutdown()
        self.engine.dispose()


def database_timeouts(settings: Settings) -> DatabaseTimeouts:
    return DatabaseTimeouts(sqlite_busy_ms=round(settings.sqlite_busy_timeout_seconds * 1000),
                            postgres_lock_ms=round(settings.postgres_lock_timeout_seconds * 1000),
                            postgres_statement_ms=round(settings.postgres_statement_timeout_seconds * 1000))


def _check_pipeline(settings: Settings) -> tuple[str | None, str | None]:
    """Check that the preset exists and the model loads (workers load their own copy on first use): (why not,
    None) or (None, the model id)."""
    try:
        from gspr.pipeline import Pipeline
    except ImportError as exc:
        return f"gspr.pipeline is not installed: {exc}", None
    try:
        model = None if settings.model_path is None else str(settings.model_path)
        pipeline = Pipeline.load(settings.pipeline_preset, model)
        dim = pipeline.descriptor_dim  # loads the model once, here
        model_id = pipeline.model_id
    except Exception as exc:  # noqa: BLE001 - any failure makes the service not ready; say why
        return f"{type(exc).__name__}: {exc}", None
    if dim != settings.descriptor_dim:
        return f"the model's descriptor_dim {dim} != settings descriptor_dim {settings.descriptor_dim}", None
    return None, model_id
