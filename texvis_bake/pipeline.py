"""One bake, stage by stage: load -> prepare -> solve -> bake -> export (+ report)."""
from __future__ import annotations

import contextlib
import math
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from .bake.vertex_colors import bake_vertex_colors
from .bake.asset import build_asset
from .bake.atlas import ChartJob, atlas_from_uvs, build_atlas
from .bake.final_gather import gather_rays, prepare_gather
from .bake.sides import SIDES_BACK_ONLY, SIDES_BOTH, SIDES_FRONT_ONLY, lightmap_sides
from .bake.lightmap import auto_density, bake_lightmap, png_scale_w_m2, receiving_triangles
from .config import BakeJob, LightmapOptions, quality_factor
from .errors import ConfigError, WriteError
from .io import read_scene, writer_for
from .io.images import write_exr, write_png
from .limits import Budget
from .outputs import check_writable
from .prepare import prepare
from .progress import Progress
from .report import build_report, write_report
from .solve.solver import solve


@dataclass
class BakeResult:
    report: dict
    solution: object


def _lightmap_paths(job: BakeJob, out: Path) -> tuple[Path, bool]:
    """Where the lightmap EXR goes and whether it is kept (a .glb/.usdz holds it inside)."""
    if job.atlas.lightmap:
        p = Path(job.atlas.lightmap)
        if p.suffix.lower() != ".exr":
            raise ConfigError(f"--lightmap {p}: the lightmap is written as .exr (a PNG goes beside it)")
        return p, True
    if out.suffix.lower() in (".glb", ".usdz") or job.atlas.vertex_colors:
        return Path(tempfile.mkdtemp(prefix="texvis-lightmap-")) / f"{out.stem}_lightmap.exr", False
    return out.parent / f"{out.stem}_lightmap.exr", True


