"""Benchmark on real scenes: ``texvis-bake bench scenes [SCENE ...] [--quality Q] [--scaling]``.

Each scene is baked in a fresh process (``python -m texvis_bake.bench.scenes --child ...``) with
an empty cache folder, as a pipeline would run it on a new machine (compiled kernels excepted:
they are cached beside the package), and the table gives its wall time, the time per stage, the peak memory,
links by kind, rays, iterations per pass and the residual, then the error of the preview against
Mitsuba 3 from the file's camera (over 4 x 4 pixel blocks of a 128 x 128 image: mean relative
error, bias, share of blocks outside 0.5..2x; the preview, Mitsuba's image and the difference are
written side by side to ``OUT/NAME/mitsuba/side_by_side.png``).

``--scaling`` bakes each scene also decimated (fast-simplification, every non-light mesh by the
same ratio) to 25k / 50k / 100k / 200k triangles and fits the growth exponent of the total time
against the triangle count (log-log least squares).

Without scene arguments it bakes the shared interiors ``../shared/scenes/bathroom_usd`` and
``white_room_usd`` (relative to the repository) when they are there. ``--daylight`` adds the
daylight interiors (:func:`daylight_scenes`: two generated rooms with PortalLights, the classroom
and the white room under a sky), written into ``OUT/daylight_scenes``.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SCENES = [ROOT.parent / "shared" / "scenes" / "bathroom_usd" / "scene.usdc",
                  ROOT.parent / "shared" / "scenes" / "white_room_usd" / "scene.usdc"]
SCALING_SIZES = (25_000, 50_000, 100_000, 200_000)


def decimate(scene, target_triangles: int):
    """The scene with every non-light mesh (per object and material) simplified by one ratio so
    that about ``target_triangles`` remain; texture coordinates are dropped."""
    import fast_simplification

    t = scene.n_triangles
    light_tri = scene.object_is_light[scene.tri_object]
    movable = int((~light_tri).sum())
    if target_triangles >= t or movable == 0:
        return scene
    reduction = min(max(1.0 - (target_triangles - int(light_tri.sum())) / movable, 0.0), 0.99)
    pos_parts, tri_parts, obj, mat, dbl = [], [], [], [], []
    n_pos = 0
    key = np.column_stack([scene.tri_object, scene.tri_material, scene.tri_double_sided])
    groups, inverse = np.unique(key, axis=0, return_inverse=True)
    for g, (o, m, d) in enumerate(groups):
        sel = np.nonzero(inverse.reshape(-1) == g)[0]
        tris = scene.triangles[sel]
        used, local = np.unique(tris, return_inverse=True)
        pts = scene.positions[used]
        faces = local.reshape(-1, 3)
        if not scene.object_is_light[o] and len(faces) >= 16:
            p2, f2 = fast_simplification.simplify(pts.astype(np.float64), faces.astype(np.int64), reduction)
            if len(f2):
                pts, faces = np.asarray(p2, dtype=np.float64), np.asarray(f2, dtype=np.int64)
        pos_parts.append(pts)
        tri_parts.append(faces + n_pos)
        n_pos += len(pts)
        k = len(faces)
        obj.append(np.full(k, o, np.int32))
        mat.append(np.full(k, m, np.int32))
        dbl.append(np.full(k, bool(d)))
    tri = np.concatenate(tri_parts)
    return replace(scene, positions=np.concatenate(pos_parts), triangles=tri, tri_object=np.concatenate(obj),
                   tri_material=np.concatenate(mat), tri_double_sided=np.concatenate(dbl),
                   tri_source_face=np.arange(len(tri), dtype=np.int64), corner_uv0=None, corner_uv1=None)


def _child(scene_path: str, out: str, quality: str, target: int, indirect: str = "rays",
           final_gather: bool = True) -> int:
    """One bake in this (fresh) process; the report goes beside ``out``."""
    from ..config import BakeJob, LightmapOptions, SolverConfig
    from ..io import read_scene
    from ..pipeline import run_bake

    t0 = time.perf_counter()
    scene = read_scene(scene_path)
    load_s = time.perf_counter() - t0
    if target > 0:
        scene = decimate(scene, target)
    job = BakeJob(scene=scene_path, output=out, report=str(Path(out).with_suffix(".json")), overwrite=True,
                  solver=SolverConfig(quality=quality, indirect=indirect),
                  atlas=LightmapOptions(final_gather=final_gather))
    r = run_bake(job, scene=scene).report
    r["times_s"]["load"] = load_s           # the file's load, not the hand-over of the decimated copy
    r["bench_triangles"] = int(scene.n_triangles)
    Path(out).with_suffix(".json").write_text(json.dumps(r, indent=1))
    return 0


def bake_in_fresh_process(scene: Path, out_dir: Path, quality: str, target: int = 0, cold: bool = True,
                          indirect: str = "rays", final_gather: bool = True) -> dict:
    """Bake ``scene`` (decimated to ``target`` triangles when > 0) in a new Python process;
    returns its report plus ``wall_s`` and ``peak_rss_gib`` measured from outside. ``cold``: with
    an empty cache folder (no cached lightmap charts or cost calibration), as on a new machine."""
    import tempfile

    out_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    tmp = tempfile.TemporaryDirectory(prefix="texvis-bench-cache-") if cold else None
    if tmp is not None:
        env["XDG_CACHE_HOME"] = tmp.name
    out = out_dir / ("baked.usdc" if target == 0 else f"baked_{target}.usdc")
    cmd = [sys.executable, "-m", "texvis_bake.bench.scenes", "--child", str(scene), str(out), quality, str(target),
           indirect, "1" if final_gather else "0"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    log = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if tmp is not None:
        tmp.cleanup()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"bake of {scene} failed ({proc.returncode}):\n{log[-3000:]}")
    report = json.loads(out.with_suffix(".json").read_text())
    report["wall_s"] = wall
    report["peak_rss_gib"] = usage.ru_maxrss / 2 ** 20
    report["baked"] = str(out)
    return report


def _row(name: str, r: dict) -> dict:
    t = r["times_s"]
    links = r["hierarchy"]["links"]
    s = r["solve"]
    return {"scene": name, "triangles": r.get("bench_triangles", r["input"].get("triangles", 0)),
            "wall_s": r["wall_s"], "total_s": t.get("total", 0.0), "load_s": t.get("load", 0.0),
            "prepare_s": t.get("prepare", 0.0), "solve_s": t.get("solve", 0.0),
            "refine_s": s.get("seconds_refine", 0.0), "iterate_s": s.get("seconds_iterate", 0.0),
            "atlas_s": t.get("atlas", 0.0), "texels_s": t.get("texels", 0.0),
            "export_s": t.get("bake", 0.0) + t.get("export", 0.0) + t.get("lightmap_files", 0.0),
            "peak_gib": r["peak_rss_gib"], "links": links.get("total", 0),
            "links_by_kind": {k: v for k, v in links.items() if k != "total"},
            "bytes_per_link": r["memory"].get("bytes_per_link"),
            "rays": s.get("rays", 0), "iterations": s.get("iterations_per_pass", []),
            "residual": s.get("residual_relative_to_display_white", 0.0),
            "leaf_elements": r["hierarchy"].get("leaf_elements", 0),
            "covered_texels": r.get("lightmap", {}).get("covered_texels", 0),
            "gather": r.get("lightmap", {}).get("final_gather", {})}


def _mitsuba(scene: Path, r: dict, out_dir: Path, spp: int) -> dict:
    from ..evaluate.mitsuba import available, compare

    why = available()
    if why:
        return {"skipped": why}
    return compare(scene, r["baked"], out_dir / "mitsuba", spp=spp)


def growth_exponent(sizes, seconds) -> float:
    """Least-squares slope of log(seconds) against log(size)."""
    x, y = np.log(np.asarray(sizes, float)), np.log(np.maximum(np.asarray(seconds, float), 1e-9))
    return float(np.polyfit(x, y, 1)[0]) if len(x) >= 2 else float("nan")


def run(scenes: list[Path], out_dir: Path, quality: str = "medium", scaling: bool = False,
        mitsuba_spp: int = 1024, mitsuba: bool = True, indirect: tuple[str, ...] = ("rays",),
        final_gather: tuple[bool, ...] = (True,)) -> dict:
    """Bake each scene with each indirect method in ``indirect`` and each final-gather setting
    in ``final_gather`` (one fresh process each, side by side in this run), check each against
    Mitsuba, optionally the scaling series."""
    rows, checks, scaling_rows = [], {}, {}
    jobs = [(scene, method, fg) for scene in scenes for method in indirect for fg in final_gather]
    for scene, method, fg in jobs:
        name = scene.parent.name if scene.name.startswith("scene.") else scene.stem
        sdir = out_dir / name
        tags = ([method] if len(indirect) > 1 else []) + (["gather " + ("on" if fg else "off")]
                                                          if len(final_gather) > 1 else [])
        if tags:
            name = f"{name} [{', '.join(tags)}]"
            sdir = out_dir / (sdir.name + "_" + "_".join(t.replace(" ", "_") for t in tags))
        r = bake_in_fresh_process(scene, sdir, quality, indirect=method, final_gather=fg)
        rows.append(_row(name, r))
        print(_format_row(rows[-1]), flush=True)
        if mitsuba:
            checks[name] = _mitsuba(scene, r, sdir, mitsuba_spp)
            print(f"  mitsuba: {_format_check(checks[name])}", flush=True)
        if scaling:
            pts = []
            for size in SCALING_SIZES:
                if size >= rows[-1]["triangles"]:
                    continue
                rr = _row(name, bake_in_fresh_process(scene, sdir, quality, size, indirect=method, final_gather=fg))
                pts.append(rr)
                print("  " + _format_row(rr), flush=True)
            pts.append(rows[-1])
            scaling_rows[name] = {"rows": pts, "exponent_total": growth_exponent(
                [p["triangles"] for p in pts], [p["total_s"] for p in pts])}
            print(f"  growth exponent of the total time: {scaling_rows[name]['exponent_total']:.2f}", flush=True)
    result = {"quality": quality, "rows": rows, "mitsuba": checks, "scaling": scaling_rows}
    (out_dir / "bench_scenes.json").write_text(json.dumps(result, indent=1, default=str))
    return result


def _format_row(r: dict) -> str:
    kinds = ", ".join(f"{k} {v:,}" for k, v in r["links_by_kind"].items() if isinstance(v, int))
    return (f"{r['scene']}: {r['triangles']:,} tris, wall {r['wall_s']:.1f} s (bake {r['total_s']:.1f} s: load "
            f"{r['load_s']:.1f}, prepare {r['prepare_s']:.1f}, solve {r['solve_s']:.1f} [refine {r['refine_s']:.1f}, "
            f"iterate {r['iterate_s']:.1f}], atlas {r['atlas_s']:.1f}, texels {r['texels_s']:.1f}{_gather_text(r)}, files+export "
            f"{r['export_s']:.1f}), peak {r['peak_gib']:.2f} GiB, {r['leaf_elements']:,} leaves, {r['links']:,} links "
            f"({kinds}), {r['rays']:,} rays, iterations {r['iterations']}, residual {r['residual']:.1e}")


def _gather_text(r: dict) -> str:
    g = r.get("gather") or {}
    if not g.get("used"):
        return " [no final gather]"
    return f" [{r['covered_texels']:,} texels, final gather {g['seconds']:.1f} s, {g['shadow_rays']:,} shadow rays]"


def _format_check(c: dict) -> str:
    if "skipped" in c:
        return "skipped (" + c["skipped"] + ")"
    return (f"mean rel. error {100 * c['mean_relative_error']:.1f} %, bias {100 * c['bias']:+.1f} %, "
            f"blocks outside 0.5-2x {100 * c['outside_half_double']:.1f} %, ratio p10/p90 "
            f"{c['ratio_p10']:.2f}/{c['ratio_p90']:.2f} over {c['lit_blocks']} lit blocks "
            f"({c['spp']} spp, {c['mitsuba_seconds']:.0f} s); {c['files'][-1]}")


def print_table(result: dict) -> None:
    print(f"\nReal scenes at quality {result['quality']} (one fresh process each)\n")
    print("| scene | triangles | wall s | prepare | solve | atlas | peak GiB | links | iterations | "
          "Mitsuba mean rel. err | bias | outside 0.5-2x |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|")
    for r in result["rows"]:
        c = result["mitsuba"].get(r["scene"], {})
        m = ("–", "–", "–") if not c or "skipped" in c else (
            f"{100 * c['mean_relative_error']:.1f} %", f"{100 * c['bias']:+.1f} %", f"{100 * c['outside_half_double']:.1f} %")
        print(f"| {r['scene']} | {r['triangles']:,} | {r['wall_s']:.1f} | {r['prepare_s']:.1f} | {r['solve_s']:.1f} | "
              f"{r['atlas_s']:.1f} | {r['peak_gib']:.2f} | {r['links']:,} | {r['iterations']} | {m[0]} | {m[1]} | {m[2]} |")
    for name, s in result["scaling"].items():
        sizes = ", ".join(f"{p['triangles']:,}: {p['total_s']:.1f} s" for p in s["rows"])
        print(f"\n{name} scaling (total bake time): {sizes}; growth exponent {s['exponent_total']:.2f}")


def daylight_scenes(out_dir: Path) -> list[Path]:
    """The daylight interiors, written into ``out_dir``: the generated living room (cut-out plants
    before two windows under a textured sky) and blinds office (a low sun through venetian
    blinds) of :mod:`.daylight`, with their PortalLights, and, when the shared scenes are there,
    the classroom and the white room under a sky (:mod:`.classroom`, :mod:`.white_room_sky`)."""
    from .classroom import DEFAULT_SRC as CLASSROOM
    from .classroom import classroom_usd
    from .daylight import write_daylight_scenes
    from .white_room_sky import DEFAULT_SRC as WHITE_ROOM
    from .white_room_sky import white_room_sky_usd

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = write_daylight_scenes(out_dir)
    if (CLASSROOM / "scene.xml").is_file():
        paths.append(classroom_usd(CLASSROOM, out_dir / "classroom.usda"))
    if WHITE_ROOM.is_file():
        paths.append(white_room_sky_usd(WHITE_ROOM, out_dir / "white_room_sky.usda"))
    return paths


def main(scenes: list[str], out: str | None, quality: str, scaling: bool, spp: int, mitsuba: bool,
         indirect: str = "rays", final_gather: str = "on", daylight: bool = False) -> int:
    from ..errors import ConfigError

    out_dir = Path(out) if out else ROOT / "out" / "bench_scenes"
    if daylight:
        scenes = [*scenes, *(str(p) for p in daylight_scenes(out_dir / "daylight_scenes"))]
    paths = [Path(s) for s in scenes] if scenes else [p for p in DEFAULT_SCENES if p.is_file()]
    if not paths:
        raise ConfigError("bench scenes: no scene given and the shared interiors are not at "
                          f"{DEFAULT_SCENES[0].parent.parent}")
    for p in paths:
        if not p.is_file():
            raise ConfigError(f"bench scenes: {p}: file not found")
    out_dir.mkdir(parents=True, exist_ok=True)
    methods = tuple(m.strip() for m in indirect.split(",") if m.strip())
    for m in methods:
        if m not in ("links", "rays"):
            raise ConfigError(f"bench scenes: --indirect {m!r}: must be links, rays or links,rays")
    gathers = []
    for g in (x.strip() for x in final_gather.split(",") if x.strip()):
        if g not in ("on", "off"):
            raise ConfigError(f"bench scenes: --final-gather {g!r}: must be on, off or on,off")
        gathers.append(g == "on")
    print_table(run(paths, out_dir, quality, scaling, spp, mitsuba, methods or ("rays",), tuple(gathers) or (True,)))
    print(f"\nfiles in {out_dir}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 8 and sys.argv[1] == "--child":
        raise SystemExit(_child(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]), sys.argv[6],
                                sys.argv[7] == "1"))
    raise SystemExit("usage: texvis-bake bench scenes [SCENE ...]")
