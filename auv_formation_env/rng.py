"""Counter-based random numbers for the compiled kernels.

Each formation ``b`` of a batch owns a 64-bit key drawn from ``np.random.SeedSequence(seed_b)``.
The kernels read the SplitMix64 stream of that key at a counter ``step * n_slots + slot``, so a
number depends only on (seed, step, slot): a formation's noise is the same whether it runs alone
or in a batch of 4096, in any order, on any number of threads, and no generator state has to be
carried, pickled or checkpointed. SplitMix64 passes BigCrush; it is the seeding generator of
Java's SplittableRandom and of xoshiro.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["formation_keys", "uniform", "normal_pair", "uniform_np"]

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_C1 = np.uint64(0xBF58476D1CE4E5B9)
_C2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0


def formation_keys(seeds: np.ndarray | list[int] | int) -> np.ndarray:
    """One uint64 key per formation from integer seeds ``(B,)`` (or one seed, ``B = 1``)."""
    seeds = np.atleast_1d(np.asarray(seeds, dtype=np.int64))
    if np.any(seeds < 0):
        raise ValueError(f"seeds must be integers >= 0, got {seeds.tolist()}")
    keys = [np.random.SeedSequence(int(s)).generate_state(1, dtype=np.uint64)[0] for s in seeds]
    return np.asarray(keys, dtype=np.uint64)


@nb.njit(cache=True, inline="always")
def uniform(key: np.uint64, counter: np.int64) -> float:
    """Uniform in [0, 1) at position ``counter >= 0`` of the stream ``key``."""
    z = key + np.uint64(counter + 1) * _GAMMA
    z = (z ^ (z >> _S30)) * _C1
    z = (z ^ (z >> _S27)) * _C2
    z = z ^ (z >> _S31)
    return float(z >> _S11) * _INV53


@nb.njit(cache=True, inline="always")
def normal_pair(key: np.uint64, counter: np.int64) -> tuple[float, float]:
    """Two independent standard normals (Box-Muller) from counters ``counter, counter + 1``."""
    u1 = 1.0 - uniform(key, counter)  # in (0, 1]
    u2 = uniform(key, counter + 1)
    rad = math.sqrt(-2.0 * math.log(u1))
    return rad * math.cos(2.0 * math.pi * u2), rad * math.sin(2.0 * math.pi * u2)


@nb.njit(cache=True)
def _uniform_many(key, start, n, out):  # pragma: no cover - thin compiled loop
    for i in range(n):
        out[i] = uniform(key, start + i)


def uniform_np(key: np.uint64, start: int, n: int) -> np.ndarray:
    """``n`` uniforms of stream ``key`` from counter ``start`` (for tests and inspection)."""
    out = np.empty(n)
    _uniform_many(np.uint64(key), np.int64(start), n, out)
    return out
