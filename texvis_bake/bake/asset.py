"""Bake stage (lightmap form): the plain data every lightmapped writer exports.

The output geometry is the input's triangles (not the solver's elements: the lightmap carries the
detail), one mesh per scene object, with vertices split where either UV set has a seam so each
vertex has one position, one normal, one ``uv0`` (the input's texture coordinates) and one
``uv1`` (the lightmap). An object whose double-sided triangles have a different light on each
side (:mod:`.sides`) is written single-sided, each such triangle twice (its back as a reversed
copy reading the back's texels). Materials keep the input's diffuse colour (constant or texture x factor)
and emission; the lightmap images are the irradiance the renderer multiplies by the albedo and,
for viewers without lightmap support, the radiosity itself (light baked into the colour).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .lightmap import Lightmap, black_texels, dilate
from .sides import SIDES_SHARED


@dataclass
class AssetMesh:
    """One object. ``positions`` (k,3) float64 m, world, the file's axes; ``normals`` (k,3)
    unit; ``uv0`` (k,2) input texture coordinates (``st``: origin bottom-left) or None;
    ``uv1`` (k,2) lightmap coordinates in [0,1] (``st`` convention too); ``triangles`` (f,3)
    int64 counter-clockwise from the front; ``tri_material`` (f,) int32 into the asset's
    materials; ``double_sided``."""

    name: str
    positions: np.ndarray
    normals: np.ndarray
    uv0: np.ndarray | None
    uv1: np.ndarray
    triangles: np.ndarray
    tri_material: np.ndarray
    double_sided: bool


@dataclass
class LightmappedAsset:
    """Everything a writer needs. Per material ``m``: ``albedo[m]`` (3,) mean diffuse
    reflectance, ``albedo_factor[m]`` x ``albedo_texture[m]`` the textured colour (texture
    None: the factor is the albedo), ``exitance_w_m2[m]`` emission. ``irradiance_w_m2`` (h,w,3)
    float32 the lightmap (row 0 at the top); ``radiosity_w_m2`` (h,w,3) float32 the radiosity
    with the mean albedo (unlit viewers; None unless asked for). ``display_white_w_m2`` maps W/m^2 to display
    values (1.0 = white); ``png_scale_w_m2`` is the irradiance stored as 1.0 in 8-bit images.
    ``cutout[m]``: the material's alpha cut-out (:class:`~texvis_bake.scene.Cutout`) or None."""

    source: str
    meshes: list[AssetMesh]
    material_names: list[str]
    albedo: np.ndarray
    albedo_factor: np.ndarray
    albedo_texture: list
    exitance_w_m2: np.ndarray
    irradiance_w_m2: np.ndarray
    radiosity_w_m2: np.ndarray | None
    display_white_w_m2: float
    png_scale_w_m2: float
    up_axis: str = "Y"
    meters_per_unit: float = 1.0
    cameras: list = field(default_factory=list)
    cutout: list = field(default_factory=list)


def _split_vertices(tri_vertex: np.ndarray, uv0: np.ndarray | None, uv1: np.ndarray, side: np.ndarray):
    """Unique (vertex, side, uv0, uv1) per triangle corner -> (first corner of each new vertex
    (k,), new index of every corner (f*3,)). ``side`` (f,) int: a back copy's vertices are its
    own (their normals point the other way)."""
    cols = [tri_vertex.reshape(-1, 1).astype(np.int64), np.repeat(side.astype(np.int64), 3)[:, None],
            np.ascontiguousarray(uv1.reshape(-1, 2), dtype=np.float64).view(np.int64)]
    if uv0 is not None:
        cols.append(np.ascontiguousarray(np.nan_to_num(uv0.reshape(-1, 2)), dtype=np.float64).view(np.int64))
    key = np.hstack(cols)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return first, inv.reshape(-1)


