"""The package list in pyproject.toml covers the source tree under the installed names.

service/ and migrations/ install as gspr_service and gspr_migrations through a package-dir mapping, which rules
out setuptools' packages.find, so pyproject.toml lists every package by hand; a folder added under gspr/,
service/ or migrations/ and not listed there would silently be left out of the wheel.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _folders(folder: str, name: str) -> set[str]:
    base = ROOT / folder
    found = {name}
    for d in base.rglob("*"):
        rel = d.relative_to(base).parts
        if d.is_dir() and all(p.isidentifier() and p != "__pycache__" for p in rel):
            found.add(".".join((name, *rel)))
    return found


def test_package_dir_maps_the_top_level_folders_to_prefixed_names():
    assert _setuptools()["package-dir"] == {"gspr": "gspr", "gspr_service": "service", "gspr_migrations": "migrations"}


def test_every_source_folder_is_listed_under_its_installed_name():
    cfg = _setuptools()
    expected = set()
    for name, folder in cfg["package-dir"].items():
        expected |= _folders(folder, name)
    assert set(cfg["packages"]) == expected


def test_the_renamed_packages_import_and_alembic_finds_the_migrations():
    import gspr_migrations
    from gspr_service.store.migrate import MIGRATIONS_DIR

    assert Path(gspr_migrations.__file__).resolve().parent == MIGRATIONS_DIR
    assert (MIGRATIONS_DIR / "env.py").is_file() and (MIGRATIONS_DIR / "script.py.mako").is_file()
    assert any(MIGRATIONS_DIR.joinpath("versions").glob("0001_*.py"))
