"""Lazy build and load of the compiled MGS kernels (C++ with OpenMP) through ``torch.utils.cpp_extension``.

Nothing is compiled at import: the first call of :func:`load` builds the extension (about a minute) into the user
cache and later processes reuse it. The build uses ``-march=native``, so the cache directory is keyed by the CPU's
feature flags, the torch version and the sources.
"""

from __future__ import annotations

import functools
import hashlib
import os
import platform
from pathlib import Path
from types import ModuleType

import torch

CSRC = Path(__file__).parent / "csrc"
SOURCES = ("bindings.cpp", "raster.cpp", "ssim.cpp")
HEADERS = ("kernels.h", "simd.h")
#: overrides the build cache directory (default ~/.cache/gspr/torch_extensions)
CACHE_ENV = "GSPR_EXTENSIONS_DIR"
CFLAGS = ("-O3", "-march=native", "-fopenmp")
LDFLAGS = ("-fopenmp",)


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
    digest = hashlib.sha1(f"{flags}|{torch.__version__}|{' '.join(CFLAGS)}".encode())
    for name in SOURCES + HEADERS:
        digest.update((CSRC / name).read_bytes())
    return digest.hexdigest()[:12]


def build_directory() -> Path:
    root = os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "gspr" / "torch_extensions"
    return Path(root) / f"gspr_mgs_native_{_build_signature()}"


@functools.cache
def load() -> ModuleType:
    """Build (once per machine and source version) and import the extension."""
    from torch.utils.cpp_extension import load as load_extension

    directory = build_directory()
    directory.mkdir(parents=True, exist_ok=True)
    try:
        return load_extension(
            name=directory.name,
            sources=[str(CSRC / name) for name in SOURCES],
            extra_cflags=list(CFLAGS),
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
