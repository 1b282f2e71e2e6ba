"""The bake report (JSON): what was simulated, what it cost, what was skipped and why."""
from __future__ import annotations

import json
import platform
import resource
import sys
from dataclasses import asdict, is_dataclass
from pathlib import Path

import numpy as np

from .outputs import atomic_path
from .radiometry import LUMINANCE


def peak_memory_mb() -> float:
    """Peak resident memory of this process (MiB)."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024.0 if sys.platform != "darwin" else kb / 1024.0 / 1024.0


def _plain(x):
    if is_dataclass(x):
        return {k: _plain(v) for k, v in asdict(x).items()}
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, float) and (x != x or x in (float("inf"), float("-inf"))):
        return None
    return x


def build_report(*, job, scene, prepared, solution, times: dict, output: str) -> dict:
    from . import __version__
    from .solve.solver import GMRES_RESTART

    counts = solution.counts()
    rs = solution.refine_stats
    return _plain({
        "texvis_bake": __version__,
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": __import__("os").cpu_count()},
        "input": {"file": str(scene.source), "triangles": scene.n_triangles,
                  "objects": len(scene.object_names), "lights": int(scene.object_is_light.sum()),
                  "directional_lights": len(scene.directional), "meters_per_unit": scene.meters_per_unit,
                  "up_axis": scene.up_axis, "zero_area_triangles_removed": scene.removed_zero_area,
                  "diagonal_m": scene.diagonal()},
        "output": output,
        "parameters": {"resolved": solution.params.as_dict(), "solver": job.solver, "load": job.load},
        "times_s": times,
        "hierarchy": counts,
        "solve": {
            "passes": solution.stats.passes,
            "iterations_per_pass": solution.stats.iterations,
            "iterations": int(sum(solution.stats.iterations)),
            "solver": ("Jacobi sweeps, then restarted GMRES (restart %d) on the same linear system" % GMRES_RESTART
                       if solution.stats.indirect.get("method") != "rays" else
                       "direct light: one gather of the links from the exitance; indirect light: ray "
                       "transport between leaf elements, bounces summed (solve.transport)"),
            "indirect": solution.stats.indirect,
            "residual_relative_to_display_white": solution.stats.residual_rel,
            "tolerance": solution.params.tolerance,
            "rays": solution.stats.rays,
            "seconds_refine": solution.stats.seconds_refine,
            "seconds_iterate": solution.stats.seconds_iterate,
            "refinement": rs,
            "energy_normalisation": ({"seconds": solution.stats.seconds_normalisation,
                                      **solution.stats.normalisation}
                                     if solution.stats.normalisation else
                                     "not used (indirect = rays: the links carry the direct light only)"
                                     if solution.stats.indirect.get("method") == "rays" else "disabled"),
            "receiver_balance": solution.stats.receiver_balance,
        },
        "effects": _effects(solution),
        "sky": _sky(scene, prepared),
        "cutouts": _cutouts(scene, prepared),
        "memory": {"peak_rss_mib": peak_memory_mb(),
                   "node_table_mib": prepared.hierarchy.nodes.nbytes() / 2 ** 20,
                   "links_mib": solution.links.nbytes() / 2 ** 20,
                   "bytes_per_link": solution.links.nbytes() / max(len(solution.links), 1)},
        "notes": scene.notes,
    })


def _sky(scene, prepared) -> dict:
    """The skies (DomeLights) as the distant sources the solver linked to."""
    sky = prepared.sky
    if not scene.skies:
        return {"skies": 0, "why_not": "the scene has no DomeLight"}
    power = (sky.radiance_w_m2_sr @ LUMINANCE) * sky.solid_angle_sr
    suns = sky.is_sun
    share = float(power[suns].sum() / power.sum()) if power.sum() > 0 else 0.0
    return {"skies": len(scene.skies), "sources": len(sky), "suns": int(suns.sum()),
            "solid_angle_sr": {"sources_total": float(sky.solid_angle_sr.sum()),
                               "suns": float(sky.solid_angle_sr[suns].sum())},
            "power_share_of_suns": share,
            "per_sky": sky.stats,
            "portals": _portals(scene, prepared)}


def _portals(scene, prepared) -> dict:
    """The sky portals (PortalLight) as area sources, and what they spared."""
    ps = prepared.portals
    if ps is None or not len(ps):
        return {"count": 0, "why_not": "the scene has no UsdLux.PortalLight: every sky cell is linked to the "
                "whole scene, the interior included"}
    inside = ps.interior_patch[:-len(ps.portal)] if ps.interior_patch is not None and len(ps.portal) else np.zeros(0, bool)
    area = prepared.hierarchy.patches.area[:len(inside)]
    return {"count": len(ps), "sources": int(len(ps.portal)), "portals": ps.report(),
            "interior_area_share": float(area[inside].sum() / max(area.sum(), 1e-300)) if len(inside) else 0.0,
            "why": "the sky is seen from inside only through the portals: each is an area source of the sky it "
                   "passes in (suns stay distant sources); the sky's cells light only what sees the sky otherwise"}


def _cutouts(scene, prepared) -> dict:
    """Alpha cut-out surfaces, translucent ones baked opaque, and what the alpha test did to rays."""
    counts = np.bincount(scene.tri_material, minlength=len(scene.material_names)) if scene.n_triangles else \
        np.zeros(len(scene.material_names), dtype=np.int64)
    surfaces = [{"material": name, "triangles": int(counts[m]), "alpha": c.source, "threshold": c.threshold,
                 "texture_coverage": c.coverage, "mean_opacity": c.opacity_mean}
                for m, (name, c) in enumerate(zip(scene.material_names, scene.material_cutout)) if c is not None]
    out = {"surfaces": surfaces,
           "translucent_treated_opaque": list(scene.translucent_materials),
           "rule": "opacity >= threshold is solid, below it the surface is absent (USD opacityThreshold > 0, "
                   "glTF MASK, OBJ map_d at 0.5); opacity < 1 without a threshold is baked opaque"}
    if not surfaces:
        out["why_not"] = "no material has an alpha cut-out"
        return out
    rays = prepared.rays
    out["rays"] = {"cast": rays.rays_cast, "met_a_cutout": rays.cutout_rays,
                   "let_through_by_alpha": rays.cutout_rays_passed}
    out["convolution_blockers"] = "drawn from the alpha texture (coverage of present texels)"
    return out


def _effects(solution) -> dict:
    """What the solver chose to simulate, and why not elsewhere (convolution links)."""
    rs = solution.refine_stats
    out = {"refinement_stopped_at_area_min": rs.forced,
           "smooth_shadow_stops": rs.smooth_shadow_stops}
    if solution.decide_stats is None:
        out["convolution"] = {"links": 0, "why_not": "disabled (--no-convolution): shadows come "
                              "from refined standard links only"}
        return out
    tex = solution.textures.summary()
    ds = solution.decide_stats
    conv = {**tex, "candidates": ds.candidates, "refused": ds.refused,
            "seconds_rest_of_solve": max(solution.stats.seconds_total - tex.get("seconds_images", 0.0)
                                         - tex.get("seconds_fft", 0.0), 0.0)}
    if tex["links"] == 0:
        top = max(ds.refused.items(), key=lambda kv: kv[1]) if ds.candidates else None
        conv["why_not"] = ("no transfer was a candidate (no element pair with partial visibility)"
                           if not ds.candidates else f"every candidate was refused; most often: {top[0]}")
    out["convolution"] = conv
    return out


def write_report(path: str | Path, report: dict, overwrite: bool = False) -> None:
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(json.dumps(report, indent=2, sort_keys=False) + "\n", encoding="utf-8")
