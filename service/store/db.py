"""Engine and sessions: SQLite (WAL, foreign keys on) by default, PostgreSQL by URL."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker


#: execution option of the engine behind read-only sessions: on SQLite their transactions begin DEFERRED.
READ_ONLY = "gspr_read_only"


@dataclass(frozen=True)
class DatabaseTimeouts:
    """How long a statement may wait on the database before it fails (and the request gets a 503 naming the
    database). The service fills these from its ``sqlite_busy_timeout_seconds``, ``postgres_lock_timeout_seconds``
    and ``postgres_statement_timeout_seconds`` settings."""

    #: SQLite waits this long for a competing writer instead of failing with "database is locked".
    sqlite_busy_ms: int = 30_000
    #: PostgreSQL's ``lock_timeout``: the same bound on waiting for a row or table lock another session holds
    #: (SQLSTATE 55P03). 0 would wait forever, PostgreSQL's own default.
    postgres_lock_ms: int = 30_000
    #: PostgreSQL's ``statement_timeout``: a runaway statement is cancelled (SQLSTATE 57014) instead of holding a
    #: pooled connection; the service's statements take milliseconds, bulk deletes of large maps seconds. 0: off.
    postgres_statement_ms: int = 300_000

    def __post_init__(self) -> None:
        for name in ("sqlite_busy_ms", "postgres_lock_ms", "postgres_statement_ms"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected >= 0 ms, got {getattr(self, name)}")


def _postgres_options(existing: str | None, timeouts: DatabaseTimeouts) -> str:
    """libpq ``options`` that set the session's timeouts at connect time (no SET inside a transaction that a
    rollback could undo), after any options the URL already carries."""
    ours = f"-c lock_timeout={timeouts.postgres_lock_ms} -c statement_timeout={timeouts.postgres_statement_ms}"
    return f"{existing} {ours}" if existing else ours


def make_engine(url: str, timeouts: DatabaseTimeouts | None = None) -> Engine:
    timeouts = timeouts or DatabaseTimeouts()
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        if parsed.database and parsed.database != ":memory:":
            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": timeouts.sqlite_busy_ms / 1000})

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn, _record) -> None:  # noqa: ANN001 - DB-API connection
            # pysqlite's own implicit BEGIN skips SAVEPOINTs (a savepoint then commits on release); let
            # SQLAlchemy begin every transaction itself instead (below).
            dbapi_conn.isolation_level = None
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute(f"PRAGMA busy_timeout={int(timeouts.sqlite_busy_ms)}")
            cur.close()

        @event.listens_for(engine, "begin")
        def _sqlite_begin(conn) -> None:  # noqa: ANN001
            # IMMEDIATE takes the write lock up front, so concurrent read-then-write transactions queue on
            # busy_timeout instead of failing with SQLITE_BUSY when one upgrades its lock. Read-only sessions
            # begin DEFERRED: in WAL mode readers take no lock, so queries do not queue behind each other (with
            # IMMEDIATE, 50 concurrent descriptor queries starved on the lock past the busy timeout).
            conn.exec_driver_sql("BEGIN" if conn.get_execution_options().get(READ_ONLY) else "BEGIN IMMEDIATE")

        return engine
    connect_args = {}
    if parsed.get_backend_name() == "postgresql":
        options = parsed.query.get("options")
        connect_args["options"] = _postgres_options(options if isinstance(options, str) else None, timeouts)
        url = parsed.difference_update_query(["options"])
    return create_engine(url, pool_pre_ping=True, connect_args=connect_args)


def create_database(url: str, name: str) -> str:
    """Create (or empty, by dropping) database ``name`` on the PostgreSQL server of ``url``; returns its URL.
    For test and benchmark isolation: one server, a fresh database per test or run."""
    admin = create_engine(url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
            conn.execute(text(f'CREATE DATABASE "{name}"'))
    finally:
        admin.dispose()
    base, _, query = url.partition("?")
    return f"{base.rsplit('/', 1)[0]}/{name}?{query}"


def make_sessionmaker(engine: Engine, read_only: bool = False) -> sessionmaker[Session]:
    """Sessions on ``engine``; ``read_only`` ones are for transactions that never write (see READ_ONLY)."""
    return sessionmaker(engine.execution_options(**{READ_ONLY: True}) if read_only else engine, expire_on_commit=False)


def is_postgres(engine: Engine) -> bool:
    return engine.dialect.name == "postgresql"


def ping(engine: Engine) -> None:
    with engine.connect() as conn:
        conn.execute(text("SELECT 1"))


#: pages (4 KiB each by default) one incremental vacuum step gives back: 32 MiB, a few milliseconds of lock.
VACUUM_STEP_PAGES = 8192


def enable_incremental_vacuum(engine: Engine) -> None:
    """SQLite: keep the file shrinkable (``auto_vacuum = INCREMENTAL``). A database made without it is converted
    once with a VACUUM (at start-up, before anything else uses it); PostgreSQL: nothing to do."""
    if engine.dialect.name != "sqlite":
        return
    raw = engine.raw_connection()
    try:
        cur = raw.cursor()
        if cur.execute("PRAGMA auto_vacuum").fetchone()[0] != 2:
            cur.execute("PRAGMA auto_vacuum = INCREMENTAL")
            cur.execute("VACUUM")  # outside any transaction: the connection is in autocommit (see make_engine)
        cur.close()
    finally:
        raw.close()


def reclaim_space(engine: Engine, pages: int = VACUUM_STEP_PAGES) -> int:
    """SQLite: give up to ``pages`` free pages (rows deleted since) back to the file system; returns how many
    were free before. A no-op elsewhere."""
    if engine.dialect.name != "sqlite":
        return 0
    raw = engine.raw_connection()
    try:
        cur = raw.cursor()
        free = cur.execute("PRAGMA freelist_count").fetchone()[0]
        if free:
            # as a script: pysqlite steps an ordinary execute() once, and each step frees one page
            raw.dbapi_connection.executescript(f"PRAGMA incremental_vacuum({int(pages)});")
            cur.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()  # in WAL mode the file shrinks here
        cur.close()
        return free
    finally:
        raw.close()
