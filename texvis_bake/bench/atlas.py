"""Benchmark of the lightmap stage: ``texvis-bake bench atlas [--sizes 20000,70000]``.

For generated rooms of about the given triangle counts: chart computation + packing (xatlas),
texel evaluation and the EXR + PNG files (the bake's own lightmap step), then the export of the
lightmapped asset (vertex split + USD .usdc, and + .glb), with an empty chart cache (cold) and
again with the charts cached, in one process.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def run(triangle_counts: list[int]) -> list[dict]:
    from ..config import LightmapOptions, SolverConfig
    import time

    from ..bake.asset import build_asset
    from ..io import writer_for
    from ..pipeline import bake_lightmap_files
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
                for label in ("cold", "cached"):
                    times: dict[str, float] = {}
                    exr = Path(tmp) / f"lm_{n}_{label}.exr"
                    info, lm = bake_lightmap_files(LightmapOptions(), 0, sol, exr, times)
                    export = {}
                    for suffix in (".usdc", ".glb"):
                        t = time.perf_counter()
                        out = Path(tmp) / f"out_{n}_{label}{suffix}"
                        writer_for(out)(out, build_asset(sol, lm, info["png_scale_w_m2"]), lightmap_exr=exr,
                                        lightmap_png=exr.with_suffix(".png"))
                        export[suffix] = time.perf_counter() - t
                    rows.append({"triangles": scene.n_triangles, "run": label, "atlas_s": times["atlas"],
                                 "texels_s": times["texels"], "files_s": times["lightmap_files"],
                                 "usdc_s": export[".usdc"], "glb_s": export[".glb"],
                                 "total_s": sum(times.values()) + export[".usdc"],
                                 "size": f"{info['width']}x{info['height']}", "texels": info["covered_texels"]})
                prepared.close()
        finally:
            if old is None:
                os.environ.pop("XDG_CACHE_HOME", None)
            else:
                os.environ["XDG_CACHE_HOME"] = old
    return rows


def main(triangle_counts: list[int]) -> int:
    rows = run(triangle_counts)
    head = ("triangles", "run", "atlas s", "texels s", "files s", "usdc s", "glb s", "total s", "atlas", "texels")
    print("{:>9s} {:6s} {:>8s} {:>8s} {:>8s} {:>8s} {:>8s} {:>8s} {:>10s} {:>9s}".format(*head))
    for r in rows:
        print(f"{r['triangles']:9d} {r['run']:6s} {r['atlas_s']:8.2f} {r['texels_s']:8.2f} {r['files_s']:8.2f} "
              f"{r['usdc_s']:8.2f} {r['glb_s']:8.2f} {r['total_s']:8.2f} {r['size']:>10s} {r['texels']:9d}")
    print("total = atlas + texels + files + usdc export (the .glb export is shown beside it)")
    return 0
