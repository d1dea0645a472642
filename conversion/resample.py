"""Resampling measurements onto the 0.1 s grid (``schema``: frame ``t`` holds what was measured
over ``(t - dt, t]`` and the command applied over ``[t, t + dt)``).

Grid times are ``grid0 + k * DT`` (s, ``k = 0 .. N-1``), ``grid0`` the episode's first lidar
stamp. ``grid_index`` / ``grid_length`` are the two rules that place a time on that grid; the
other functions take sorted sample times (s) and grid times ``grid`` (N,) and are vectorised.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from itertools import islice
from typing import TypeVar

import numpy as np

from forestdata.schema import DT

#: s: grid times are sums of floats; a time this close to a grid time is on it
_ON_GRID = 1e-9
#: messages after a stamp that jumps, read to decide whether the jump is corrupt or persistent
LOOKAHEAD = 3

T = TypeVar("T")


def grid_index(t: float, grid0: float) -> int:
    """The frame ``k`` whose window ``(t_k - DT, t_k]`` holds time ``t`` (s): the first grid
    time at or after ``t`` (negative before ``grid0``)."""
    return math.ceil((t - grid0) / DT - _ON_GRID)


def grid_length(t_last: float, grid0: float) -> int:
    """The number of grid times at or before ``t_last`` (s): the frames of an episode whose
    last lidar scan is at ``t_last``."""
    return int(math.floor((t_last - grid0) / DT + _ON_GRID)) + 1


def clean_stamps(t: np.ndarray, max_jump: float = 5.0) -> tuple[np.ndarray, dict]:
    """Indices that sort samples by stamp and drop duplicates / non-finite stamps.

    Returns ``(order, counts)``: ``order`` indexes the kept samples in time order; ``counts``
    has ``out_of_order`` (samples whose stamp is below their predecessor's), ``duplicate`` and
    ``clock_jumps`` (gaps above ``max_jump`` s, kept: frames inside the gap become unavailable
    through staleness).
    """
    t = np.asarray(t, dtype=np.float64)
    finite = np.isfinite(t)
    out_of_order = int(np.sum(np.diff(t[finite]) < 0)) if finite.sum() > 1 else 0
    idx = np.flatnonzero(finite)
    idx = idx[np.argsort(t[idx], kind="stable")]
    keep = np.ones(len(idx), dtype=bool)
    if len(idx) > 1:
        keep[1:] = np.diff(t[idx]) > 0
    order = idx[keep]
    jumps = int(np.sum(np.diff(t[order]) > max_jump)) if len(order) > 1 else 0
    return order, {
        "out_of_order": out_of_order,
        "duplicate": int((~keep).sum()),
        "non_finite": int((~finite).sum()),
        "clock_jumps": jumps,
    }


def window_mean(t: np.ndarray, values: np.ndarray, grid: np.ndarray, dt: float):
    """Mean of ``values`` (K, D) over each window ``(g - dt, g]``; returns ``(mean (N, D),
    present (N,))`` where ``present`` is false for windows without a sample. A window that
    holds a non-finite sample has a NaN mean (that window only: the running sums skip it)."""
    lo = np.searchsorted(t, grid - dt, side="right")
    hi = np.searchsorted(t, grid, side="right")
    finite = np.isfinite(values).all(axis=1)
    zero = np.zeros((1, values.shape[1]))
    c = np.concatenate([zero, np.cumsum(np.where(finite[:, None], values, 0.0), axis=0)])
    nonfinite = np.concatenate([[0], np.cumsum(~finite)])
    n = hi - lo
    mean = (c[hi] - c[lo]) / np.maximum(n, 1)[:, None]
    mean[nonfinite[hi] > nonfinite[lo]] = np.nan
    return mean, n > 0


def hold_command(t: np.ndarray, cmd: np.ndarray, grid: np.ndarray, timeout: float) -> np.ndarray:
    """Zero-order hold of the latest command at or before each grid time, zero once it is older
    than ``timeout`` s (the robot's command timeout). ``cmd`` (K, 2); returns (N, 2)."""
    out = np.zeros((len(grid), cmd.shape[1]))
    if len(t) == 0:
        return out
    i = np.searchsorted(t, grid, side="right") - 1
    ok = (i >= 0) & (grid - t[np.maximum(i, 0)] <= timeout)
    out[ok] = cmd[i[ok]]
    return out


def drop_isolated_stamps(
    items: Iterable[T], stamp: Callable[[T], float], tol: float, dropped: Callable[[T], None]
) -> Iterator[T]:
    """The items of a stream in their order, less the corrupt stamps: an item whose stamp
    lies more than ``tol`` s from the last kept stamp is corrupt (``dropped(item)`` is called
    and it is not given) when the stream comes back to that clock within the next
    ``LOOKAHEAD`` items, or when none of them confirms its stamp (within ``tol`` of it). A
    confirmed jump is a persistent offset, a clock jump: given, for the caller's own checks.
    The first item is corrupt when the items after it agree with each other and not with it.
    Streams whose stamps stay on one clock come out unchanged."""
    stream = iter(items)
    window = deque(islice(stream, LOOKAHEAD))
    last: float | None = None  # the last kept stamp
    while window:
        for item in islice(stream, 1):  # keep LOOKAHEAD items after the head while there are
            window.append(item)
        head = window.popleft()
        if _on_clock(stamp(head), [stamp(x) for x in window], last, tol):
            last = stamp(head)
            yield head
        else:
            dropped(head)


def _on_clock(s: float, after: list[float], last: float | None, tol: float) -> bool:
    """Whether stamp ``s`` (s) is kept, given the last kept stamp and the stamps after it."""
    if last is None:  # the first item: kept unless those after it agree among themselves only
        if not after or any(abs(a - s) <= tol for a in after):
            return True
        return not all(abs(a - after[0]) <= tol for a in after)
    if abs(s - last) <= tol:
        return True
    for a in after:
        if abs(a - last) <= tol:
            return False  # back on the clock: an isolated corrupt stamp
        if abs(a - s) <= tol:
            return True  # the stream goes on from it: a persistent offset
    return False  # not confirmed
