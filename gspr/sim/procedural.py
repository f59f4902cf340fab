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


def value_noise(seed: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Smooth 2D value noise in [0, 1) with unit lattice spacing."""
    x = np.asarray(x, dtype=np.float32)
    y = np.asarray(y, dtype=np.float32)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    fx = fx * fx * (3 - 2 * fx)
    fy = fy * fy * (3 - 2 * fy)
    ix, iy = x0.astype(np.int64), y0.astype(np.int64)
    a = hash_unit(seed, ix, iy)
    b = hash_unit(seed, ix + 1, iy)
    c = hash_unit(seed, ix, iy + 1)
    d = hash_unit(seed, ix + 1, iy + 1)
    return (a + (b - a) * fx) * (1 - fy) + (c + (d - c) * fx) * fy


def fbm(seed: int, x: np.ndarray, y: np.ndarray, octaves: int = 3, lacunarity: float = 2.0, gain: float = 0.5) -> np.ndarray:
    """Fractal sum of value noise, normalised to [0, 1)."""
    total = np.zeros(np.shape(x), dtype=np.float32)
    amp, freq, norm = 1.0, 1.0, 0.0
    for k in range(octaves):
        total += np.float32(amp) * value_noise(seed + 101 * k, np.asarray(x) * freq, np.asarray(y) * freq)
        norm += amp
        amp *= gain
        freq *= lacunarity
    return total / np.float32(norm)
