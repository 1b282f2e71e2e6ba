"""Benchmarks of convolution links (issue: convolution links).

    texvis-bake bench conv-link [--repeat 30]
        one 256^2 convolution link (planar-parallel square source / blocker / receiver):
        median time of images + FFT + mask, and its error against the exact visibility.

    texvis-bake bench shadows
        the furnished office (:mod:`.office`: 11k triangles, 2 ceiling panels), then the occluder
        sample (one floating blocker), each baked with and without convolution links against a
        converged Monte Carlo reference at penumbra points (points whose light is partly
        blocked); then plain hierarchical radiosity with eps_max and area_min lowered step by
        step until it reaches the convolution solve's errors, and the ratios of the times.

Errors: mean |B - B_ref| / display white over the penumbra points (a point is in penumbra when
between 5 % and 95 % of its unoccluded direct light is blocked, measured by 512 rays to the
lights), of the direct light alone (the shadows, which convolution links compute: the headline
ratio), of the indirect light and of the total radiosity (its indirect part comes from the same
standard links in both methods, so the total's ratio is smaller). Every solve runs in this one
process after a warm-up, so the ratios compare like with like on a noisy machine.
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
    (512 rays per point, :func:`texvis_bake.evaluate.reference_sets.blocked_fraction`)."""
    from ..evaluate.reference_sets import blocked_fraction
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
    from .occluder import make_occluder_floor

    return make_occluder_floor(), "occluder (samples/occluder_floor.usda: a floating blocker over a floor, 1 area light)"


METRICS = (("direct", "direct light (the shadows)"), ("total", "total radiosity"))


def _needed(plain_runs: list, target: float, key: str):
    """Seconds plain HR needs for error ``target`` in ``key``: log-log interpolation between the
    two runs that bracket it (None when no run reached it)."""
    for a, b in zip(plain_runs, plain_runs[1:]):
        ea, eb = a[key], b[key]
        if ea > target >= eb:
            s = np.log(target / ea) / np.log(eb / ea)
            return float(np.exp(np.log(a["seconds"]) + s * np.log(b["seconds"] / a["seconds"])))
    if plain_runs and plain_runs[0][key] <= target:
        return plain_runs[0]["seconds"]
    return None


