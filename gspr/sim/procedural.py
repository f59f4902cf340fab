"""Hash-based procedural noise evaluated at arbitrary points (no stored textures).

Surfaces get their texture by evaluating these functions at ray hit points, so appearance is continuous in world
space, identical from every viewpoint and traversal, and deterministic for a seed.
"""

from __future__ import annotations

import numpy as np

_P1, _P2, _P3 = np.uint32(0x8DA6B343), np.uint32(0xD8163841), np.uint32(0xCB1AB31F)


def hash_u32(seed: int, *coords: np.ndarray) -> np.ndarray:
    """A well-mixed uint32 per element of the integer lattice coordinates (lowbias32 finaliser)."""
    primes = (_P1, _P2, _P3)
    h = np.full(np.shape(coords[0]), np.uint32(seed & 0xFFFFFFFF), dtype=np.uint32)
    for k, c in enumerate(coords):
        h ^= np.asarray(c).astype(np.int64).astype(np.uint32) * primes[k % 3]
        h = (h << np.uint32(7)) | (h >> np.uint32(25))
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return h


def hash_unit(seed: int, *coords: np.ndarray) -> np.ndarray:
    """Uniform float32 in [0, 1) per lattice point."""
    return (hash_u32(seed, *coords) >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


class NoiseField:
    """Smooth 2D value noise in [0, 1) with unit lattice spacing, from a seeded periodic table.

    The table repeats every ``size`` lattice units (hundreds of metres at the scales used), and a lookup costs
    four gathers instead of four hashes. ``channel`` shifts the lattice so one field serves unrelated uses.
    """

    def __init__(self, seed: int, size: int = 256):
        self.size = size
        grid = np.random.Generator(np.random.PCG64(seed)).random((size, size), dtype=np.float32)
        self._table = np.pad(grid, ((0, 1), (0, 1)), mode="wrap").ravel()

    def value(self, x: np.ndarray, y: np.ndarray, channel: int = 0) -> np.ndarray:
        x = np.asarray(x, dtype=np.float32) + np.float32(113.7 * channel)
        y = np.asarray(y, dtype=np.float32) + np.float32(71.3 * channel)
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = x - x0, y - y0
        fx = fx * fx * (3 - 2 * fx)
        fy = fy * fy * (3 - 2 * fy)
        m = self.size - 1
        k = (y0.astype(np.int64) & m) * (self.size + 1) + (x0.astype(np.int64) & m)
        t = self._table
        a, b, c, d = t[k], t[k + 1], t[k + self.size + 1], t[k + self.size + 2]
        return (a + (b - a) * fx) * (1 - fy) + (c + (d - c) * fx) * fy

    def fbm(self, x: np.ndarray, y: np.ndarray, octaves: int = 3, channel: int = 0) -> np.ndarray:
        """Fractal sum of ``octaves`` value-noise layers (each twice the frequency, half the weight), in [0, 1)."""
        x = np.asarray(x, dtype=np.float32)
        y = np.asarray(y, dtype=np.float32)
        total = np.zeros(x.shape, dtype=np.float32)
        amp, freq, norm = 1.0, 1.0, 0.0
        for k in range(octaves):
            total += np.float32(amp) * self.value(x * np.float32(freq), y * np.float32(freq), channel * 7 + k)
            norm += amp
            amp *= 0.5
            freq *= 2.0
        return total / np.float32(norm)
