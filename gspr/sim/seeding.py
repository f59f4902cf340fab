"""Named, independent random streams derived from one seed.

Every random choice of the simulator draws from a Generator keyed by (seed, purpose, indices), so adding a draw
in one place never shifts the numbers another place sees, and output does not depend on Python's string hashing.
"""

from __future__ import annotations

import zlib

import numpy as np


def rng_for(seed: int, purpose: str, *indices: int) -> np.random.Generator:
    """The stream for ``purpose`` (a stable name) and integer ``indices`` (traversal, frame, ...)."""
    key = (zlib.crc32(purpose.encode()), *(int(i) for i in indices))
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=key)))


def seed_for(seed: int, purpose: str, *indices: int) -> int:
    """A 32-bit integer seed for the hash-based procedural textures of ``purpose``."""
    return int(rng_for(seed, purpose, *indices).integers(0, 2**31 - 1))
