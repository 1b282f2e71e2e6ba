"""An independent check: the scene rendered by Mitsuba 3 against the preview of the baked asset.

The input scene is converted for Mitsuba as the solver sees it — every material a ``diffuse`` BSDF
of its mean reflectance (``twosided`` where the surface is double-sided), every emitting
triangle an ``area`` emitter of radiance M / pi, an alpha cut-out a ``mask`` BSDF of its
``present`` map (nearest texel, as the bake reads it), directional lights as ``directional`` emitters
of their irradiance, a DomeLight as a ``constant`` or ``envmap`` emitter — and rendered with
the ``path`` integrator from the same camera as the preview. Mitsuba's radiance L is compared
in display units, pi L / display white, with the preview's linear values (``albedo x lightmap +
emission``); both images are averaged over ``block`` x ``block`` pixels first so Mitsuba's
sampling noise does not dominate. Written: the two images, their difference and the figures.

Both images obey one visibility rule: single-sided surfaces are culled from behind for the camera
(a camera outside a room sees in through its walls, as in the preview); for light they stay
opaque, as for the solver. Mitsuba gets this from a small integrator that moves each camera ray
past the backs of single-sided surfaces before the ``path`` integrator takes it.

Mitsuba is optional (``pip install texvis-bake[mitsuba]``). ``llvm_ad_rgb`` is used when an LLVM
library is found (``DRJIT_LIBLLVM_PATH``, or Debian's ``libllvm19`` at its usual path), else
``scalar_rgb``.
"""
from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from ..errors import EvaluationError

# Debian / Ubuntu paths of LLVM 19 (package libllvm19); drjit's LLVM backend needs a recent one.
_LLVM_PATHS = ("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1", "/usr/lib/aarch64-linux-gnu/libLLVM.so.19.1",
               "/usr/lib/llvm-19/lib/libLLVM.so.19.1", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
# Most single-sided backs one camera ray is moved past (walls in front of walls).
_MAX_CULLED = 8
# Blocks darker than this fraction of display white in the reference are not compared.
LIT_FRACTION = 0.02
PREVIEW_SUPERSAMPLE = 4     # samples per pixel side of the preview (Mitsuba's film: a box filter)


def available() -> str | None:
    """None when Mitsuba can be used, else why not."""
    try:
        import mitsuba  # noqa: F401
    except ImportError as exc:
        return f"mitsuba is not installed ({exc})"
    return None


def _mitsuba():
    if not os.environ.get("DRJIT_LIBLLVM_PATH"):
        found = next((p for p in _LLVM_PATHS if os.path.exists(p)), None)
        if found:
            os.environ["DRJIT_LIBLLVM_PATH"] = found
    import mitsuba as mi

    if mi.variant() is None:
        try:
            mi.set_variant("llvm_ad_rgb" if os.environ.get("DRJIT_LIBLLVM_PATH") else "scalar_rgb")
        except Exception:
            mi.set_variant("scalar_rgb")
    return mi


def _culling_integrator(mi, inner):
    """A ``SamplingIntegrator`` that moves each camera ray past the backs of single-sided
    surfaces (BSDFs without a back side) and hands it to ``inner``."""
    import drjit as dr

    scalar = mi.variant().startswith("scalar")

    class CullBacks(mi.SamplingIntegrator):
        def __init__(self):
            super().__init__(mi.Properties())

        def sample(self, scene, sampler, ray, medium=None, active=True):
            ray = mi.Ray3f(ray)
            for _ in range(_MAX_CULLED):
                si = scene.ray_intersect(ray, active)
                if scalar:
                    if not si.is_valid() or dr.dot(si.n, ray.d) <= 0 or \
                            mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.BackSide):
                        break
                    ray.o = si.spawn_ray(ray.d).o
                    continue
                back = active & si.is_valid() & (dr.dot(si.n, ray.d) > 0)
                back &= ~mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.BackSide)
                ray.o = dr.select(back, si.spawn_ray(ray.d).o, ray.o)
            # A camera ray that meets no surface sees the background black, as in the preview
            # (not the sky: the bake has no texels there to compare).
            hit = scene.ray_intersect(ray, active).is_valid()
            spec, valid, aovs = inner.sample(scene, sampler, ray, medium, active)
            if scalar:
                return (spec if hit else mi.Spectrum(0.0)), valid, aovs
            return dr.select(hit, spec, mi.Spectrum(0.0)), valid, aovs

        def aov_names(self):
            return []

        def to_string(self):
            return "CullBacks[inner=path]"

    return CullBacks()


