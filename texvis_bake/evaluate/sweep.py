"""``texvis-bake sweep SCENE -o DIR``: what each step of quality costs in seconds and buys in error.

For every quality (the one knob) and method (convolution links, plain hierarchical radiosity
from the same refiner) the scene is solved and its lightmap baked in memory; the error is read
through the lightmap at the reference points (:mod:`.metrics`). The time of a run is solve +
lightmap (atlas packing + texels with the final gather, as a bake makes them; the xatlas charts
are computed once and cached, so they are not charged to any run). Written into DIR:

* ``sweep.csv``  one row per run, the seed's Fig. 15 columns included (links by kind,
  convolution links, texture size and sub-blockers min/mean/max, FFTs), and the relative error
  overall and by band of distance to the nearest concave edge (:mod:`.edges`);
* ``sweep.md``   the same as a Markdown table, plus the time plain HR needs for each
  convolution run's penumbra error (log-log interpolation along the plain curve);
* ``sweep.png``  error against time, log-log, one curve per method (penumbra error and
  relative RMSE side by side).
"""
from __future__ import annotations

import csv
import math
import platform
import time
from pathlib import Path

import numpy as np

from ..config import SolverConfig, quality_factor, quality_level
from ..errors import ConfigError
from .edges import BAND_NAMES, distance_bands, edge_distance
from .metrics import error_figures, lightmap_radiosity
from .reference_sets import reference_set

DEFAULT_QUALITIES = ("draft", "low", "medium", "high")
COLUMNS = ["quality", "q", "method", "seconds", "solve_s", "lightmap_s", "mean_rel", "p95_rel", "bias",
           *[f"band{i}_{k}" for i in range(4) for k in ("mean_rel", "bias", "points")],
           "rel_rmse", "p95", "mean_abs", "penumbra", "elements", "links", "links_element_from_element", "links_element_from_cluster",
           "links_cluster_from_element", "links_cluster_from_cluster", "links_from_directional",
           "convolution_links", "texture_min", "texture_mean", "texture_max", "sub_blockers_min",
           "sub_blockers_mean", "sub_blockers_max", "ffts", "atlas", "texels_per_m"]


def _run(scene, quality: str, convolution: bool, ref, mask, threads: int, bands=None) -> dict:
    from ..prepare import prepare
    from ..solve.solver import solve

    cfg = SolverConfig(quality=quality, no_convolution=not convolution, threads=threads)
    # A fresh hierarchy per run: a solve subdivides it, and a second solve on the same one
    # would start from the first one's elements (a different, order-dependent result).
    prepared = prepare(scene, threads=threads, sky_quality_factor=quality_factor(quality))
    try:
        t0 = time.perf_counter()
        sol = solve(prepared, cfg)
        t_solve = time.perf_counter() - t0
        return _measure(scene, sol, quality, convolution, ref, mask, threads, t_solve, bands)
    finally:
        prepared.close()


def baked_lightmap(sol, quality: str, mask=None, threads: int = 0):
    """The :class:`~texvis_bake.bake.lightmap.Lightmap` of ``sol`` as a bake makes it at the
    default lightmap options (automatic density for ``quality``, two-sided layout, final
    gather), in memory."""
    from ..bake.final_gather import gather_rays, prepare_gather
    from ..bake.lightmap import auto_density, bake_lightmap, receiving_triangles
    from ..bake.sides import lightmap_sides
    from ..config import LightmapOptions
    from ..pipeline import build_lightmap_atlas

    scene = sol.prepared.scene
    mask = receiving_triangles(scene) if mask is None else mask
    opts = LightmapOptions()
    density = auto_density(scene, mask, side=int(round(1024 * math.sqrt(quality_factor(quality)))))
    atlas = build_lightmap_atlas(opts, threads, scene, mask, density, None, lightmap_sides(sol, mask))
    gather = prepare_gather(sol, gather_rays(quality_factor(quality))) if opts.final_gather else None
    return bake_lightmap(sol, atlas, mask, gather=gather)


