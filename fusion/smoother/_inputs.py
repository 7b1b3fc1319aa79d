"""Inputs of the smoother: normalisation, sorting and duplicate merging, the batch fit's time
slices, and the 5 ms groups in which the solves take a fast gyro (`gyro_groups`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._samples import OrientationSamples, RateSamples, SpeedSamples

__all__ = [
    "GYRO_GROUP_GAP",
    "GYRO_GROUP_PROBE",
    "GYRO_GROUP_SPACING",
    "gyro_groups",
    "merged_gyro",
    "normalise_inputs",
    "normalise_speed",
    "sort_merge",
    "time_slices",
]

#: Gyro samples closer than this (s) enter the solves as groups of consecutive samples
#: (`gyro_groups`): a 1 kHz gyro as 200 Hz means, with their weight; slower gyros as they
#: are. The blocks' knots are 50 ms apart and the track's nodes 50 ms; the rate refinement
#: averages to the same spacing (`fusion.smoother._rates.REFINE_STEP`).
GYRO_GROUP_SPACING = 0.005
#: A spacing above this multiple of the median spacing is a gap: groups restart after it.
GYRO_GROUP_GAP = 1.5
#: The median spacing is taken over a stream's first this many spacings (one vectorised
#: median for all streams; a dropout among them does not move it). Shorter streams are not
#: grouped.
GYRO_GROUP_PROBE = 64


def normalise_speed(speed: object) -> SpeedSamples | None:
    """`fit`'s and `push`'s ``speed``: SpeedSamples or None, else a TypeError naming it."""
    if speed is not None and not isinstance(speed, SpeedSamples):
        raise TypeError(f"Expected `speed` to be SpeedSamples or None, got {type(speed).__name__}")
    return speed


def normalise_inputs(
    orientations: object, rates: object, require_orientation: bool
) -> tuple[list[OrientationSamples], list[RateSamples]]:
    if isinstance(orientations, OrientationSamples):
        orientations = [orientations]
    if orientations is None:
        orientations = []
    orientations = list(orientations)  # type: ignore[call-overload]
    for i, o in enumerate(orientations):
        if not isinstance(o, OrientationSamples):
            raise TypeError(
                f"Expected `orientations[{i}]` to be OrientationSamples, got {type(o).__name__}"
            )
    if require_orientation and not any(len(o) for o in orientations):
        raise ValueError("Expected at least one orientation sample in `orientations`, got none")
    if rates is None:
        rates = []
    elif isinstance(rates, RateSamples):
        rates = [rates]
    rates = list(rates)  # type: ignore[call-overload]
    for i, r in enumerate(rates):
        if not isinstance(r, RateSamples):
            raise TypeError(f"Expected `rates[{i}]` to be RateSamples, got {type(r).__name__}")
    return orientations, rates


def sort_merge(
    t: np.ndarray,
    values: np.ndarray,
    key: np.ndarray,
    ids: np.ndarray,
    quaternion: bool,
    aux: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Sort by (t, key); merge entries with equal t and key (mean; quaternions sign-aligned).

    Returns t, values, key, ids (the first id of each merged group) and, per key, the number
    of samples merged away (an array indexed by key); with `aux` (N,) (e.g. per-sample σ) also
    its sorted, group-averaged values last. Input already in strictly increasing time is
    returned as it is (no copy: nothing to sort or merge).
    """
    if t.size >= 2 and bool((t[1:] > t[:-1]).all()):
        n_keys = int(key.max(initial=-1)) + 1
        return (
            t,
            values,
            key,
            ids,
            np.zeros(n_keys, dtype=np.int64),
            *(() if aux is None else (aux,)),
        )
    order = np.lexsort((key, t))
    t, values, key, ids = t[order], values[order], key[order], ids[order]
    aux = None if aux is None else aux[order]
    tail = () if aux is None else (aux,)
    n_keys = int(key.max(initial=-1)) + 1
    if t.size < 2:
        return (t, values, key, ids, np.zeros(n_keys, dtype=np.int64), *tail)
    new = np.concatenate([[True], (np.diff(t) != 0) | (np.diff(key) != 0)])
    dup = np.bincount(key[~new], minlength=n_keys)
    if not dup.any():
        return (t, values, key, ids, dup, *tail)
    group = np.cumsum(new) - 1
    first = np.flatnonzero(new)
    if quaternion:
        ref = values[first][group]
        values = values * np.where(np.sum(values * ref, 1) < 0, -1.0, 1.0)[:, None]
    sums = np.zeros((first.size, values.shape[1]))
    np.add.at(sums, group, values)
    counts = np.bincount(group)
    merged = sums / counts[:, None]
    if quaternion:
        merged /= np.linalg.norm(merged, axis=1, keepdims=True)
    if aux is not None:
        tail = (np.bincount(group, aux) / counts,)
    return (t[first], merged, key[first], ids[first], dup, *tail)


#: Histogram bins per slice of `time_slices`: slices hold their target count to within an
#: eighth of it where the sample rate is steady.
BINS_PER_SLICE = 8