def _vertex_normals(pos: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (k,3) over the triangles that share a (split) vertex."""
    v = pos[tris]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n = np.zeros_like(pos)
    for c in range(3):
        np.add.at(n, tris[:, c], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(ln > 0, n / np.maximum(ln, 1e-300), np.array([0.0, 0.0, 1.0]))


def radiosity_image(scene, lm: Lightmap) -> np.ndarray:
    """(h,w,3) float32 radiosity B = mean albedo x irradiance + emission per covered texel,
    padding filled like the lightmap."""
    img = np.zeros_like(lm.irradiance_w_m2)
    cov = lm.covered
    f = lm.face[cov].astype(np.int64)
    img[cov] = (scene.tri_reflectance()[f] * lm.irradiance_w_m2[cov] + scene.tri_exitance()[f]).astype(np.float32)
    known = cov | (lm.filled & (lm.irradiance_w_m2.max(axis=-1) == 0) & _black(lm))
    out, _ = dilate(img, known, lm.atlas.padding + 1)
    return out


def _black(lm: Lightmap) -> np.ndarray:
    return black_texels(lm.atlas) if lm.atlas.black_uv is not None else np.zeros(lm.covered.shape, bool)


def build_asset(solution, lm: Lightmap, png_scale_w_m2: float, *, with_radiosity: bool = False) -> LightmappedAsset:
    """The lightmapped asset of ``solution`` with lightmap ``lm`` (its atlas covers every
    receiving triangle; the others get lightmap coordinate 0); ``with_radiosity`` adds the
    radiosity image (needed by unlit glTF only)."""
    scene = solution.prepared.scene
    atlas = lm.atlas
    to_st = np.array([1.0, -1.0]), np.array([0.0, 1.0])                # image v-down -> st
    st1 = atlas.render_uv(False) * to_st[0] + to_st[1]
    st1_back = atlas.render_uv(True) * to_st[0] + to_st[1]
    meshes = []
    for o, name in enumerate(scene.object_names):
        ids = np.nonzero(scene.tri_object == o)[0]
        if len(ids) == 0:
            continue
        tv = scene.triangles[ids]
        uv0 = None if scene.corner_uv0 is None else scene.corner_uv0[ids]
        if uv0 is not None and np.all(np.isnan(uv0)):
            uv0 = None
        uv1 = st1[ids]
        double = scene.tri_double_sided[ids]
        side = np.zeros(len(ids), dtype=np.int8)
        # Sides with their own light: each side of a double-sided triangle becomes a
        # single-sided triangle of its own (reversed corners), reading its own lightmap texels.
        split = atlas.sides is not None and bool(np.any(atlas.sides[ids] != SIDES_SHARED))
        if split:
            d = ids[double]
            tv = np.concatenate([tv, scene.triangles[d][:, ::-1]])
            uv1 = np.concatenate([uv1, st1_back[d][:, ::-1]])
            if uv0 is not None:
                uv0 = np.concatenate([uv0, scene.corner_uv0[d][:, ::-1]])
            side = np.concatenate([side, np.ones(len(d), dtype=np.int8)])
            ids = np.concatenate([ids, d])
        first, inv = _split_vertices(tv, uv0, uv1, side)
        corner_vertex = tv.reshape(-1)[first]
        tris = inv.reshape(-1, 3).astype(np.int64)
        pos = scene.positions[corner_vertex]
        meshes.append(AssetMesh(
            name=name, positions=pos, normals=_vertex_normals(pos, tris),
            uv0=None if uv0 is None else np.nan_to_num(uv0.reshape(-1, 2)[first]),
            uv1=uv1.reshape(-1, 2)[first], triangles=tris,
            tri_material=scene.tri_material[ids].astype(np.int32),
            double_sided=bool(double.any()) and not split))
    return LightmappedAsset(
        source=scene.source, meshes=meshes, material_names=list(scene.material_names),
        albedo=scene.material_reflectance.copy(), albedo_factor=scene.material_albedo_factor.copy(),
        albedo_texture=list(scene.material_albedo_texture), exitance_w_m2=scene.material_exitance.copy(),
        irradiance_w_m2=lm.irradiance_w_m2, radiosity_w_m2=radiosity_image(scene, lm) if with_radiosity else None,
        display_white_w_m2=float(solution.params.display_white_w_m2), png_scale_w_m2=float(png_scale_w_m2),
        up_axis=scene.up_axis, meters_per_unit=scene.meters_per_unit, cameras=list(scene.cameras),
        cutout=list(scene.material_cutout))


def texture_file_names(asset) -> list[str | None]:
    """A unique file name per albedo texture (None where a material has none)."""
    names, seen = [], {}
    for t in asset.albedo_texture:
        if t is None:
            names.append(None)
            continue
        key = (t.name, hash(t.data))
        if key not in seen:
            base, ext = os.path.splitext(t.name)
            n, i = t.name, 1
            while n in seen.values():
                n, i = f"{base}_{i}{ext}", i + 1
            seen[key] = n
        names.append(seen[key])
    return names