def _measure(scene, sol, quality, convolution, ref, mask, threads, t_solve, bands=None) -> dict:
    """The lightmap as a bake makes it (:func:`baked_lightmap`), read at the reference points."""
    t1 = time.perf_counter()
    lm = baked_lightmap(sol, quality, mask, threads)
    atlas = lm.atlas
    t_lm = time.perf_counter() - t1
    white = sol.params.display_white_w_m2
    err = error_figures(lightmap_radiosity(scene, lm, ref.tri, ref.bary), ref, white, bands)
    c = sol.counts()
    links = c["links"]
    tex = sol.textures.summary() if sol.textures is not None and len(sol.textures) else {}
    ts, sb = tex.get("texture_size") or {}, tex.get("sub_blockers") or {}
    return {"quality": quality, "q": quality_level(quality), "method": "convolution" if convolution else "plain HR",
            "seconds": t_solve + t_lm, "solve_s": t_solve, "lightmap_s": t_lm, **err,
            "elements": c["leaf_elements"], "links": links["total"],
            **{f"links_{k}": links.get(k, 0) for k in ("element_from_element", "element_from_cluster",
                                                       "cluster_from_element", "cluster_from_cluster",
                                                       "from_directional")},
            "convolution_links": int(tex.get("links", 0)),
            "texture_min": ts.get("min", ""), "texture_mean": ts.get("mean", ""), "texture_max": ts.get("max", ""),
            "sub_blockers_min": sb.get("min", ""), "sub_blockers_mean": sb.get("mean", ""),
            "sub_blockers_max": sb.get("max", ""), "ffts": int(tex.get("ffts", 0)),
            "atlas": f"{atlas.width}x{atlas.height}", "texels_per_m": atlas.texels_per_m, "display_white": white}


def reference_bands(scene, ref) -> np.ndarray:
    """(k,) int: band of each reference point's distance to the nearest concave edge."""
    world = np.einsum("ij,ijk->ik", ref.bary, scene.positions[scene.triangles[ref.tri]])
    dist = edge_distance(scene.triangle_vertices(), scene.triangle_normals(), world)
    return distance_bands(dist, scene.diagonal())


def plain_time_for(error: float, plain: list[dict], key: str = "penumbra") -> float | None:
    """Seconds plain HR needs for ``error``: log-log interpolation between the two plain runs
    that bracket it (None when no plain run is that accurate)."""
    runs = sorted(plain, key=lambda r: r["seconds"])
    if runs and runs[0][key] <= error:
        return runs[0]["seconds"]
    for a, b in zip(runs, runs[1:]):
        if a[key] > error >= b[key] and a[key] > 0 and b[key] > 0:
            s = math.log(error / a[key]) / math.log(b[key] / a[key])
            return math.exp(math.log(a["seconds"]) + s * math.log(b["seconds"] / a["seconds"]))
    return None