def time_slices(times: list[np.ndarray], per_slice: int) -> np.ndarray:
    """Edges of consecutive half-open time slices [e_s, e_{s+1}) that hold about `per_slice`
    of the samples at `times` (a list of (N_i,) arrays, any order) together.

    The first edge is −inf and the last +inf, so every sample is in exactly one slice; a
    burst denser than a histogram bin makes its slice longer, never splits equal times.
    The histogram is accumulated blockwise by numpy: no per-sample copy of `times`.
    """
    n = sum(t.size for t in times)
    live = [t for t in times if t.size]
    if n <= per_slice or not live:
        return np.array([-math.inf, math.inf])
    lo = min(float(t.min()) for t in live)
    hi = max(float(t.max()) for t in live)
    if not hi > lo:
        return np.array([-math.inf, math.inf])
    bins = BINS_PER_SLICE * math.ceil(n / per_slice)
    grid = np.linspace(lo, hi, bins + 1)
    counts = sum(_bin_counts(t, bins, lo, hi, grid) for t in live)
    # cut at the bin edge where the running count passes a multiple of `per_slice`
    cuts = np.flatnonzero(np.diff(np.cumsum(counts) // per_slice)) + 1
    return np.concatenate([[-math.inf], grid[cuts], [math.inf]])


def _bin_counts(t: np.ndarray, bins: int, lo: float, hi: float, grid: np.ndarray) -> np.ndarray:
    """``np.histogram(t, bins, (lo, hi))[0]``; for sorted `t` by a binary search per bin edge
    (half-open bins, the last closed, as numpy's) instead of a pass over the samples."""
    if t.size > 1 and bool((t[1:] >= t[:-1]).all()):
        edges = np.searchsorted(t, grid, side="left")
        edges[-1] = np.searchsorted(t, hi, side="right")
        edges[0] = np.searchsorted(t, lo, side="left")
        return np.diff(edges)
    return np.histogram(t, bins, (lo, hi))[0]


def merged_gyro(rates) -> tuple[np.ndarray, np.ndarray]:
    """One gyro stream from `rates` (sequence of RateSamples): times (G,) strictly increasing
    and rates (G, 3), duplicates averaged (`sort_merge`). A single container that is already
    strictly increasing is returned as is (its arrays are only read)."""
    parts = [r for r in rates if len(r)]
    if len(parts) == 1 and np.all(np.diff(parts[0].times) > 0):
        return parts[0].times, parts[0].rates
    if not parts:
        return np.empty(0), np.empty((0, 3))
    gt = np.concatenate([r.times for r in parts])
    gw = np.concatenate([r.rates for r in parts])
    gt, gw, _, _, _ = sort_merge(
        gt, gw, np.zeros(gt.size, np.int64), np.zeros(gt.size, np.int64), False
    )
    return gt, gw


def gyro_groups(
    t: np.ndarray, w: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Means of groups of consecutive gyro samples for streams faster than
    1/`GYRO_GROUP_SPACING`.

    Parameters
    ----------
    t : ndarray (G,)
        Sample times.
    w : ndarray (G, 3)
        Rates.
    starts, ends : ndarray (S,) int
        Stream s is samples ``starts[s] … ends[s] − 1`` (increasing times; e.g. the blocks
        of a chunk, which may overlap).

    Returns
    -------
    (first, t_mean, w_mean, size, stream) or None
        None where no stream is grouped. Else per group (n,): the index of its first
        sample, its mean time and rate ((n,), (n, 3)), its sample count (float) and its
        stream. Per stream M = ⌊GYRO_GROUP_SPACING / Δ⌋, Δ its median spacing
        (`GYRO_GROUP_PROBE`); groups of M consecutive samples, restarted after a gap
        (spacing > `GYRO_GROUP_GAP` Δ), so a group never straddles a gap; a run's last
        group may hold fewer. Every sample of a stream is in exactly one of its groups;
        means are sums in sample order over the count.
    """
    counts = ends - starts
    probe = counts > GYRO_GROUP_PROBE
    dt = np.full(starts.size, np.inf)
    if probe.any():
        idx = starts[probe][:, None] + np.arange(GYRO_GROUP_PROBE + 1)
        dt[probe] = np.median(np.diff(t[idx], axis=1), axis=1)
    m = np.maximum(np.floor(GYRO_GROUP_SPACING / dt + 1e-9), 1).astype(np.intp)
    if (m <= 1).all():
        return None
    return _group_means(t, w, starts, ends, m, GYRO_GROUP_GAP * dt)


@njit(cache=True)
def _group_means(t, w, starts, ends, m, gap):  # pragma: no cover - compiled
    """`gyro_groups`' groups over the streams' samples (no gathered copy): a counting pass,
    then the groups' sums into arrays of their own size (no per-sample buffer is left
    behind: the track solve holds the result)."""
    k = 0
    for s in range(starts.size):
        pos = 0
        for i in range(starts[s], ends[s]):
            if i > starts[s] and t[i] - t[i - 1] > gap[s]:
                pos = 0
            if pos % m[s] == 0:
                k += 1
            pos += 1
    first = np.empty(k, dtype=np.intp)
    stream = np.empty(k, dtype=np.intp)
    t_mean = np.zeros(k)
    w_mean = np.zeros((k, 3))
    size = np.zeros(k)
    g = -1
    for s in range(starts.size):
        a = starts[s]
        pos = 0
        for i in range(a, ends[s]):
            if i > a and t[i] - t[i - 1] > gap[s]:
                pos = 0
            if pos % m[s] == 0:
                g += 1
                first[g] = i
                stream[g] = s
            t_mean[g] += t[i]
            w_mean[g, 0] += w[i, 0]
            w_mean[g, 1] += w[i, 1]
            w_mean[g, 2] += w[i, 2]
            size[g] += 1.0
            pos += 1
    for j in range(k):
        t_mean[j] /= size[j]
        w_mean[j, 0] /= size[j]
        w_mean[j, 1] /= size[j]
        w_mean[j, 2] /= size[j]
    return first, t_mean, w_mean, size, stream
