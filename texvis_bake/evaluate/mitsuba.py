"""An independent check: the scene rendered by Mitsuba 3 against the preview of the baked asset.

The input scene is converted for Mitsuba as the solver sees it — every material a ``diffuse`` BSDF
of its mean reflectance (``twosided`` where the surface is double-sided), every emitting
triangle an ``area`` emitter of radiance M / pi, directional lights as ``directional`` emitters
of their irradiance — and rendered with the ``path`` integrator from the same camera as the
preview. Mitsuba's radiance L is compared in display units, pi L / display white, with the
preview's linear values (``albedo x lightmap + emission``); both images are averaged over
``block`` x ``block`` pixels first so Mitsuba's sampling noise does not dominate. Written: the
two images, their difference and the figures.

Mitsuba is optional (``pip install texvis-bake[mitsuba]``); ``scalar_rgb`` is used, or
``llvm_ad_rgb`` when ``DRJIT_LIBLLVM_PATH`` points at an LLVM (Debian:
``/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1`` from libllvm19).
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

def available() -> str | None:
    """None when Mitsuba can be used, else why not."""
    try:
        import mitsuba  # noqa: F401
    except ImportError as exc:
        return f"mitsuba is not installed ({exc})"
    return None


def _mitsuba():
    import mitsuba as mi

    variant = "llvm_ad_rgb" if os.environ.get("DRJIT_LIBLLVM_PATH") else "scalar_rgb"
    if mi.variant() is None:
        try:
            mi.set_variant(variant)
        except Exception:
            mi.set_variant("scalar_rgb")
    return mi


def mitsuba_scene(scene, view, size: tuple[int, int], spp: int, max_depth: int = 64):
    """A Mitsuba scene of ``scene`` (Y up, like the preview) seen by ``view``."""
    mi = _mitsuba()
    from ..scene import y_up_rotation

    rot = y_up_rotation(scene.up_axis)
    pos_all = scene.positions @ rot.T
    objs = {}
    rho, exitance = scene.material_reflectance, scene.material_exitance
    key = np.column_stack([scene.tri_material, scene.tri_double_sided])
    for i, (m, double) in enumerate(np.unique(key, axis=0)):
        sel = (scene.tri_material == m) & (scene.tri_double_sided == bool(double))
        tris = scene.triangles[sel]
        used, inv = np.unique(tris, return_inverse=True)
        props = mi.Properties()
        bsdf = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [float(x) for x in rho[m]]}}
        props["bsdf"] = mi.load_dict({"type": "twosided", "bsdf": bsdf} if double else bsdf)
        if np.any(exitance[m] > 0):
            props["emitter"] = mi.load_dict({"type": "area", "radiance": {
                "type": "rgb", "value": [float(x) for x in exitance[m] / math.pi]}})
        mesh = mi.Mesh(f"group{i}", len(used), len(tris), props)
        params = mi.traverse(mesh)
        params["vertex_positions"] = pos_all[used].astype(np.float32).ravel().tolist()
        params["faces"] = inv.reshape(-1).astype(np.uint32).tolist()
        params.update()
        objs[f"group{i}"] = mesh
    dl = scene.directional
    for i in range(len(dl)):
        if dl.half_angle_rad[i] > 0:
            pass       # Mitsuba's directional emitter is a parallel source; the angle is not modelled
        objs[f"sun{i}"] = {"type": "directional", "direction": [float(x) for x in rot @ dl.direction[i]],
                           "irradiance": {"type": "rgb", "value": [float(x) for x in dl.irradiance_w_m2[i]]}}
    m = view.world_from_camera
    eye, forward, up = m[:3, 3], -m[:3, 2], m[:3, 1]
    w, h = size
    sensor = {"type": "perspective", "fov": math.degrees(view.yfov_rad), "fov_axis": "y",
              "near_clip": float(view.near), "far_clip": float(view.far),
              "to_world": mi.ScalarTransform4f().look_at(origin=[float(x) for x in eye],
                                                         target=[float(x) for x in eye + forward],
                                                         up=[float(x) for x in up]),
              "film": {"type": "hdrfilm", "width": int(w), "height": int(h), "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": int(spp)}}
    return mi.load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": max_depth, "rr_depth": 8},
                         "sensor": sensor, **objs})


def _blocks(img: np.ndarray, b: int) -> np.ndarray:
    h, w = img.shape[0] // b * b, img.shape[1] // b * b
    return img[:h, :w].reshape(h // b, b, w // b, b, -1).mean(axis=(1, 3))


def compare(scene_path: str | Path, baked_path: str | Path, out_dir: str | Path, *, camera: str | None = None,
            size: tuple[int, int] = (128, 128), spp: int = 1024, block: int = 4, seed: int = 1) -> dict:
    """Render ``scene_path`` with Mitsuba and ``baked_path`` with the preview; write
    ``mitsuba.png``, ``preview.png``, ``difference.png`` (|a - r| / r, 0..20 % as black..white)
    into ``out_dir`` and return the figures: ``mean_relative_error`` (mean over lit blocks of
    |preview - mitsuba| / mitsuba), ``relative_mean_abs_error`` (sum |a - r| / sum r)."""
    from ..io import read_scene
    from ..io.images import write_png
    from ..preview.camera import choose_view
    from ..preview.load import load_preview
    from ..preview.render import render
    from ..solve.exposure import luminance

    mi = _mitsuba()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    asset = load_preview(baked_path)
    view = choose_view(asset, camera)
    ours = render(asset, view, size)
    scene = read_scene(scene_path)
    white = asset.display_white_w_m2
    import time

    t0 = time.perf_counter()
    radiance = np.array(mi.render(mitsuba_scene(scene, view, size, spp), seed=seed), dtype=np.float64)[..., :3]
    seconds = time.perf_counter() - t0
    theirs = radiance * math.pi / white
    a, r = luminance(_blocks(ours, block)), luminance(_blocks(theirs, block))
    lit = r > 0.02                    # blocks brighter than 2 % of display white
    rel = np.abs(a - r)[lit] / r[lit]
    write_png(out / "mitsuba.png", theirs, 1.0, overwrite=True, attrs={})
    write_png(out / "preview.png", ours, 1.0, overwrite=True, attrs={})
    diff = np.zeros_like(r)
    diff[lit] = np.abs(a - r)[lit] / r[lit]
    write_png(out / "difference.png", np.repeat(np.clip(diff / 0.2, 0, 1)[..., None], 3, axis=2), 1.0,
              overwrite=True, attrs={})
    return {"mean_relative_error": float(rel.mean()), "median_relative_error": float(np.median(rel)),
            "relative_mean_abs_error": float(np.abs(a - r)[lit].sum() / r[lit].sum()),
            "lit_blocks": int(lit.sum()), "size": list(size), "block": block, "spp": spp,
            "mitsuba_seconds": seconds, "variant": mi.variant(), "camera": view.name,
            "files": [str(out / n) for n in ("mitsuba.png", "preview.png", "difference.png")]}
