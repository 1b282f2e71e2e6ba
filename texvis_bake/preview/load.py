"""Read a lightmapped output (USD or glTF, as texvis-bake writes them) for the preview.

Geometry, texture coordinates, materials and cameras come through the package's own readers
(:func:`texvis_bake.io.read_scene`); the lightmap and display white come from the asset's
metadata: USD ``texvis:lightmap`` on the ``*_lightmapped`` materials (the EXR, W/m^2) and
``customLayerData["texvis:displayWhite_W_m2"]``; glTF ``MOZ_lightmap`` (8-bit sRGB PNG x
``intensity`` in display units) or ``KHR_materials_unlit`` base colour textures, and
``asset.extras["texvis:displayWhite_W_m2"]``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import LoadOptions
from ..errors import ReadError
from ..io import read_scene
from ..io.images import read_image_bytes
from ..io.textures import srgb_to_linear
from ..scene import y_up_rotation

@dataclass
class PreviewScene:
    """``positions`` (c,3) float32 triangle corners (c = 3 x triangles), meters, Y up;
    ``uv0``/``uv1`` (c,2) float32 image coordinates (v down) of the albedo texture and the
    lightmap; ``tri_material`` (t,) int32; per material ``albedo_factor`` (m,3), ``albedo_texture``
    list of (h,w,3) float32 linear images or None, ``emission`` (m,3) display units, ``unlit``
    (m,) bool (the lightmap holds the final colour); ``lightmap`` (h,w,3) float32 display units
    (irradiance / display white, or the colour itself where unlit); ``tri_double_sided`` (t,)
    bool (single-sided triangles are culled from behind, as renderers do);
    ``display_white_w_m2`` the bake's display white (W/m^2 shown as 1.0); ``cutout`` per material
    the alpha cut-out's ``present`` map (h,w) bool or None."""

    positions: np.ndarray
    uv0: np.ndarray
    uv1: np.ndarray
    tri_material: np.ndarray
    albedo_factor: np.ndarray
    albedo_texture: list
    emission: np.ndarray
    unlit: np.ndarray
    lightmap: np.ndarray
    display_white_w_m2: float = 1.0
    tri_double_sided: np.ndarray | None = None
    cameras: list = field(default_factory=list)
    cutout: list = field(default_factory=list)


def _decode(data: bytes, name: str, colorspace: str) -> np.ndarray:
    img = read_image_bytes(data, name)
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    img = img[..., :3]
    is_8bit = not name.lower().endswith((".exr", ".hdr"))
    if colorspace == "sRGB" or (colorspace == "auto" and is_8bit):
        img = srgb_to_linear(img).astype(np.float32)
    return np.ascontiguousarray(img, dtype=np.float32)


def _usd_lightmap(path: Path):
    """(lightmap W/m^2 (h,w,3), display white) of a texvis-bake USD output."""
    from pxr import Ar, Usd, UsdShade

    stage = Usd.Stage.Open(str(path))
    white = (stage.GetRootLayer().customLayerData or {}).get("texvis:displayWhite_W_m2")
    for prim in stage.Traverse():
        if not prim.IsA(UsdShade.Material):
            continue
        attr = prim.GetAttribute("texvis:lightmap")
        asset = attr.Get() if attr else None
        if asset is None or not asset.path:
            continue
        resolved = asset.resolvedPath
        if not resolved:
            raise ReadError(path, f"lightmap not found: {asset.path}", str(prim.GetPath()))
        data = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
        if data is None:
            raise ReadError(path, f"cannot open the lightmap {asset.path}", str(prim.GetPath()))
        raw = bytes(memoryview(data.GetBuffer())[:data.GetSize()])
        img = _decode(raw, asset.path, "raw")
        return img, float(white or 1.0)
    raise ReadError(path, "no texvis lightmap in this USD file (bake it with texvis-bake first)")


def _gltf_lightmap(path: Path, n_materials: int):
    """(lightmap display units, unlit flags (m,), display white) of a texvis-bake glTF output."""
    from ..io.gltf import gltf_document

    g, image_bytes = gltf_document(path)
    extras = g.asset.extras if isinstance(g.asset.extras, dict) else {}
    white = float(extras.get("texvis:displayWhite_W_m2", 1.0))
    unlit = np.zeros(n_materials, bool)
    chosen = None
    for i, m in enumerate(g.materials[:n_materials]):
        ext = m.extensions or {}
        if "KHR_materials_unlit" in ext and m.pbrMetallicRoughness and m.pbrMetallicRoughness.baseColorTexture:
            unlit[i] = True
            chosen = chosen or (m.pbrMetallicRoughness.baseColorTexture.index, 1.0)
        elif "MOZ_lightmap" in ext:
            chosen = chosen or (int(ext["MOZ_lightmap"]["index"]), float(ext["MOZ_lightmap"].get("intensity", 1.0)))
    if chosen is None:
        raise ReadError(path, "no MOZ_lightmap or unlit baked texture in this glTF (bake it with texvis-bake first)")
    data, name = image_bytes(chosen[0])
    return _decode(data, name, "sRGB") * np.float32(chosen[1]), unlit, white


def load_preview(path: str | Path) -> PreviewScene:
    path = Path(path)
    # As drawn: a lightmap's two-sided sheets are reversed pairs of single-sided triangles.
    scene = read_scene(path, LoadOptions(coincident="keep"))
    m = len(scene.material_names)
    if path.suffix.lower() in (".gltf", ".glb"):
        lightmap, unlit, white = _gltf_lightmap(path, m)
    else:
        lm_w_m2, white = _usd_lightmap(path)
        lightmap, unlit = lm_w_m2 / np.float32(white), np.zeros(m, bool)
    rot = y_up_rotation(scene.up_axis)
    corners = scene.positions[scene.triangles].reshape(-1, 3) @ rot.T
    flip = lambda uv: (np.nan_to_num(uv) * [1.0, -1.0] + [0.0, 1.0]).reshape(-1, 2).astype(np.float32)  # noqa: E731
    t = scene.n_triangles
    uv0 = flip(scene.corner_uv0) if scene.corner_uv0 is not None else np.zeros((3 * t, 2), np.float32)
    if scene.corner_uv1 is None:
        raise ReadError(path, "no lightmap UV set (primvars:st1 / TEXCOORD_1)")
    textures = [None if tex is None else _decode(tex.data, tex.name, tex.colorspace)
                for tex in scene.material_albedo_texture]
    cams = []
    for c in scene.cameras:
        mm = c.world_from_camera.copy()
        mm[:3, :] = rot @ mm[:3, :]
        cams.append(type(c)(c.name, mm, c.yfov_rad, c.aspect, c.near_m, c.far_m))
    return PreviewScene(corners.astype(np.float32), uv0, flip(scene.corner_uv1), scene.tri_material.copy(),
                        scene.material_albedo_factor.astype(np.float32), textures,
                        (scene.material_exitance / white).astype(np.float32), unlit, lightmap,
                        float(white), scene.tri_double_sided.copy(), cams,
                        [None if c is None else c.present for c in scene.material_cutout])