def run_sweep(scene_path: str | Path, qualities=DEFAULT_QUALITIES, *, methods=("convolution", "plain HR"),
              points: int = 4000, reference_samples: int = 1024, threads: int = 0, progress=print) -> dict:
    from ..bake.lightmap import receiving_triangles
    from ..io import read_scene
    from ..prepare import prepare
    from ..solve.solver import solve

    for q in qualities:
        quality_level(q)
    scene = read_scene(scene_path)
    prepared = prepare(scene, threads=threads)
    try:
        t0 = time.perf_counter()
        ref = reference_set(scene, prepared.rays, points=points, samples=reference_samples)
        progress(f"reference: {points} points x {reference_samples} paths "
                 f"({'cached' if ref.cached else f'{time.perf_counter() - t0:.1f} s'}), "
                 f"{int(ref.penumbra.sum())} in penumbra")
        mask = receiving_triangles(scene)
        bands = reference_bands(scene, ref)
        # Warm-up: compiled kernels, and the xatlas charts (cached by mesh content, as in a re-bake).
        from ..bake.atlas import build_atlas
        from ..bake.lightmap import auto_density, bake_lightmap

        warm = solve(prepared, SolverConfig(quality="draft"))
        bake_lightmap(warm, build_atlas(scene, auto_density(scene, mask, 256), 4096, 2, threads, mask), mask)
        rows = []
        for q in qualities:
            for method in methods:
                row = _run(scene, q, method == "convolution", ref, mask, threads, bands)
                rows.append(row)
                progress(f"{q:>8s} {method:12s} {row['seconds']:7.2f} s  mean rel. {row['mean_rel']:.4f}  "
                         f"edge band {row['band0_mean_rel']:.4f}  penumbra {row['penumbra']:.4f}  "
                         f"rel RMSE {row['rel_rmse']:.4f}")
    finally:
        prepared.close()
    plain = [r for r in rows if r["method"] == "plain HR"]
    for r in rows:
        if r["method"] == "convolution":
            need = plain_time_for(r["penumbra"], plain)
            r["plain_s_for_equal_penumbra"] = need
            r["ratio"] = need / r["seconds"] if need else None
            solve_runs = [dict(x, seconds=x["solve_s"]) for x in plain]
            need_solve = plain_time_for(r["penumbra"], solve_runs)
            r["plain_solve_s_for_equal_penumbra"] = need_solve
            r["solve_ratio"] = need_solve / r["solve_s"] if need_solve else None
    return {"scene": str(scene_path), "triangles": int(scene.n_triangles), "points": points,
            "band_points": [int((bands == i).sum()) for i in range(len(BAND_NAMES))],
            "reference_noise_rel": rows[0]["reference_noise_rel"] if rows else None,
            "penumbra_points": int(ref.penumbra.sum()), "reference_samples": reference_samples,
            "reference_noise": rows[0]["reference_noise"] if rows else None,
            "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores, Python {platform.python_version()}",
            "date": time.strftime("%Y-%m-%d"), "rows": rows}


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1000 else f"{v:,.0f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v) if v is not None else ""


def _pct(v, sign: bool = False) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{100 * v:+.1f} %" if sign else f"{100 * v:.1f} %"


def write_csv(result: dict, path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS + ["plain_s_for_equal_penumbra", "ratio", "plain_solve_s_for_equal_penumbra",
                                               "solve_ratio"], extrasaction="ignore")
        w.writeheader()
        for r in result["rows"]:
            w.writerow({k: ("" if r.get(k) is None else r.get(k, "")) for k in w.fieldnames})


