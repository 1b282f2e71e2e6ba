"""The machine constant C of the seed's cost model t = C (2 + 2N) n^2 log2(n)^2 (§6.4).

Measured once per machine (and library version) by timing padded 2D transforms, and cached as
JSON under ``$XDG_CACHE_HOME/texvis-bake`` (or ``~/.cache``); a read-only cache only costs the
measurement (~0.1 s) again.
"""
from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import scipy
import scipy.fft as sfft

from ...cache import cache_root

_cached: float | None = None


def _cache_file() -> Path:
    return cache_root() / "fft_cost.json"


def _key() -> str:
    return f"{platform.node()}|{platform.machine()}|{os.cpu_count()}|scipy-{scipy.__version__}"


def measure() -> float:
    """C in seconds: one padded transform of an n x n texture (side 2n) takes C n^2 log2(n)^2."""
    ratios = []
    rng = np.random.default_rng(0)
    for n in (64, 128, 256):
        img = rng.random((2 * n, 2 * n))
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            sfft.irfft2(sfft.rfft2(img), s=img.shape)
            best = min(best, (time.perf_counter() - t0) / 2.0)
        ratios.append(best / (n * n * np.log2(n) ** 2))
    return float(np.median(ratios))


def fft_cost_constant() -> float:
    global _cached
    if _cached is not None:
        return _cached
    path = _cache_file()
    key = _key()
    try:
        data = json.loads(path.read_text())
        if data.get("key") == key and data.get("C", 0) > 0:
            _cached = float(data["C"])
            return _cached
    except (OSError, ValueError):
        pass
    _cached = measure()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"key": key, "C": _cached}))
        tmp.replace(path)
    except OSError:
        pass
    return _cached


def predicted_seconds(c: float, n: np.ndarray, n_sub: np.ndarray) -> np.ndarray:
    n = np.asarray(n, dtype=np.float64)
    return c * (2.0 + 2.0 * np.asarray(n_sub)) * n * n * np.log2(np.maximum(n, 2.0)) ** 2
