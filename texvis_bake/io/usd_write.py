"""USD writers: the lightmapped asset (default) and the per-vertex form.

Lightmapped (``write_lightmapped``): a new stage, ``/texvis_baked`` its default prim, that copies
the input's geometry (one mesh per object, world space, the input's units and up axis) with

* ``primvars:st`` — the input's texture coordinates (when it had any) and ``primvars:st1`` — the
  lightmap coordinates (both ``texCoord2f``, vertex interpolation);
* per input material two materials, bound by purpose (UsdShadeMaterialBindingAPI):
  ``<name>`` (all purposes: the input's look — diffuseColor constant or its texture x scale,
  emissiveColor the emitted radiance) and ``<name>_lightmapped`` (purpose ``preview``, what
  Hydra Storm and usdview draw): diffuseColor 0, specular off (ior 1), emissiveColor from a
  UsdUVTexture reading the lightmap EXR through ``st1`` with ``scale = albedo / displayWhite``
  and ``bias = emission / displayWhite``, so it shows ``B / displayWhite`` — the baked radiosity,
  1.0 being display white — without any light;
* the lightmap EXR (irradiance W/m^2) and the albedo textures beside the file (packed inside a
  ``.usdz``), referenced by relative paths; the cameras of the input.

The input layer is never opened for writing.
"""
from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..bake.asset import texture_file_names
from ..errors import WriteError
from ..outputs import atomic_path, place_file
from . import register
from .images import encoded_png_bytes


class _PrimPaths:
    """Unique, valid prim paths under ``root`` for object names (a name that would nest under or
    above an earlier prim gets a ``_1``, ``_2``... suffix)."""

    def __init__(self):
        self.used: set[str] = set()
        self.ancestors: set[str] = set()

    def __call__(self, name: str, root: str = "/texvis_baked") -> str:
        from pxr import Tf

        parts = [Tf.MakeValidIdentifier(p) for p in name.replace("\\", "/").split("/") if p]
        path = root + "/" + "/".join(parts or ["mesh"])
        base, i = path, 1
        while path in self.used or path in self.ancestors or self._under_used(path):
            path = f"{base}_{i}"
            i += 1
        self.used.add(path)
        head = path.rsplit("/", 1)[0]
        while head and head not in self.ancestors:
            self.ancestors.add(head)
            head = head.rsplit("/", 1)[0]
        return path

    def _under_used(self, path: str) -> bool:
        head = path.rsplit("/", 1)[0]
        while head:
            if head in self.used:
                return True
            head = head.rsplit("/", 1)[0]
        return False


def _new_stage(layer_path: Path, up_axis: str, meters_per_unit: float, custom: dict):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(layer_path))
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up_axis == "Z" else UsdGeom.Tokens.y)
    root = UsdGeom.Xform.Define(stage, "/texvis_baked")
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().customLayerData = custom
    return stage


def _mesh(stage, path: str, points_units: np.ndarray, counts: np.ndarray, indices: np.ndarray, double_sided: bool):
    from pxr import Gf, UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points_units.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(bool(double_sided))
    lo, hi = points_units.min(axis=0), points_units.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    return mesh


def _save(stage, layer_path: Path, final: Path, usdz: bool) -> None:
    from pxr import Sdf, UsdUtils

    stage.GetRootLayer().Save()
    if usdz and not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(layer_path)), str(final)):
        raise WriteError(final, "could not package USDZ")


@contextlib.contextmanager
def _usd_errors(path: Path):
    """pxr's exceptions -> WriteError with its first line."""
    try:
        yield
    except WriteError:
        raise
    except Exception as exc:  # pxr raises Tf.ErrorException and friends
        raise WriteError(path, f"USD write failed: {str(exc).splitlines()[0][:200]}") from None


# ----------------------------------------------------------------------------------- lightmapped
def _write_camera(stage, path: str, cam, meters_per_unit: float) -> None:
    from pxr import Gf, UsdGeom

    m = np.array(cam.world_from_camera, dtype=np.float64).copy()
    m[:3, 3] /= meters_per_unit
    g = Gf.Camera()
    g.transform = Gf.Matrix4d(*m.T.reshape(-1).tolist())      # USD: row vectors
    g.projection = Gf.Camera.Perspective
    g.focalLength = 50.0
    g.verticalAperture = float(2 * 50.0 * math.tan(cam.yfov_rad / 2))
    g.horizontalAperture = float(g.verticalAperture * cam.aspect)
    g.clippingRange = Gf.Range1f(float(cam.near_m / meters_per_unit), float(cam.far_m / meters_per_unit))
    UsdGeom.Camera.Define(stage, path).SetFromCamera(g)


def _texture_shader(stage, mat_path: str, name: str, file: str, varname: str, colorspace: str,
                    scale=None, bias=None):
    from pxr import Gf, Sdf, UsdShade

    reader = UsdShade.Shader.Define(stage, f"{mat_path}/Read_{varname}")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set(varname)
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    tex = UsdShade.Shader.Define(stage, f"{mat_path}/{name}")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(file))
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colorspace)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp" if varname == "st1" else "repeat")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp" if varname == "st1" else "repeat")
    if scale is not None:
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*map(float, scale), 1.0))
    if bias is not None:
        tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*map(float, bias), 0.0))
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    return tex


