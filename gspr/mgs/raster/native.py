"""Lazy build and load of the compiled MGS kernels (C++ with OpenMP) through ``torch.utils.cpp_extension``.

Nothing is compiled at import: the first call of :func:`load` builds the extension (about a minute) into the user
cache and later processes reuse it. The build uses ``-march=native`` (or ``$GSPR_NATIVE_MARCH``), so the cache
directory is keyed by the CPU's feature flags, the flags, the torch version, the sources and where they are
(torch rebuilds when the source paths change, so two checkouts sharing one directory would rebuild each other's).

torch serialises builds with a ``lock`` file in that directory and waits for it without limit; a build that was
killed leaves it behind, and every later process would hang. A lock older than :data:`STALE_LOCK_S` is
therefore taken for such a leftover and removed (a build takes about a minute).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import platform
import time
from pathlib import Path
from types import ModuleType

import torch

CSRC = Path(__file__).parent / "csrc"
SOURCES = ("bindings.cpp", "raster.cpp", "ssim.cpp")
HEADERS = ("kernels.h", "simd.h")
#: overrides the build cache directory (default ~/.cache/gspr/torch_extensions)
CACHE_ENV = "GSPR_EXTENSIONS_DIR"
#: overrides the target ISA (default "native"); e.g. x86-64-v3 for an image that must run on other AVX2 machines
MARCH_ENV = "GSPR_NATIVE_MARCH"
LDFLAGS = ("-fopenmp",)
#: a build lock older than this (seconds) is a leftover of a killed build
STALE_LOCK_S = 900.0

log = logging.getLogger(__name__)


def cflags() -> tuple[str, ...]:
    return ("-O3", f"-march={os.environ.get(MARCH_ENV, 'native')}", "-fopenmp")


class NativeBuildError(RuntimeError):
    """The C++ kernels could not be compiled or loaded."""


def _build_signature() -> str:
    """Hash of the CPU features, torch version, flags and every source and header (torch does not track headers)."""
    flags = platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                flags += line
                break
    except OSError:
        flags += platform.processor()
    digest = hashlib.sha1(f"{flags}|{torch.__version__}|{' '.join(cflags())}|{CSRC.resolve()}".encode())
    for name in SOURCES + HEADERS:
        digest.update((CSRC / name).read_bytes())
    return digest.hexdigest()[:12]


def build_directory() -> Path:
    root = os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "gspr" / "torch_extensions"
    return Path(root) / f"gspr_mgs_native_{_build_signature()}"


def clear_stale_lock(directory: Path, max_age_s: float = STALE_LOCK_S) -> bool:
    """Remove ``directory``'s build lock if it is older than ``max_age_s``; True when one was removed."""
    lock = directory / "lock"
    try:
        age = time.time() - lock.stat().st_mtime
    except FileNotFoundError:
        return False
    if age <= max_age_s:
        return False
    log.warning("removing the build lock %s left %.0f s ago by a build that did not finish", lock, age)
    lock.unlink(missing_ok=True)
    return True


@functools.cache
def load() -> ModuleType:
    """Build (once per machine and source version) and import the extension."""
    from torch.utils.cpp_extension import load as load_extension

    directory = build_directory()
    directory.mkdir(parents=True, exist_ok=True)
    clear_stale_lock(directory)
    try:
        return load_extension(
            name=directory.name,
            sources=[str(CSRC / name) for name in SOURCES],
            extra_cflags=list(cflags()),
            extra_ldflags=list(LDFLAGS),
            extra_include_paths=[str(CSRC)],
            build_directory=str(directory),
            verbose=False,
        )
    except (RuntimeError, OSError, ImportError) as exc:
        raise NativeBuildError(
            f"could not build the compiled MGS kernels in {directory} ({exc}); "
            "a C++ compiler and ninja are needed, or use RasterConfig(backend='torch')"
        ) from exc