def run_bake(job: BakeJob, progress: Progress | None = None, scene=None, provenance: dict | None = None) -> BakeResult:
    """Run one bake job; raises TexvisError subclasses on bad input or output. ``scene``: an
    already loaded :class:`~texvis_bake.scene.Scene` to bake instead of reading ``job.scene``
    (which still names the input in the report; used by the benchmarks for decimated scenes).
    ``provenance``: recorded as the report's ``batch`` section (the batch runner's bake key and
    input hashes)."""
    progress = progress or Progress(False)
    if not job.scene:
        raise ConfigError("no scene given")
    if not job.output:
        raise ConfigError("no output file given (-o)")
    out = Path(job.output)
    if Path(job.scene).resolve() == out.resolve():
        raise WriteError(out, "refusing to overwrite the input scene")
    writer = writer_for(out)               # fail fast on an unknown output format
    if job.atlas.vertex_colors and out.suffix.lower() not in (".usd", ".usda", ".usdc", ".usdz"):
        raise ConfigError(f"{out}: --vertex-colors writes USD only")
    if job.atlas.unlit and out.suffix.lower() not in (".gltf", ".glb"):
        raise ConfigError(f"{out}: --unlit applies to glTF outputs only")
    check_writable(out, job.overwrite)
    if job.report:
        check_writable(job.report, job.overwrite)
    want_lightmap = not job.atlas.vertex_colors or bool(job.atlas.lightmap)
    lightmap_path, keep_lightmap = _lightmap_paths(job, out)
    if keep_lightmap and want_lightmap:
        check_writable(lightmap_path, job.overwrite)
        check_writable(lightmap_path.with_suffix(".png"), job.overwrite)
    times: dict[str, float] = {}
    budget = Budget(job.solver.time_limit, job.solver.max_memory)
    t0 = time.perf_counter()
    progress.update("loading", force=True)
    if scene is None:
        scene = read_scene(job.scene, job.load)
    times["load"] = time.perf_counter() - t0
    budget.check("loading the scene")
    if not scene.has_light() and not job.load.allow_no_lights:
        raise ConfigError(f"{job.scene}: the scene has no light and no emissive surface; it would "
                          "bake black (pass --allow-no-lights to bake it anyway)")
    # The xatlas unwrap needs only the geometry: one worker process runs it during the solve.
    charts = ChartJob(scene, workers=1) if want_lightmap and not job.atlas.reuse_uv else None
    t = time.perf_counter()
    progress.update("preparing hierarchy", force=True)
    prepared = None
    written: list[Path] = []
    try:
        prepared = prepare(scene, threads=job.solver.threads, sky_quality_factor=quality_factor(job.solver.quality),
                           sky_count=job.solver.sky_sources)
        times["prepare"] = time.perf_counter() - t
        t = time.perf_counter()
        budget.check("preparing the hierarchy", 0, prepared.hierarchy.nodes.n)
        progress.update(f"solving ({prepared.hierarchy.nodes.n:,} nodes)", force=True)
        solution = solve(prepared, job.solver, progress=progress.update, budget=budget)
        times["solve"] = time.perf_counter() - t
        lightmap_info = lm = None
        if want_lightmap:
            written += [lightmap_path, lightmap_path.with_suffix(".png")]
            lightmap_info, lm = bake_lightmap_files(job.atlas, job.solver.threads, solution, lightmap_path,
                                                    times, progress, job.overwrite, quality=job.solver.quality,
                                                    budget=budget, charts=charts, seed=job.solver.seed)
            if not keep_lightmap:
                lightmap_info.update(exr=None, png=None, embedded_in=str(out))
        t = time.perf_counter()
        if job.atlas.vertex_colors:
            progress.update("baking vertex colours", force=True)
            baked = bake_vertex_colors(solution)
        else:
            baked = build_asset(solution, lm, lightmap_info["png_scale_w_m2"], with_radiosity=job.atlas.unlit)
        times["bake"] = time.perf_counter() - t
        budget.check("baking the asset")
        t = time.perf_counter()
        progress.update(f"writing {out.name}", force=True)
        if job.atlas.vertex_colors:
            from .io.usd_write import write_vertex_colors

            write_vertex_colors(out, baked, scene, overwrite=job.overwrite)
        else:
            writer(out, baked, lightmap_exr=lightmap_path, lightmap_png=lightmap_path.with_suffix(".png"),
                   unlit=job.atlas.unlit, overwrite=job.overwrite)
        times["export"] = time.perf_counter() - t
        times["total"] = time.perf_counter() - t0
        report = build_report(job=job, scene=scene, prepared=prepared, solution=solution,
                              times=times, output=str(out))
        if lightmap_info is not None:
            report["lightmap"] = lightmap_info
        if provenance is not None:
            report["batch"] = provenance
        if job.report:
            write_report(job.report, report, overwrite=job.overwrite)
    except BaseException:
        if keep_lightmap:           # a failed bake leaves none of its files behind
            for f in written:
                with contextlib.suppress(OSError):
                    f.unlink()
        raise
    finally:
        if charts is not None:
            charts.close()
        if not keep_lightmap:
            shutil.rmtree(lightmap_path.parent, ignore_errors=True)
        if prepared is not None:
            prepared.close()
        progress.done()
    return BakeResult(report, solution)


def build_lightmap_atlas(opts: LightmapOptions, threads: int, scene, mask, density: float,
                         charts: ChartJob | None = None, sides=None):
    """The atlas: the input's second UV set when asked (``reuse_uv``: one texel set per
    triangle), else xatlas charts with the two-sided layout ``sides`` (:mod:`.bake.sides`)."""
    if opts.reuse_uv:
        return atlas_from_uvs(scene, density, opts.atlas_max_size, opts.padding, mask)
    return build_atlas(scene, density, opts.atlas_max_size, opts.padding, threads, mask,
                       min_texels_across=opts.min_texels_across, keep_budget=opts.texels_per_m is None,
                       charts=charts, sides=sides)