def _cutout_input(stage, mat_path: str, surf, cutout, file: str | None) -> None:
    """opacity (the cut-out's mask texture, or 0 for a surface cut away everywhere) and
    opacityThreshold 0.5 on a UsdPreviewSurface."""
    from pxr import Sdf

    if file is None:
        surf.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(0.0)
    else:
        tex = _texture_shader(stage, mat_path, "CutoutTexture", file, "st", "raw")
        tex.CreateOutput("r", Sdf.ValueTypeNames.Float)
        surf.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(tex.ConnectableAPI(), "r")
    surf.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)


def _material_leaf(name: str) -> str:
    """The last part of a material's name (a prim path, or an element name)."""
    return name.split("@")[0].rstrip("/").rsplit("/", 1)[-1] or "material"


def cutout_file_names(asset) -> list[str | None]:
    """A file name per cut-out mask texture (None: no cut-out, or a constant one)."""
    out = []
    for name, c in zip(asset.material_names, asset.cutout or [None] * len(asset.material_names)):
        keep = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in _material_leaf(name))
        out.append(None if c is None or c.present.size == 1 else f"{keep}_{len(out)}_cutout.png")
    return out


def _materials(stage, asset, lightmap_file: str, texture_files: list[str | None],
               cutout_files: list[str | None] | None = None):
    """Per material (full, lightmapped) UsdShade.Material pairs."""
    from pxr import Gf, Sdf, UsdShade

    from .. import radiometry

    white = asset.display_white_w_m2
    prim_path = _PrimPaths()
    out = []
    for m, name in enumerate(asset.material_names):
        full_path = prim_path(_material_leaf(name).replace(":", "_"), "/texvis_baked/Materials")   # flat
        full = UsdShade.Material.Define(stage, full_path)
        surf = UsdShade.Shader.Define(stage, f"{full_path}/Surface")
        surf.CreateIdAttr("UsdPreviewSurface")
        if texture_files[m] is not None:
            tex = _texture_shader(stage, full_path, "AlbedoTexture", texture_files[m], "st",
                                  asset.albedo_texture[m].colorspace, scale=asset.albedo_factor[m])
            surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
        else:
            surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, asset.albedo[m])))
        radiance = radiometry.radiance_from_exitance(asset.exitance_w_m2[m])   # reads back as the same M
        surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, radiance)))
        surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
        cut = asset.cutout[m] if asset.cutout else None
        if cut is not None:
            _cutout_input(stage, full_path, surf, cut, cutout_files[m] if cutout_files else None)
        full.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")

        lm_path = prim_path(full_path.rsplit("/", 1)[1] + "_lightmapped", "/texvis_baked/Materials")
        lmm = UsdShade.Material.Define(stage, lm_path)
        ls = UsdShade.Shader.Define(stage, f"{lm_path}/Surface")
        ls.CreateIdAttr("UsdPreviewSurface")
        ls.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
        ls.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)        # F0 = 0: no specular on top
        ls.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
        tex = _texture_shader(stage, lm_path, "Lightmap", lightmap_file, "st1", "raw",
                              scale=asset.albedo[m] / white, bias=asset.exitance_w_m2[m] / white)
        ls.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
        if cut is not None:
            _cutout_input(stage, lm_path, ls, cut, cutout_files[m] if cutout_files else None)
        lmm.CreateSurfaceOutput().ConnectToSource(ls.ConnectableAPI(), "surface")
        prim = lmm.GetPrim()
        prim.CreateAttribute("texvis:lightmap", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(lightmap_file))
        prim.CreateAttribute("texvis:lightmapPrimvar", Sdf.ValueTypeNames.String).Set("st1")
        prim.CreateAttribute("texvis:lightmapHolds", Sdf.ValueTypeNames.String).Set(
            "irradiance W/m^2: radiosity = albedo * lightmap + emission")
        out.append((full, lmm))
    return out


def _bind(prim, full, lightmapped) -> None:
    from pxr import UsdShade

    api = UsdShade.MaterialBindingAPI.Apply(prim)
    api.Bind(full)
    api.Bind(lightmapped, UsdShade.Tokens.fallbackStrength, UsdShade.Tokens.preview)


