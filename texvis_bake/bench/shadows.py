"""Benchmarks of convolution links (issue: convolution links).

    texvis-bake bench conv-link [--repeat 30]
        one 256^2 convolution link (planar-parallel square source / blocker / receiver):
        median time of images + FFT + mask, and its error against the exact visibility.

    texvis-bake bench shadows
        the furnished office (:mod:`.office`: 11k triangles, 2 ceiling panels), then the occluder
        sample (one floating blocker), each baked with and without convolution links against a
        converged Monte Carlo reference at penumbra points (points whose light is partly
        blocked); then plain hierarchical radiosity with eps_max and area_min lowered step by
        step until it reaches the convolution solve's shadow error, and the ratio of the times.

Shadow error: mean |B - B_ref| / display white over the penumbra points (a point is in penumbra
when between 5 % and 95 % of its unoccluded direct light is blocked, measured by 512 rays to the
lights). Every solve runs in this one process after a warm-up, so the ratios compare like with
like on a noisy machine.
"""
from __future__ import annotations

import dataclasses
import statistics
import time

import numpy as np


def conv_link(repeat: int = 30) -> dict:
    from ..solve.convolution.mask import Source, make_frame, shadow_mask

    def square(cx, half, z):
        return np.array([[cx - half, -half, z], [cx + half, -half, z], [cx + half, half, z], [cx - half, half, z]])

    src = Source(polys=square(0, 0.15, 1.0)[None], nverts=np.array([4]), values=np.array([1.0]),
                 centre=np.array([0, 0, 1.0]), normal=np.array([0, 0, -1.0]))
    recv = square(0, 0.5, 0.0)
    bl = square(0.05, 0.2, 0.4)
    tris = np.stack([bl[[0, 1, 2]], bl[[0, 2, 3]]])
    frame = make_frame(src, recv, 4)
    out = {}
    for weighted in (False, True):
        shadow_mask(frame, src, recv, 4, [tris], 256, irradiance_weighted=weighted)   # warm-up
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            m, t = shadow_mask(frame, src, recv, 4, [tris], 256, irradiance_weighted=weighted)
            times.append(time.perf_counter() - t0)
        out["irradiance-weighted" if weighted else "area fraction (seed)"] = {
            "median_ms": 1e3 * statistics.median(times), "ffts": t.ffts, "fft_side": t.fft_side,
            "texels": int(m.v.size)}
    return out


def _penumbra_points(scene, rays, n: int, seed: int = 3):
    """Surface points (tri, bary) in penumbra and their blocked fraction of direct light
    (512 rays per point, :func:`texvis_bake.evaluate.reference.blocked_fraction`)."""
    from ..evaluate.reference import blocked_fraction
    from ..reference import sample_surface_points

    emit = scene.tri_exitance().max(axis=1) > 0
    tri, bary = sample_surface_points(scene, n, seed=seed, tri_mask=~emit)
    frac = blocked_fraction(scene, rays, tri, bary, k=512, seed=seed)
    keep = (frac > 0.05) & (frac < 0.95)
    return tri[keep], bary[keep], frac[keep]


def _solve(scene, cfg):
    from ..prepare import prepare
    from ..solve.solver import solve

    prepared = prepare(scene)
    t0 = time.perf_counter()
    sol = solve(prepared, cfg)
    return sol, time.perf_counter() - t0, prepared


def _scene(name: str):
    if name == "office":
        from .office import make_office

        return make_office(), "office (11,242 triangles, 2 area lights, furniture)"
    from pathlib import Path

    from ..io import read_scene

    path = Path(__file__).resolve().parents[2] / "samples" / "occluder_floor.usda"
    return read_scene(path), "occluder sample (a floating blocker over a floor, 1 area light)"