def shadows(scene_name: str = "office", reference_samples: int = 2048, points: int = 6000,
            max_seconds: float = 240.0) -> dict:
    """Both solves' errors at penumbra points (mean |B - B_ref| / display white), split in two:
    ``direct``: the direct light alone (:func:`texvis_bake.solve.solver.direct_light` against
    next-event estimates, 2 x ``reference_samples`` per point): the shadows themselves, which
    convolution links compute; ``total``: all of the radiosity, the indirect light included,
    which both methods compute with the same standard links. Plain HR is refined until it
    reaches the convolution solve's error in both (or ``max_seconds``)."""
    from ..config import SolverConfig
    from ..prepare import prepare
    from ..reference import ReferenceEstimator
    from ..solve.exposure import luminance
    from ..solve.solver import direct_light

    scene, label = _scene(scene_name)
    prepared = prepare(scene)
    tri, bary, frac = _penumbra_points(scene, prepared.rays, points)
    t0 = time.perf_counter()
    est = ReferenceEstimator(scene, prepared.rays)
    ref_run = est.radiosity(tri, bary, samples=reference_samples, seed=11)
    ref_dir_run = est.direct_radiosity(tri, bary, samples=2 * reference_samples, seed=13)
    ref, ref_dir = luminance(ref_run.radiosity), luminance(ref_dir_run.radiosity)
    t_ref = time.perf_counter() - t0
    _solve(scene, SolverConfig())                                            # warm-up (numba)

    def errors(sol):
        white = sol.params.display_white_w_m2
        full = luminance(sol.evaluate(tri, bary))
        direct = luminance(direct_light(sol).evaluate(tri, bary))
        return {"total": float(np.mean(np.abs(full - ref)) / white),
                "direct": float(np.mean(np.abs(direct - ref_dir)) / white),
                "indirect": float(np.mean(np.abs((full - direct) - (ref - ref_dir))) / white)}

    rows = []
    sol, t_conv, _ = _solve(scene, SolverConfig())
    base = sol.params
    white = base.display_white_w_m2
    conv = {"method": "convolution", "seconds": t_conv, **errors(sol),
            "elements": sol.counts()["leaf_elements"], "links": sol.counts()["links"]["total"],
            "convolution_links": len(sol.textures), **{k: v for k, v in sol.textures.summary().items()
                                                         if k in ("ffts", "texture_size", "sub_blockers")}}
    rows.append(conv)
    plain_runs = []
    for f in (1, 2, 4, 8, 16, 32, 64, 128):
        cfg = dataclasses.replace(SolverConfig(), no_convolution=True, eps_max=base.eps_max_w_m2 / f,
                                  area_min=base.area_min_m2 / f)
        sol, t, _ = _solve(scene, cfg)
        run = {"method": f"plain HR, eps_max/{f}, area_min/{f}", "seconds": t, **errors(sol),
               "elements": sol.counts()["leaf_elements"], "links": sol.counts()["links"]["total"]}
        rows.append(run)
        plain_runs.append(run)
        if all(run[k] <= conv[k] for k, _ in METRICS) or t > max_seconds:
            break
    ratios = {}
    for key, what in METRICS:
        needed = _needed(plain_runs, conv[key], key)
        ratios[key] = {"what": what, "plain_seconds_for_equal_error": needed,
                       "speedup": (needed / t_conv) if needed else None, "reached": needed is not None}
    return {"scene": label,
            "penumbra_points": int(len(tri)), "reference_samples": reference_samples,
            "reference_seconds": t_ref,
            "reference_noise": {"total": float(np.mean(luminance(ref_run.stderr)) / white),
                                "direct": float(np.mean(luminance(ref_dir_run.stderr)) / white)},
            "runs": rows, "ratios": ratios,
            # the headline: the shadows' error (direct light), as before for compatibility
            "plain_seconds_for_equal_error": ratios["direct"]["plain_seconds_for_equal_error"],
            "speedup": ratios["direct"]["speedup"], "reached": ratios["direct"]["reached"]}


def print_conv_link(res: dict) -> None:
    print("one 256^2 convolution link (images + FFT + mask):")
    for k, v in res.items():
        print(f"  {k:22s} median {v['median_ms']:.2f} ms  ({v['ffts']} FFTs of side {v['fft_side']}, {v['texels']} texels)")


def print_shadows(res: dict) -> None:
    noise = res["reference_noise"]
    print(f"{res['scene']}: {res['penumbra_points']} penumbra points, reference "
          f"{res['reference_samples']} paths/point + {2 * res['reference_samples']} direct-light samples "
          f"({res['reference_seconds']:.1f} s; its standard error {noise['total']:.4f} / {noise['direct']:.4f})")
    print("  mean |B - B_ref| / display white at the penumbra points: of the direct light (the shadows),")
    print("  of the indirect light, and of the total radiosity")
    print(f"  {'method':34s} {'time s':>8s} {'direct':>8s} {'indirect':>8s} {'total':>8s} {'elements':>9s} {'links':>9s} conv")
    for r in res["runs"]:
        print(f"  {r['method']:34s} {r['seconds']:8.2f} {r['direct']:8.4f} {r['indirect']:8.4f} {r['total']:8.4f} "
              f"{r['elements']:9d} {r['links']:9d} {r.get('convolution_links', '')}")
    for key, q in res["ratios"].items():
        if q["reached"]:
            print(f"  {q['what']}: plain HR needs {q['plain_seconds_for_equal_error']:.2f} s for the convolution "
                  f"solve's error: {q['speedup']:.1f}x the convolution solve's time")
        else:
            print(f"  {q['what']}: plain HR did not reach the convolution solve's error within the sweep")
