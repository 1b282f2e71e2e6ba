"""One bake, stage by stage: load -> prepare -> solve -> bake -> export (+ report)."""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from .bake.vertex_colors import bake_vertex_colors
from .bake.atlas import build_atlas
from .bake.lightmap import auto_density, bake_lightmap, png_scale_w_m2, receiving_triangles
from .config import BakeJob, LightmapOptions
from .errors import ConfigError, WriteError
from .io import read_scene, writer_for
from .io.images import write_exr, write_png
from .outputs import check_writable
from .prepare import prepare
from .progress import Progress
from .report import build_report, write_report
from .solve.solver import solve


@dataclass
class BakeResult:
    report: dict
    solution: object


def run_bake(job: BakeJob, progress: Progress | None = None) -> BakeResult:
    """Run one bake job; raises TexvisError subclasses on bad input or output."""
    progress = progress or Progress(False)
    if not job.scene:
        raise ConfigError("no scene given")
    if not job.output:
        raise ConfigError("no output file given (-o)")
    out = Path(job.output)
    if Path(job.scene).resolve() == out.resolve():
        raise WriteError(out, "refusing to overwrite the input scene")
    writer = writer_for(out)               # fail fast on an unknown output format
    check_writable(out, job.overwrite)
    if job.report:
        check_writable(job.report, job.overwrite)
    lightmap_path = Path(job.atlas.lightmap) if job.atlas.lightmap else None
    if lightmap_path is not None:
        if lightmap_path.suffix.lower() != ".exr":
            raise ConfigError(f"--lightmap {lightmap_path}: the lightmap is written as .exr (a PNG goes beside it)")
        check_writable(lightmap_path, job.overwrite)
        check_writable(lightmap_path.with_suffix(".png"), job.overwrite)
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    progress.update("loading", force=True)
    scene = read_scene(job.scene, job.load)
    times["load"] = time.perf_counter() - t0
    if not scene.has_light() and not job.load.allow_no_lights:
        raise ConfigError(f"{job.scene}: the scene has no light and no emissive surface; it would "
                          "bake black (pass --allow-no-lights to bake it anyway)")
    t = time.perf_counter()
    progress.update("preparing hierarchy", force=True)
    prepared = prepare(scene, threads=job.solver.threads)
    try:
        times["prepare"] = time.perf_counter() - t
        t = time.perf_counter()
        solution = solve(prepared, job.solver, progress=progress.update)
        times["solve"] = time.perf_counter() - t
        t = time.perf_counter()
        progress.update("baking vertex colours", force=True)
        baked = bake_vertex_colors(solution)
        times["bake"] = time.perf_counter() - t
        lightmap_info = None
        if lightmap_path is not None:
            lightmap_info = bake_lightmap_files(job.atlas, job.solver.threads, solution, lightmap_path,
                                                times, progress, job.overwrite)
        t = time.perf_counter()
        progress.update(f"writing {out.name}", force=True)
        writer(out, baked, scene, overwrite=job.overwrite)
        times["export"] = time.perf_counter() - t
        times["total"] = time.perf_counter() - t0
        report = build_report(job=job, scene=scene, prepared=prepared, solution=solution,
                              times=times, output=str(out))
        if lightmap_info is not None:
            report["lightmap"] = lightmap_info
        if job.report:
            write_report(job.report, report, overwrite=job.overwrite)
    finally:
        prepared.close()
        progress.done()
    return BakeResult(report, solution)


def bake_lightmap_files(opts: LightmapOptions, threads: int, solution, path: Path, times: dict,
                        progress: Progress | None = None, overwrite: bool = False) -> dict:
    """Atlas, texels and the EXR + PNG files; adds their seconds to ``times`` ('atlas',
    'texels', 'lightmap_files') and returns the report's ``lightmap`` section."""
    progress = progress or Progress(False)
    scene = solution.prepared.scene
    mask = receiving_triangles(scene)
    density = opts.texels_per_m or auto_density(scene, mask)
    t = time.perf_counter()
    progress.update("lightmap atlas (xatlas)", force=True)
    atlas = build_atlas(scene, density, opts.atlas_max_size, opts.padding, threads, mask)
    times["atlas"] = time.perf_counter() - t
    t = time.perf_counter()
    progress.update("lightmap texels", force=True)
    lm = bake_lightmap(solution, atlas, mask)
    times["texels"] = time.perf_counter() - t
    t = time.perf_counter()
    scale = png_scale_w_m2(solution.params.display_white_w_m2)
    write_exr(path, lm.irradiance_w_m2, overwrite=overwrite)
    png = path.with_suffix(".png")
    write_png(png, lm.irradiance_w_m2, scale, overwrite=overwrite)
    times["lightmap_files"] = time.perf_counter() - t
    return {"exr": str(path), "png": str(png), "width": atlas.width, "height": atlas.height,
            "texels_per_m": atlas.texels_per_m, "texels_per_m_requested": density,
            "padding": atlas.padding, "covered_fraction": float(lm.covered.mean()),
            "filled_fraction": float(lm.filled.mean()),
            "covered_texels": int(lm.covered.sum()), "charts_cached": atlas.charts_cached,
            "charts_computed": atlas.charts_computed, "png_scale_w_m2": scale,
            "holds": "irradiance W/m^2 (light the renderer multiplies by albedo; emission not included)"}
