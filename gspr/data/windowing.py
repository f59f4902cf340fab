"""Forming windows of consecutive frames, shared by every loader.

A window of ``size`` frames is centred on its current frame: size 3 is [i-1, i, i+1] (GSPR), size 1 is [i].
A frame is *available* as a centre only when all the neighbours its window needs exist, as GSPR forms its windows.
"""

from __future__ import annotations

from typing import Callable, Iterator, Sequence

from gspr.data.window import Frame, SensorWindow


def half_width(size: int) -> tuple[int, int]:
    """Frames before and after the centre for a window of ``size`` frames (an even size leans back in time)."""
    if size < 1:
        raise ValueError(f"window size must be >= 1, got {size}")
    before = size // 2
    return before, size - 1 - before


def window_centres(n_frames: int, size: int) -> list[int]:
    before, after = half_width(size)
    return list(range(before, n_frames - after))


def make_window(
    load: Callable[[int], Frame] | Sequence[Frame],
    centre: int,
    size: int,
    window_id: str | None = None,
    meta: dict[str, str] | None = None,
) -> SensorWindow:
    """The window around ``centre``; ``load`` is a frame sequence or a function loading frame i."""
    get = load.__getitem__ if isinstance(load, Sequence) else load
    before, after = half_width(size)
    frames = [get(i) for i in range(centre - before, centre + after + 1)]
    return SensorWindow(frames, current=before, pose_kind="global", window_id=window_id, meta=dict(meta or {}))


def iter_windows(
    load: Callable[[int], Frame],
    n_frames: int,
    size: int,
    describe: Callable[[int], tuple[str, dict[str, str]]],
    centres: list[int] | None = None,
) -> Iterator[SensorWindow]:
    """Windows around ``centres`` (default: every available centre) in order. Consecutive windows share
    decoded frames instead of loading them again. ``describe(centre)`` gives the window id and meta."""
    cache: dict[int, Frame] = {}

    def cached(i: int) -> Frame:
        if i not in cache:
            cache[i] = load(i)
        return cache[i]

    for c in window_centres(n_frames, size) if centres is None else centres:
        for stale in [k for k in cache if k < c - size]:
            del cache[stale]
        window_id, meta = describe(c)
        yield make_window(cached, c, size, window_id, meta)