def mitsuba_scene(scene, view, size: tuple[int, int], spp: int, max_depth: int = 64, cull_backs: bool = True):
    """A Mitsuba scene of ``scene`` (Y up, like the preview) seen by ``view``; ``cull_backs``:
    camera rays pass the backs of single-sided surfaces (the preview's rule)."""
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
        cut = scene.material_cutout[m] if scene.material_cutout else None
        if cut is not None:
            # Corners unshared so each carries its texture coordinates (Mitsuba's v runs down).
            used, inv = tris.reshape(-1), np.arange(3 * len(tris))
            uv = (np.full((len(tris), 3, 2), 0.5) if scene.corner_uv0 is None
                  else np.nan_to_num(scene.corner_uv0[sel], nan=0.5)).reshape(-1, 2)
        else:
            used, inv = np.unique(tris, return_inverse=True)
        props = mi.Properties()
        bsdf = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [float(x) for x in rho[m]]}}
        bsdf = {"type": "twosided", "bsdf": bsdf} if double else bsdf
        if cut is not None:
            bsdf = {"type": "mask", "bsdf": bsdf, "opacity": {
                "type": "bitmap", "raw": True, "filter_type": "nearest", "wrap_mode": "repeat",
                "bitmap": mi.Bitmap(np.ascontiguousarray(cut.present, dtype=np.float32)[..., None])}}
        props["bsdf"] = mi.load_dict(bsdf)
        if np.any(exitance[m] > 0):
            props["emitter"] = mi.load_dict({"type": "area", "radiance": {
                "type": "rgb", "value": [float(x) for x in exitance[m] / math.pi]}})
        mesh = mi.Mesh(f"group{i}", len(used), len(tris), props, has_vertex_texcoords=cut is not None)
        params = mi.traverse(mesh)
        params["vertex_positions"] = pos_all[used].astype(np.float32).ravel().tolist()
        params["faces"] = inv.reshape(-1).astype(np.uint32).tolist()
        if cut is not None:
            params["vertex_texcoords"] = (uv * [1.0, -1.0] + [0.0, 1.0]).astype(np.float32).ravel().tolist()
        params.update()
        objs[f"group{i}"] = mesh
    dl = scene.directional
    for i in range(len(dl)):
        if dl.half_angle_rad[i] > 0:
            pass       # Mitsuba's directional emitter is a parallel source; the angle is not modelled
        objs[f"sun{i}"] = {"type": "directional", "direction": [float(x) for x in rot @ dl.direction[i]],
                           "irradiance": {"type": "rgb", "value": [float(x) for x in dl.irradiance_w_m2[i]]}}
    if len(scene.skies) > 1:
        raise EvaluationError(f"Mitsuba takes one environment emitter; {scene.source} has "
                              f"{len(scene.skies)} DomeLights")
    for sky in scene.skies:
        objs["sky"] = _environment(mi, sky, rot)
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
    # The path integrator's shadow rays stop at a mask BSDF's cut-away texels; volpath's shadow
    # rays pass through null-scattering surfaces, so cut-outs get light by next-event estimation.
    cutouts = any(c is not None for c in (scene.material_cutout or []))
    path = {"type": "volpath" if cutouts else "path", "max_depth": max_depth, "rr_depth": 8}
    integrator = _culling_integrator(mi, mi.load_dict(path)) if cull_backs else path
    return mi.load_dict({"type": "scene", "integrator": integrator, "sensor": sensor, **objs})


def _environment(mi, sky, rot: np.ndarray) -> dict:
    """A DomeLight as Mitsuba's ``constant`` emitter (a 1 x 1 map) or ``envmap`` turned by the
    dome's rotation, holding the map as :func:`mitsuba_envmap` lays it out."""
    rad = sky.radiance_w_m2_sr
    if rad.shape[:2] == (1, 1):
        return {"type": "constant", "radiance": {"type": "rgb", "value": [float(x) for x in rad[0, 0]]}}
    to_world = np.eye(4)
    to_world[:3, :3] = rot @ sky.world_from_sky
    return {"type": "envmap", "bitmap": mi.Bitmap(mitsuba_envmap(rad)),
            "to_world": mi.ScalarTransform4f(to_world.tolist())}


