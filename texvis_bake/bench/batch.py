"""Benchmark of batch runs: ``texvis-bake bench batch [--sizes ...]``.

Writes 8 generated rooms (:func:`texvis_bake.bench.rooms.make_room`, 1k to 16k polygons) as
OBJ files and one batch pipeline over them, then runs it (every scene forced) one at a time in
this process, with ``--jobs 2`` and on a 2-worker Dask LocalCluster, side by side in one run.
For each it prints the wall time, the speed-up over the serial run, the bakes' own seconds and
the overhead per job: (wall x parallel slots - sum of the bakes' seconds) / jobs, i.e. what each
job costs besides its bake (hashing, process or worker start-up, scheduling, slots left idle).
"""
from __future__ import annotations

import io
import math
import tempfile
import time
from pathlib import Path

import numpy as np

DEFAULT_SIZES = [int(round(x, -2)) for x in np.geomspace(1000, 16000, 8)]


def write_obj(scene, path: Path) -> Path:
    """``scene`` (triangles, materials with reflectance and exitance) as OBJ + MTL (Ke = M / pi)."""
    mtl = path.with_suffix(".mtl")
    with open(mtl, "w", encoding="utf-8") as f:
        for i, name in enumerate(scene.material_names):
            kd = scene.material_reflectance[i]
            ke = scene.material_exitance[i] / math.pi
            f.write(f"newmtl m{i}\nKd {kd[0]:.6g} {kd[1]:.6g} {kd[2]:.6g}\nKe {ke[0]:.6g} {ke[1]:.6g} {ke[2]:.6g}\n")
    with open(path, "w", encoding="utf-8") as f:
        f.write(f"mtllib {mtl.name}\n")
        np.savetxt(f, scene.positions, fmt="v %.6f %.6f %.6f")
        for o, name in enumerate(scene.object_names):
            tris = np.nonzero(scene.tri_object == o)[0]
            if len(tris) == 0:
                continue
            f.write(f"o {name.strip('/').replace('/', '_') or f'object{o}'}\n")
            for m in np.unique(scene.tri_material[tris]):
                f.write(f"usemtl m{m}\n")
                np.savetxt(f, scene.triangles[tris[scene.tri_material[tris] == m]] + 1, fmt="f %d %d %d")
    return path


def _project(root: Path, sizes: list[int]) -> tuple[Path, int]:
    from .rooms import make_room

    scenes = root / "rooms"
    scenes.mkdir(parents=True)
    tris = 0
    for n in sizes:
        room = make_room(n, seed=n)
        tris += len(room.triangles)
        write_obj(room, scenes / f"room_{n:05d}.obj")
    pipeline = root / "batch.toml"
    pipeline.write_text('scenes = ["rooms/*.obj"]\noutput = "baked/{stem}.usdc"\n', encoding="utf-8")
    return pipeline, tris


def main(sizes: list[int] | None = None) -> int:
    from ..batch.run import run_batch

    sizes = sizes or DEFAULT_SIZES
    with tempfile.TemporaryDirectory(prefix="texvis-bench-batch-") as tmp:
        pipeline, tris = _project(Path(tmp), sizes)
        print(f"{len(sizes)} generated rooms ({min(sizes):,}-{max(sizes):,} polygons, {tris:,} triangles), "
              "default quality; every scene forced")
        rows = []
        for label, slots, kwargs in (("serial", 1, {}), ("--jobs 2", 2, {"jobs": 2}),
                                     ("LocalCluster 2 workers", 2, {"scheduler": "local", "jobs": 2})):
            t0 = time.perf_counter()
            summary = run_batch(pipeline, force=True, out=io.StringIO(), **kwargs)
            wall = time.perf_counter() - t0
            if summary.exit_code:
                bad = [o for o in summary.outcomes if o.error]
                print(f"{label}: failed: {bad[0].error if bad else summary.exit_code}")
                return 1
            baking = sum(o.seconds for o in summary.outcomes)
            rows.append((label, wall, baking, (wall * slots - baking) / len(sizes)))
        serial = rows[0][1]
        print(f"\n{'executor':24s} {'wall s':>8s} {'speed-up':>9s} {'bakes s':>8s} {'overhead s/job':>15s}")
        for label, wall, baking, over in rows:
            print(f"{label:24s} {wall:8.1f} {serial / wall:8.2f}x {baking:8.1f} {over:15.2f}")
    return 0