def markdown(result: dict) -> str:
    head = ["quality", "method", "seconds", "solve s", "lightmap s", "penumbra err", "rel RMSE", "p95 err",
            "elements", "links", "conv links", "texture min/mean/max", "sub-blockers min/mean/max", "FFTs"]
    lines = [f"Sweep of `{result['scene']}` ({result['triangles']:,} triangles) on {result['machine']}, "
             f"{result['date']}. Reference: {result['points']} points x {result['reference_samples']} paths "
             f"(noise {result['reference_noise']:.4f} of display white per point), "
             f"{result['penumbra_points']} in penumbra. Errors relative to display white (p95, penumbra) or to "
             "the mean (RMSE), read through the lightmap.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in result["rows"]:
        conv = r["method"] == "convolution" and r["convolution_links"]
        tex = f"{r['texture_min']}/{_fmt(r['texture_mean'])}/{r['texture_max']}" if conv else "–"
        sub = f"{r['sub_blockers_min']}/{_fmt(r['sub_blockers_mean'])}/{r['sub_blockers_max']}" if conv else "–"
        cells = [r["quality"], r["method"], _fmt(r["seconds"]), _fmt(r["solve_s"]), _fmt(r["lightmap_s"]),
                 _fmt(r["penumbra"]), _fmt(r["rel_rmse"]), _fmt(r["p95"]), _fmt(r["elements"]), _fmt(r["links"]),
                 _fmt(r["convolution_links"]) if r["method"] == "convolution" else "–", tex, sub,
                 _fmt(r["ffts"]) if r["method"] == "convolution" else "–"]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    if "band_points" in result:
        pts = ", ".join(f"{n} {c:,}" for n, c in zip(BAND_NAMES, result["band_points"]))
        head = ["quality", "method", "seconds", "mean rel. err", "p95 rel. err", "bias",
                *[f"{n} of diagonal" for n in BAND_NAMES]]
        lines += ["", "Relative error |B - B_ref| / max(B_ref, 1 % of display white), read through the lightmap; "
                  "by band of distance to the nearest concave edge or contact as a share of the scene diagonal, "
                  f"mean relative error (bias) per band. Points per band: {pts}; the reference's own noise "
                  f"{result['reference_noise_rel']:.4f} (mean relative standard error).", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in result["rows"]:
            cells = [r["quality"], r["method"], _fmt(r["seconds"]), _pct(r["mean_rel"]), _pct(r["p95_rel"]),
                     _pct(r["bias"], sign=True)]
            cells += [f"{_pct(r[f'band{i}_mean_rel'])} ({_pct(r[f'band{i}_bias'], sign=True)})"
                      for i in range(len(BAND_NAMES))]
            lines.append("| " + " | ".join(cells) + " |")
    ratios = []
    has_plain = any(r["method"] == "plain HR" for r in result["rows"])
    for r in result["rows"]:
        if not has_plain or r["method"] != "convolution" or "ratio" not in r or not r["penumbra"] >= 0:
            continue
        if r.get("ratio"):
            text = (f"- {r['quality']}: bake {r['plain_s_for_equal_penumbra']:.2f} s against {r['seconds']:.2f} s: "
                    f"**{r['ratio']:.1f}x**")
            if r.get("solve_ratio"):
                text += (f"; solve {r['plain_solve_s_for_equal_penumbra']:.2f} s against {r['solve_s']:.2f} s: "
                         f"**{r['solve_ratio']:.1f}x**")
            ratios.append(text)
        else:
            ratios.append(f"- {r['quality']}: no plain run of the sweep reached penumbra error {r['penumbra']:.4f}")
    if ratios:
        lines += ["", "Time plain HR needs for each convolution run's penumbra error (log-log interpolation along "
                  "the plain curve), whole bake (solve + lightmap) and solve alone:", "", *ratios]
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for ax, key, label in ((axes[0], "penumbra", "penumbra error (of display white)"),
                           (axes[1], "rel_rmse", "relative RMSE")):
        for method, style in (("convolution", "o-"), ("plain HR", "s--")):
            runs = [r for r in result["rows"] if r["method"] == method and r[key] > 0]
            if not runs:
                continue
            ax.loglog([r["seconds"] for r in runs], [r[key] for r in runs], style, label=method)
            for r in runs:
                ax.annotate(r["quality"], (r["seconds"], r[key]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel("time (s): solve + lightmap")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        else:                        # no penumbra points (a scene without shadows)
            ax.text(0.5, 0.5, "no points", ha="center", va="center", transform=ax.transAxes)
    fig.suptitle(f"{Path(result['scene']).name}: error against time", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_sweep(result: dict, out_dir: str | Path, overwrite: bool = False) -> list[Path]:
    """sweep.csv, sweep.md and sweep.png in ``out_dir`` (each written atomically)."""
    from ..outputs import atomic_path

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "sweep.csv", out / "sweep.md", out / "sweep.png"]
    for f in files:
        with atomic_path(f, overwrite) as tmp:
            if f.suffix == ".csv":
                write_csv(result, tmp)
            elif f.suffix == ".md":
                tmp.write_text(markdown(result))
            else:
                plot(result, tmp)
    return files
