"""Compile the numba kernels a bake needs ahead of the first bake (``texvis-bake warmup``).

Kernels are compiled on first use and cached (``cache=True``) beside their modules in
``__pycache__`` or, where the package directory is read-only, in numba's per-user cache
(``NUMBA_CACHE_DIR`` overrides both). On a fresh install the first bake would spend about 1.5
minutes compiling; ``python3 dev.py`` runs this right after installing, and container images
should run it at build time (``RUN texvis-bake warmup``) so that every bake starts warm.

The warm-up bakes a small generated room (ceiling lights, desks whose shadows take convolution
links, ray transport, the final gather, the atlas and the USD export) in a temporary folder, so
the kernels are compiled with the argument types real bakes pass them (a test checks that a
bake of the Cornell sample after it compiles nothing more).
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

# Polygons of the generated room: large enough for every code path (convolution links, cluster
# links, the gather's partly visible links), small enough to bake in seconds once compiled.
WARMUP_POLYGONS = 400


def warm_up(progress=None) -> dict:
    """Bake the warm-up room to USD in a temporary folder (the glTF writer compiles nothing);
    returns the seconds it took and the number of kernel signatures numba holds afterwards."""
    from .bench.rooms import make_room
    from .config import BakeJob, SolverConfig
    from .pipeline import run_bake

    say = progress or (lambda message: None)
    scene = make_room(WARMUP_POLYGONS, seed=0)
    times = {}
    with tempfile.TemporaryDirectory(prefix="texvis-warmup-") as tmp:
        t0 = time.perf_counter()
        say(f"warm-up bake of a generated room ({scene.n_triangles:,} triangles)")
        # No time limit on a convolution link: which links pass it depends on the FFT cost this
        # machine measured (a loaded machine measures more), and the warm-up must take them all.
        job = BakeJob(scene="<warm-up room>", output=str(Path(tmp) / "room.usdc"), solver=SolverConfig(t_max=1e9))
        run_bake(job, scene=scene)
        times["bake"] = round(time.perf_counter() - t0, 2)
    # Sky portals' ray test (the warm-up room has no sky): compiled with the types bakes pass.
    import numpy as np

    from .prepare.portals import _crossed

    _crossed(np.zeros((1, 3)), np.ones((1, 3)), np.zeros((1, 4, 3)), np.ones((1, 3)))
    return {"seconds": times, "kernels_compiled": compiled_kernels()}


def compiled_kernels() -> int:
    """How many (kernel, signature) pairs the imported texvis_bake modules hold compiled."""
    return sum(len(d.signatures) for d in kernels())


def kernels() -> list:
    """Every numba dispatcher defined in an imported ``texvis_bake`` module."""
    import sys

    from numba.core.registry import CPUDispatcher

    out = []
    for name, module in list(sys.modules.items()):
        if not name.startswith("texvis_bake") or module is None:
            continue
        for value in vars(module).values():
            if isinstance(value, CPUDispatcher) and value.__module__ == name:
                out.append(value)
    return out
