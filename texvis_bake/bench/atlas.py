"""Benchmark of the lightmap stage: ``texvis-bake bench atlas [--sizes 20000,70000]``.

For generated rooms of about the given triangle counts: chart computation + packing (xatlas),
texel evaluation and the EXR + PNG files, with an empty chart cache (cold) and again with the
charts cached, in one process.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path


def run(triangle_counts: list[int]) -> list[dict]:
    import os

    from ..bake.atlas import build_atlas
    from ..bake.lightmap import auto_density, bake_lightmap, png_scale_w_m2, receiving_triangles
    from ..config import SolverConfig
    from ..io.images import write_exr, write_png
    from ..prepare import prepare
    from ..solve.solver import solve
    from .rooms import make_room

    rows = []
    old = os.environ.get("XDG_CACHE_HOME")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["XDG_CACHE_HOME"] = tmp
        try:
            for n in triangle_counts:
                scene = make_room(n // 2)
                prepared = prepare(scene)
                sol = solve(prepared, SolverConfig())
                mask = receiving_triangles(scene)
                density = auto_density(scene, mask)
                for label in ("cold", "cached"):
                    t0 = time.perf_counter()
                    atlas = build_atlas(scene, density, 4096, 2, 0, mask)
                    t1 = time.perf_counter()
                    lm = bake_lightmap(sol, atlas, mask)
                    t2 = time.perf_counter()
                    out = Path(tmp) / f"lm_{n}_{label}.exr"
                    write_exr(out, lm.irradiance_w_m2)
                    write_png(out.with_suffix(".png"), lm.irradiance_w_m2, png_scale_w_m2(sol.params.display_white_w_m2))
                    t3 = time.perf_counter()
                    rows.append({"triangles": scene.n_triangles, "run": label, "atlas_s": t1 - t0,
                                 "texels_s": t2 - t1, "files_s": t3 - t2, "total_s": t3 - t0,
                                 "size": f"{atlas.width}x{atlas.height}",
                                 "texels": int(lm.covered.sum())})
                prepared.close()
        finally:
            if old is None:
                os.environ.pop("XDG_CACHE_HOME", None)
            else:
                os.environ["XDG_CACHE_HOME"] = old
    return rows


def main(triangle_counts: list[int]) -> int:
    rows = run(triangle_counts)
    print(f"{'triangles':>9s} {'run':6s} {'atlas s':>8s} {'texels s':>8s} {'files s':>8s} {'total s':>8s} {'atlas':>10s} {'texels':>9s}")
    for r in rows:
        print(f"{r['triangles']:9d} {r['run']:6s} {r['atlas_s']:8.2f} {r['texels_s']:8.2f} {r['files_s']:8.2f} "
              f"{r['total_s']:8.2f} {r['size']:>10s} {r['texels']:9d}")
    return 0