def shadows(scene_name: str = "office", reference_samples: int = 2048, points: int = 6000,
            max_seconds: float = 240.0) -> dict:
    from ..config import SolverConfig
    from ..prepare import prepare
    from ..reference import ReferenceEstimator
    from ..solve.exposure import luminance

    scene, label = _scene(scene_name)
    prepared = prepare(scene)
    tri, bary, frac = _penumbra_points(scene, prepared.rays, points)
    t0 = time.perf_counter()
    ref = luminance(ReferenceEstimator(scene, prepared.rays).radiosity(
        tri, bary, samples=reference_samples, seed=11).radiosity)
    t_ref = time.perf_counter() - t0
    _solve(scene, SolverConfig())                                            # warm-up (numba)

    def error(sol):
        white = sol.params.display_white_w_m2
        return float(np.mean(np.abs(luminance(sol.evaluate(tri, bary)) - ref)) / white)

    rows = []
    sol, t_conv, _ = _solve(scene, SolverConfig())
    base = sol.params
    conv = {"method": "convolution", "seconds": t_conv, "shadow_error": error(sol),
            "elements": sol.counts()["leaf_elements"], "links": sol.counts()["links"]["total"],
            "convolution_links": len(sol.textures), **{k: v for k, v in sol.textures.summary().items()
                                                         if k in ("ffts", "texture_size", "sub_blockers")}}
    rows.append(conv)
    plain_runs = []
    for f in (1, 2, 4, 8, 16, 32, 64, 128):
        cfg = dataclasses.replace(SolverConfig(), no_convolution=True, eps_max=base.eps_max_w_m2 / f,
                                  area_min=base.area_min_m2 / f)
        sol, t, _ = _solve(scene, cfg)
        run = {"method": f"plain HR, eps_max/{f}, area_min/{f}", "seconds": t, "shadow_error": error(sol),
               "elements": sol.counts()["leaf_elements"], "links": sol.counts()["links"]["total"]}
        rows.append(run)
        plain_runs.append(run)
        if run["shadow_error"] <= conv["shadow_error"] or t > max_seconds:
            break
    # Time plain HR needs for the convolution solve's error: log-log interpolation between the
    # two runs that bracket it (None when no run reached it).
    needed = None
    for a, b in zip(plain_runs, plain_runs[1:]):
        if a["shadow_error"] > conv["shadow_error"] >= b["shadow_error"]:
            s = np.log(conv["shadow_error"] / a["shadow_error"]) / np.log(b["shadow_error"] / a["shadow_error"])
            needed = float(np.exp(np.log(a["seconds"]) + s * np.log(b["seconds"] / a["seconds"])))
    if needed is None and plain_runs[0]["shadow_error"] <= conv["shadow_error"]:
        needed = plain_runs[0]["seconds"]
    return {"scene": label,
            "penumbra_points": int(len(tri)), "reference_samples": reference_samples,
            "reference_seconds": t_ref, "runs": rows, "plain_seconds_for_equal_error": needed,
            "speedup": (needed / t_conv) if needed else None,
            "reached": needed is not None}


def print_conv_link(res: dict) -> None:
    print("one 256^2 convolution link (images + FFT + mask):")
    for k, v in res.items():
        print(f"  {k:22s} median {v['median_ms']:.2f} ms  ({v['ffts']} FFTs of side {v['fft_side']}, {v['texels']} texels)")


def print_shadows(res: dict) -> None:
    print(f"{res['scene']}: {res['penumbra_points']} penumbra points, reference "
          f"{res['reference_samples']} paths/point ({res['reference_seconds']:.1f} s)")
    print(f"  {'method':34s} {'time s':>8s} {'shadow err':>10s} {'elements':>9s} {'links':>9s} conv")
    for r in res["runs"]:
        print(f"  {r['method']:34s} {r['seconds']:8.2f} {r['shadow_error']:10.4f} {r['elements']:9d} "
              f"{r['links']:9d} {r.get('convolution_links', '')}")
    if res["reached"]:
        print(f"  plain HR needs {res['plain_seconds_for_equal_error']:.2f} s for the convolution solve's "
              f"shadow error: {res['speedup']:.1f}x the convolution solve's time")
    else:
        print("  plain HR did not reach the convolution solve's shadow error within the sweep")