def mitsuba_envmap(rad: np.ndarray) -> np.ndarray:
    """(H,W,3) float32: the lat-long map ``rad`` (h,w,3) laid out so that Mitsuba's ``envmap``
    reads it as UsdLux specifies (:class:`~texvis_bake.scene.Sky`). Mitsuba puts its rows at the
    polar angles i pi / (H-1), as OpenEXR does, but its columns at the cell centres (j + 1/2) / W
    of a periodic map, where OpenEXR has the first and last columns on one meridian; the map is
    read (bilinearly, as both do) at Mitsuba's positions on a grid k x finer, so that Mitsuba's
    own interpolation between them follows the specified reading."""
    from ..scene import read_latlong

    h, w = rad.shape[:2]
    k = max(1, min(4, 4096 // w))
    rows, cols = k * (h - 1) + 1, k * w
    return np.ascontiguousarray(read_latlong(rad, np.arange(rows) / (rows - 1), (np.arange(cols) + 0.5) / cols),
                                dtype=np.float32)


def _blocks(img: np.ndarray, b: int) -> np.ndarray:
    h, w = img.shape[0] // b * b, img.shape[1] // b * b
    return img[:h, :w].reshape(h // b, b, w // b, b, -1).mean(axis=(1, 3))


def compare(scene_path: str | Path, baked_path: str | Path, out_dir: str | Path, *, camera: str | None = None,
            size: tuple[int, int] = (128, 128), spp: int = 1024, block: int = 4, seed: int = 1) -> dict:
    """Render ``scene_path`` with Mitsuba and ``baked_path`` with the preview; write
    ``mitsuba.png``, ``preview.png``, ``difference.png`` (|a - r| / r, 0..20 % as black..white)
    and ``side_by_side.png`` (preview | Mitsuba | difference) into ``out_dir`` and return the
    figures over the blocks the reference shows lit (> 2 % of display white):
    ``mean_relative_error`` (mean |a - r| / r), ``median_relative_error``,
    ``relative_mean_abs_error`` (sum |a - r| / sum r), ``bias`` (sum a / sum r - 1),
    ``ratio_p10`` / ``ratio_p90`` (percentiles of a / r) and ``outside_half_double`` (share of
    blocks with a / r outside 0.5..2). Raises :class:`EvaluationError` when Mitsuba's image has
    no lit block (a camera that sees nothing lit gives no figure, never a NaN)."""
    from ..io import read_scene
    from ..io.images import write_png
    from ..preview.camera import choose_view
    from ..preview.load import load_preview
    from ..preview.render import render

    mi = _mitsuba()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    asset = load_preview(baked_path)
    view = choose_view(asset, camera)
    # Mitsuba integrates each pixel over its box: so does the preview, with 4 x 4 samples.
    ours = render(asset, view, size, supersample=PREVIEW_SUPERSAMPLE)
    scene = read_scene(scene_path)
    white = asset.display_white_w_m2
    t0 = time.perf_counter()
    radiance = np.array(mi.render(mitsuba_scene(scene, view, size, spp), seed=seed), dtype=np.float64)[..., :3]
    seconds = time.perf_counter() - t0
    theirs = radiance * math.pi / white
    figures = compare_images(ours, theirs, block)
    write_png(out / "mitsuba.png", theirs, 1.0, overwrite=True, attrs={})
    write_png(out / "preview.png", ours, 1.0, overwrite=True, attrs={})
    diff = np.repeat(np.clip(figures.pop("relative_error_blocks") / 0.2, 0, 1)[..., None], 3, axis=2)
    write_png(out / "difference.png", diff, 1.0, overwrite=True, attrs={})
    big = np.kron(diff, np.ones((block, block, 1)))
    pad = np.zeros((ours.shape[0], ours.shape[1], 3))
    pad[:big.shape[0], :big.shape[1]] = big
    write_png(out / "side_by_side.png", np.concatenate([ours, theirs, pad], axis=1), 1.0, overwrite=True, attrs={})
    if figures["lit_blocks"] == 0:
        raise EvaluationError(f"Mitsuba's image of {scene_path} from camera {view.name} has no block brighter "
                              f"than {LIT_FRACTION:.0%} of display white (mean {float(theirs.mean()):.3g}): "
                              "the camera sees nothing lit; images in " + str(out))
    return {**figures, "size": list(size), "block": block, "spp": spp,
            "mitsuba_seconds": seconds, "variant": mi.variant(), "camera": view.name,
            "files": [str(out / n) for n in ("mitsuba.png", "preview.png", "difference.png", "side_by_side.png")]}


def compare_images(ours: np.ndarray, theirs: np.ndarray, block: int) -> dict:
    """Figures of ``ours`` against the reference ``theirs`` ((h,w,3), display units) over
    ``block`` x ``block`` means of luminance, on the blocks the reference shows lit; also
    ``relative_error_blocks`` (the per-block |a - r| / r image, 0 where unlit)."""
    from ..solve.exposure import luminance

    a, r = luminance(_blocks(ours, block)), luminance(_blocks(theirs, block))
    lit = r > LIT_FRACTION
    err = np.zeros_like(r)
    err[lit] = np.abs(a - r)[lit] / r[lit]
    fig = {"lit_blocks": int(lit.sum()), "blocks": int(r.size), "relative_error_blocks": err}
    if not np.any(lit):
        return fig | {k: None for k in ("mean_relative_error", "median_relative_error", "relative_mean_abs_error",
                                        "bias", "ratio_p10", "ratio_p90", "outside_half_double")}
    ratio = a[lit] / r[lit]
    return fig | {"mean_relative_error": float(err[lit].mean()), "median_relative_error": float(np.median(err[lit])),
                  "relative_mean_abs_error": float(np.abs(a - r)[lit].sum() / r[lit].sum()),
                  "bias": float(a[lit].sum() / r[lit].sum() - 1.0),
                  "ratio_p10": float(np.percentile(ratio, 10)), "ratio_p90": float(np.percentile(ratio, 90)),
                  "outside_half_double": float(np.mean((ratio < 0.5) | (ratio > 2.0)))}