def _sides_report(scene, sides) -> dict:
    """The report's view of the two-sided layout: triangles and area per layout."""
    if sides is None:
        return {"layout": "one texel set per triangle (input UV set)"}
    area = scene.triangle_areas()
    out = {}
    for code, name in ((SIDES_BOTH, "both_sides_lit"), (SIDES_FRONT_ONLY, "back_dark"),
                       (SIDES_BACK_ONLY, "front_dark")):
        sel = sides == code
        out[name] = {"triangles": int(sel.sum()), "area_m2": float(area[sel].sum())}
    return out


def _gather_report(opts: LightmapOptions, gather) -> dict:
    if gather is not None:
        return {"used": True, **gather.stats.as_dict()}
    why = "turned off (final_gather = false)" if not opts.final_gather else \
        "the links carry indirect light too (indirect = 'links'): texels read the solution's field"
    return {"used": False, "why": why}


def _atlas_warnings(atlas) -> list[str]:
    """One line for the under-sampled objects of the atlas, if any."""
    st = atlas.charts
    if not st.get("under_sampled_objects"):
        return []
    names = ", ".join(f"{u['object']} ({u['texels_across']:.2g})" for u in st["under_sampled"][:3])
    more = st["under_sampled_objects"] - min(3, len(st["under_sampled"]))
    want = st["min_texels_across"] or 1.0
    return [f"lightmap: {st['under_sampled_objects']} object(s) under {want:g} texels across: "
            f"{names}" + (f" and {more} more" if more > 0 else "")
            + " (raise --texels-per-m or --atlas-max-size)"]


def bake_lightmap_files(opts: LightmapOptions, threads: int, solution, path: Path, times: dict,
                        progress: Progress | None = None, overwrite: bool = False, quality: str = "medium",
                        budget: Budget | None = None, charts: ChartJob | None = None, seed: int = 1):
    """Atlas, texels and the EXR + PNG files; adds their seconds to ``times`` ('atlas',
    'texels', 'lightmap_files') and returns (the report's ``lightmap`` section, the Lightmap).
    The automatic density follows the quality knob: about a (1024 sqrt(f))^2 atlas."""
    progress = progress or Progress(False)
    scene = solution.prepared.scene
    mask = receiving_triangles(scene)
    density = opts.texels_per_m or auto_density(scene, mask, side=int(round(1024 * math.sqrt(quality_factor(quality)))))
    t = time.perf_counter()
    progress.update("lightmap atlas" + (" (input UVs)" if opts.reuse_uv else " (xatlas)"), force=True)
    sides = None if opts.reuse_uv else lightmap_sides(solution, mask)
    atlas = build_lightmap_atlas(opts, threads, scene, mask, density, charts, sides)
    times["atlas"] = time.perf_counter() - t
    if budget is not None:
        budget.check("packing the lightmap atlas")
    t = time.perf_counter()
    progress.update("lightmap texels", force=True)
    gather = None
    if opts.final_gather:
        gather = prepare_gather(solution, gather_rays(quality_factor(quality), opts.gather_rays), seed=seed)
    size = f"{atlas.width}x{atlas.height}"
    lm = bake_lightmap(solution, atlas, mask, gather=gather, progress=lambda f: progress.update(
        f"lightmap texels: final gather, {size} atlas", fraction=f))
    times["texels"] = time.perf_counter() - t
    if budget is not None:
        budget.check("evaluating the lightmap texels")
    t = time.perf_counter()
    scale = png_scale_w_m2(solution.params.display_white_w_m2, lm.irradiance_w_m2[lm.covered])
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
            "charts": atlas.charts, "two_sided": _sides_report(scene, sides),
            "final_gather": _gather_report(opts, gather),
            "warnings": _atlas_warnings(atlas),
            "layout": "input UV set 1" if opts.reuse_uv else "xatlas",
            "holds": "irradiance W/m^2 (light the renderer multiplies by albedo; emission not included)"}, lm