def _write_mesh(stage, mesh_data, path: str, mats, mpu: float) -> None:
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    md = mesh_data
    mesh = _mesh(stage, path, md.positions / mpu, np.full(len(md.triangles), 3), md.triangles.reshape(-1),
                 md.double_sided)
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(md.normals.astype(np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    pv = UsdGeom.PrimvarsAPI(mesh)
    for name, uv in (("st", md.uv0), ("st1", md.uv1)):
        if uv is not None:
            p = pv.CreatePrimvar(name, Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
            p.Set(Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
    mesh.GetPrim().SetCustomDataByKey("texvis:source", md.name)
    used = np.unique(md.tri_material)
    if len(used) == 1:
        _bind(mesh.GetPrim(), *mats[int(used[0])])
        return
    for k in used:
        subset = UsdShade.MaterialBindingAPI(mesh.GetPrim()).CreateMaterialBindSubset(
            f"material_{int(k)}", Vt.IntArray.FromNumpy(np.nonzero(md.tri_material == k)[0].astype(np.int32)))
        _bind(subset.GetPrim(), *mats[int(k)])


def write_lightmapped(path: Path, asset, *, lightmap_exr: Path, overwrite: bool = False, **_) -> None:
    """The lightmapped USD asset (see the module docstring); ``lightmap_exr`` is already written."""
    path = Path(path)
    usdz = path.suffix.lower() == ".usdz"
    tex_names = texture_file_names(asset)
    cut_names = cutout_file_names(asset)
    cut_data = [None if n is None else encoded_png_bytes(np.where(c.present, 255, 0).astype(np.uint8))
                for n, c in zip(cut_names, asset.cutout or [None] * len(cut_names))]
    tex_dir = f"{path.stem}_textures"
    custom = {"texvis:source": str(asset.source), "texvis:displayWhite_W_m2": float(asset.display_white_w_m2),
              "texvis:lightmap": "irradiance W/m^2 in primvars:st1 (radiosity = albedo * lightmap + emission)"}
    with atomic_path(path, overwrite) as tmp, _usd_errors(path):
        work = Path(tempfile.mkdtemp(prefix=".texvis-usdz-", dir=path.parent)) if usdz else None
        try:
            if usdz:
                layer_path = work / (path.stem + ".usdc")
                shutil.copyfile(lightmap_exr, work / lightmap_exr.name)
                lm_ref = lightmap_exr.name
                for data, n in zip([t.data if t else None for t in asset.albedo_texture] + cut_data,
                                   tex_names + cut_names):
                    if n is not None:
                        (work / tex_dir).mkdir(exist_ok=True)
                        (work / tex_dir / n).write_bytes(data)
            else:
                layer_path = tmp
                lm_ref = os.path.relpath(lightmap_exr, path.parent).replace(os.sep, "/")
                for data, n in zip([t.data if t else None for t in asset.albedo_texture] + cut_data,
                                   tex_names + cut_names):
                    if n is not None:
                        place_file(data, path.parent / tex_dir / n, overwrite)
            stage = _new_stage(layer_path, asset.up_axis, asset.meters_per_unit, custom)
            refs = [None if n is None else f"{tex_dir}/{n}" for n in tex_names]
            prim_path = _PrimPaths()
            mats = _materials(stage, asset, lm_ref, refs, [None if n is None else f"{tex_dir}/{n}" for n in cut_names])
            for md in asset.meshes:
                _write_mesh(stage, md, prim_path(md.name, "/texvis_baked/Geometry"), mats, asset.meters_per_unit)
            for cam in asset.cameras:
                _write_camera(stage, prim_path(cam.name, "/texvis_baked/Cameras"), cam, asset.meters_per_unit)
            _save(stage, layer_path, tmp, usdz)
            del stage
        finally:
            if work is not None:
                shutil.rmtree(work, ignore_errors=True)


register((".usd", ".usda", ".usdc", ".usdz"), "USD", writer=write_lightmapped)


# ------------------------------------------------------------------------------------ per vertex
def write_vertex_colors(path: Path, bake, scene, *, overwrite: bool = False) -> None:
    """A new USD file with every object's baked element mesh and per-vertex radiosity.

    ``primvars:displayColor`` holds radiosity / display white (so 1.0 is display white, what a
    viewer shows without lighting); ``primvars:texvis:radiosity`` holds the radiosity in W/m^2.
    Points are in the input's units and axes, so the file overlays the input scene.
    """
    from pxr import Sdf, UsdGeom, Vt

    path = Path(path)
    usdz = path.suffix.lower() == ".usdz"
    white = float(bake.display_white_w_m2)
    custom = {"texvis:source": str(scene.source), "texvis:displayWhite_W_m2": white,
              "texvis:displayColor": "radiosity / displayWhite (linear)"}
    with atomic_path(path, overwrite) as tmp, _usd_errors(path):
        layer_path = tmp if not usdz else tmp.with_suffix(".usdc")
        try:
            stage = _new_stage(layer_path, scene.up_axis, scene.meters_per_unit, custom)
            prim_path = _PrimPaths()
            for m in bake.meshes:
                mesh = _mesh(stage, prim_path(m.name), m.points / scene.meters_per_unit,
                             m.face_vertex_counts, m.face_vertex_indices, m.double_sided)
                pv = UsdGeom.PrimvarsAPI(mesh)
                dc = pv.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
                dc.Set(Vt.Vec3fArray.FromNumpy((m.radiosity / white).astype(np.float32)))
                rad = pv.CreatePrimvar("texvis:radiosity", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
                rad.Set(Vt.Vec3fArray.FromNumpy(m.radiosity.astype(np.float32)))
                mesh.GetPrim().SetCustomDataByKey("texvis:source", m.name)
            _save(stage, layer_path, tmp, usdz)
            del stage
        finally:
            if usdz and layer_path.exists():
                layer_path.unlink()
