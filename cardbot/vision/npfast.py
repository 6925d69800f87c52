"""Exact, cheaper stand-ins for np.percentile and np.histogram on the detector's per-frame arrays.

np.percentile partitions at four positions (both ends too) and checks for NaNs; here it is one
partition at one position and a max for its neighbour, then the same arithmetic in the same
order as numpy 2's "linear" method. np.histogram spends most of its time checking its
arguments; here the equal-width case is its own index arithmetic and one bincount. Both give
numpy's results bit for bit (tests/test_vision_speed.py), for finite real input (what the
detector has)."""

from __future__ import annotations

import numpy as np


def percentile(a: np.ndarray, q: float) -> np.floating:
    """np.percentile(a, q) (method "linear", q a Python number) of a float array, any shape."""
    flat = np.asarray(a).ravel()
    if flat.dtype.kind in "iub":
        flat = flat.astype(np.float64)  # numpy interpolates integers in float64 too (exactly)
    elif flat.dtype.kind != "f":
        raise TypeError(f"npfast.percentile takes real arrays, got {flat.dtype}")
    n = flat.size
    virtual = (n - 1) * np.true_divide(q, 100)  # float64, as numpy computes it
    if virtual >= n - 1:
        return flat.max()
    lo = int(np.floor(virtual))
    # one partition at lo + 1 (numpy's partition at two positions costs several times more);
    # the value at lo is then the largest of those before it
    part = np.partition(flat, lo + 1)
    below, above = part[:lo + 1].max(), part[lo + 1]
    gamma = float(virtual - np.floor(virtual))  # a Python float: the array's dtype is kept
    diff = above - below
    # numpy's _lerp: from the nearer end, so that gamma = 1 gives `above` exactly
    return above - diff * (1 - gamma) if gamma >= 0.5 else below + diff * gamma


def histogram(a: np.ndarray, bins: int, lo: float, hi: float, weights: np.ndarray) -> np.ndarray:
    """np.histogram(a, bins, range=(lo, hi), weights=weights)[0] for a 1-D float array and
    float weights of its length: numpy's equal-width bin indices, edge corrections included."""
    a, weights = np.asarray(a), np.asarray(weights)
    bin_type = np.result_type(lo, hi, a)
    if np.issubdtype(bin_type, np.integer):
        bin_type = np.result_type(bin_type, float)
    edges = np.linspace(lo, hi, bins + 1, endpoint=True, dtype=bin_type)
    keep = (a >= lo) & (a <= hi)
    if not keep.all():
        a, weights = a[keep], weights[keep]
    a = a.astype(edges.dtype, copy=False)
    span = np.subtract(hi, lo, dtype=_unsigned(np.result_type(hi, lo)))
    idx = ((np.subtract(a, lo, dtype=_unsigned(np.result_type(a, lo))) / span) * bins).astype(np.intp)
    idx[idx == bins] -= 1
    # the index may be off by one within an ulp of an edge: numpy's corrections
    idx[a < edges[idx]] -= 1
    idx[(a >= edges[idx + 1]) & (idx != bins - 1)] += 1
    out = np.zeros(bins, weights.dtype)
    out += np.bincount(idx, weights=weights, minlength=bins).astype(weights.dtype)
    return out


def _unsigned(dt: np.dtype) -> np.dtype:
    """The type numpy's histogram subtracts in: a signed integer type's unsigned twin."""
    twins = {np.int8: np.uint8, np.int16: np.uint16, np.int32: np.uint32, np.int64: np.uint64}
    return np.dtype(twins.get(dt.type, dt.type))
