"""USD (.usd/.usda/.usdc/.usdz): read into a Scene; write baked results (see ``export``).

Read: UsdGeom.Mesh (and the implicit gprims Cube/Sphere/Cylinder/Cone/Capsule/Plane, tessellated)
with world transforms, native instancing (instance proxies) and PointInstancers, GeomSubset
material bindings, ``metersPerUnit`` and ``upAxis``; UsdPreviewSurface diffuseColor/emissiveColor
(constant, or a UsdUVTexture whose mean is used), metallic, alpha cut-outs (``opacity`` constant or
a UsdUVTexture channel, with ``opacityThreshold`` > 0: a :class:`~texvis_bake.scene.Cutout`); UsdLux Rect/Disk/Sphere/Cylinder/
Distant lights, MeshLightAPI and DomeLight (constant or a lat-long texture: a
:class:`~texvis_bake.scene.Sky`), with the radiometry of :mod:`texvis_bake.radiometry`. Lights the
solver cannot honour (shaping cones, IES, dome maps not in lat-long) are refused by prim path unless
``LoadOptions.skip_unsupported_lights`` is set, in which case they are listed in the notes.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import radiometry
from ..config import LoadOptions
from ..errors import ReadError
from ..scene import Scene, SceneBuilder
from . import MALFORMED, describe_exception, light_shapes, register
from .polygons import fan_triangulate
from .images import read_image
from .textures import (cutout_constant, cutout_from_texture, srgb_to_linear, texture_channel, texture_mean_rgb,
                       texture_mean_rgb_where)

PREVIEW_DIFFUSE_DEFAULT = (0.18, 0.18, 0.18)  # UsdPreviewSurface spec fallback


def _pxr():
    from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdShade  # noqa: F401
    return Gf, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdShade


def open_stage(path: Path):
    """Open a stage, turning USD's own errors into a one-line ReadError."""
    _, _, Tf, Usd, _, _, _ = _pxr()
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Exception as exc:  # Tf.ErrorException, or decode errors of its message
        raise ReadError(path, f"not a readable USD file ({describe_exception(exc)})") from None
    if stage is None:
        raise ReadError(path, "not a readable USD file")
    return stage


def _matrix(m) -> np.ndarray:
    """Gf.Matrix4d -> (4,4) float64 in USD's row-vector convention (p' = [p,1] @ M)."""
    return np.array(m, dtype=np.float64).reshape(4, 4)


def _transform(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    return points @ m[:3, :3] + m[3, :3]


def _get(attr, time, default=None):
    if not attr:
        return default
    v = attr.Get(time)
    return default if v is None else v


class _UsdReader:
    def __init__(self, path: Path, options: LoadOptions):
        self.path = path
        self.options = options
        self.Gf, self.Sdf, self.Tf, self.Usd, self.UsdGeom, self.UsdLux, self.UsdShade = _pxr()
        self.stage = open_stage(path)
        self.time = self.Usd.TimeCode.EarliestTime()
        self.xcache = self.UsdGeom.XformCache(self.time)
        self.builder = SceneBuilder(str(path))
        mpu = self.UsdGeom.GetStageMetersPerUnit(self.stage)
        self.mpu = float(options.meters_per_unit or mpu)
        self.builder.meters_per_unit = self.mpu
        self.builder.up_axis = str(self.UsdGeom.GetStageUpAxis(self.stage))
        self._materials: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._subdiv_meshes = 0
        self._tmpdir = None

    # ---------------------------------------------------------------- traversal
    def read(self) -> Scene:
        Usd = self.Usd
        rng = iter(Usd.PrimRange.Stage(self.stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
        for prim in rng:
            try:
                self._visit(prim, rng)
            except ReadError:
                raise
            except MALFORMED + (self.Tf.ErrorException,) as exc:
                raise ReadError(self.path, f"invalid value ({describe_exception(exc)})", str(prim.GetPath())) from None
        if self._subdiv_meshes:
            self.builder.note("<stage>", f"{self._subdiv_meshes} subdivision-surface mesh(es) baked "
                              "as their control cage")
        scene = self.builder.build(self.options.coincident)
        if scene.n_triangles == 0 and len(scene.directional) == 0:
            raise ReadError(self.path, "the stage holds no geometry to bake")
        return scene

    def _visit(self, prim, rng) -> None:
        UsdGeom, UsdLux = self.UsdGeom, self.UsdLux
        img = UsdGeom.Imageable(prim)
        if img:
            if img.ComputeVisibility(self.time) == UsdGeom.Tokens.invisible:
                rng.PruneChildren()
                return
            if img.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
                rng.PruneChildren()
                return
        if prim.IsA(UsdGeom.PointInstancer):
            self._point_instancer(prim)
            rng.PruneChildren()
            return
        if prim.IsA(UsdLux.BoundableLightBase) or prim.IsA(UsdLux.NonboundableLightBase):
            self._light(prim)
            return
        if prim.IsA(UsdGeom.Gprim):
            self._gprim(prim, self._world(prim))
        elif prim.IsA(UsdGeom.Camera):
            self._camera(prim)

    def _world(self, prim) -> np.ndarray:
        return _matrix(self.xcache.GetLocalToWorldTransform(prim))

    def _local_file(self, asset) -> Path:
        """A file path for an asset: the resolved file, or (inside a .usdz) a temporary copy."""
        resolved = asset.resolvedPath
        if not resolved:
            return self.path.parent / asset.path
        if Path(resolved).is_file():
            return Path(resolved)
        from pxr import Ar

        data = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
        if data is None:
            return Path(resolved)
        if self._tmpdir is None:
            import tempfile

            self._tmpdir = tempfile.TemporaryDirectory(prefix="texvis-usd-")
        f = Path(self._tmpdir.name) / f"{len(list(Path(self._tmpdir.name).iterdir()))}_{Path(asset.path).name}"
        f.write_bytes(bytes(memoryview(data.GetBuffer())[:data.GetSize()]))
        return f

    def _camera(self, prim) -> None:
        from ..scene import Camera

        cam = self.UsdGeom.Camera(prim).GetCamera(self.time)
        m = self._world(prim).T.copy()           # to column vectors
        m[:3, 3] *= self.mpu
        near, far = cam.clippingRange.min, cam.clippingRange.max
        aspect = float(cam.aspectRatio) if cam.verticalAperture > 0 else 1.0
        self.builder.add_camera(Camera(str(prim.GetPath()), m,
                                       math.radians(cam.GetFieldOfView(self.Gf.Camera.FOVVertical)),
                                       aspect, float(near) * self.mpu, float(far) * self.mpu))

    # ---------------------------------------------------------------- geometry
    def _gprim(self, prim, world: np.ndarray, name: str | None = None) -> None:
        UsdGeom = self.UsdGeom
        name = name or str(prim.GetPath())
        if prim.IsA(UsdGeom.Mesh):
            got = self._mesh_topology(prim, name)
        else:
            got = self._implicit(prim, name)
        if got is None:
            return
        points, tris, faces, n_faces, face_material_prims, double_sided, uv0, uv1 = got
        points = _transform(points, world) * self.mpu
        if np.linalg.det(world[:3, :3]) < 0:  # a mirroring transform flips the front side
            tris = tris[:, ::-1]
            uv0 = None if uv0 is None else uv0[:, ::-1]
            uv1 = None if uv1 is None else uv1[:, ::-1]
        mat_ids = self._face_materials(prim, name, face_material_prims, n_faces)
        mesh_light = self._mesh_light_exitance(prim, name, points, tris)
        if mesh_light is not None:
            base = np.unique(mat_ids)
            ids = np.empty_like(mat_ids)
            for m in base:
                rho = self.builder.material_reflectance(m)
                ids[mat_ids == m] = self.builder.material(
                    f"{self.builder.material_names[m]}@meshlight:{name}", rho, mesh_light)
            mat_ids = ids
        if self.options.double_sided != "auto":
            double_sided = self.options.double_sided == "always"
        self.builder.add_mesh(name, points, tris, mat_ids[faces], source_faces=faces,
                              double_sided=double_sided, is_light=mesh_light is not None, uv0=uv0, uv1=uv1)

    def _mesh_topology(self, prim, name):
        UsdGeom = self.UsdGeom
        mesh = UsdGeom.Mesh(prim)
        pts = _get(mesh.GetPointsAttr(), self.time)
        counts = _get(mesh.GetFaceVertexCountsAttr(), self.time)
        idx = _get(mesh.GetFaceVertexIndicesAttr(), self.time)
        if pts is None or counts is None or idx is None or len(pts) == 0 or len(counts) == 0:
            self.builder.note(name, "empty mesh skipped")
            return None
        points = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        counts = np.asarray(counts, dtype=np.int64)
        idx = np.asarray(idx, dtype=np.int64)
        if counts.sum() != len(idx):
            raise ReadError(self.path, f"faceVertexCounts sum to {int(counts.sum())} but there are "
                            f"{len(idx)} faceVertexIndices", name)
        if len(idx) and (idx.min() < 0 or idx.max() >= len(points)):
            raise ReadError(self.path, f"faceVertexIndices out of range (0..{len(points) - 1})", name)
        if not np.all(np.isfinite(points)):
            raise ReadError(self.path, "non-finite (NaN or infinite) point coordinates", name)
        if _get(mesh.GetSubdivisionSchemeAttr(), self.time, "catmullClark") != "none":
            self._subdiv_meshes += 1
        face_ok = counts >= 3
        holes = _get(mesh.GetHoleIndicesAttr(), self.time)
        if holes is not None and len(holes):
            face_ok[np.asarray(holes, dtype=np.int64)] = False
        slots, faces = fan_triangulate(counts, np.arange(len(idx)), face_ok)   # face-vertex slots
        tris = idx[slots]
        uv0 = self._corner_uv(prim, "st", slots, tris, faces, len(points), name)
        uv1 = self._corner_uv(prim, "st1", slots, tris, faces, len(points), name)
        if _get(mesh.GetOrientationAttr(), self.time, "rightHanded") == "leftHanded":
            tris = tris[:, ::-1]
            uv0 = None if uv0 is None else uv0[:, ::-1]
            uv1 = None if uv1 is None else uv1[:, ::-1]
        double = bool(_get(mesh.GetDoubleSidedAttr(), self.time, False))
        return points, tris, faces, len(counts), self._subset_materials(prim, len(counts)), double, uv0, uv1

    def _corner_uv(self, prim, primvar: str, slots, tris, faces, n_points: int, name: str):
        """(t,3,2) texture coordinates of primvar ``primvar`` per triangle corner, or None."""
        pv = self.UsdGeom.PrimvarsAPI(prim).GetPrimvar(primvar)
        if not pv or not pv.HasValue():
            return None
        v = pv.ComputeFlattened(self.time)
        if v is None:
            return None
        arr = np.asarray(v, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 2:
            self.builder.note(name, f"primvars:{primvar} is not a float2 array; ignored")
            return None
        interp = pv.GetInterpolation()
        need = {"faceVarying": int(slots.max(initial=-1)) + 1, "vertex": n_points, "varying": n_points,
                "uniform": int(faces.max(initial=-1)) + 1, "constant": 1}.get(interp, 0)
        if len(arr) < need:
            raise ReadError(self.path, f"primvars:{primvar} has {len(arr)} values; {interp} "
                            f"interpolation needs {need}", name)
        if interp == "faceVarying":
            return arr[slots]
        if interp in ("vertex", "varying"):
            return arr[tris]
        if interp == "uniform":
            return np.repeat(arr[faces][:, None, :], 3, axis=1)
        return np.broadcast_to(arr[0], (len(tris), 3, 2)).copy()

    def _implicit(self, prim, name):
        import trimesh

        UsdGeom = self.UsdGeom
        t = self.time
        axis = "Z"
        if prim.IsA(UsdGeom.Cube):
            s = float(_get(UsdGeom.Cube(prim).GetSizeAttr(), t, 2.0))
            m = trimesh.creation.box(extents=(s, s, s))
        elif prim.IsA(UsdGeom.Sphere):
            m = trimesh.creation.uv_sphere(radius=float(_get(UsdGeom.Sphere(prim).GetRadiusAttr(), t, 1.0)),
                                           count=(24, 48))
        elif prim.IsA(UsdGeom.Cylinder):
            g = UsdGeom.Cylinder(prim)
            axis = _get(g.GetAxisAttr(), t, "Z")
            m = trimesh.creation.cylinder(radius=float(_get(g.GetRadiusAttr(), t, 1.0)),
                                          height=float(_get(g.GetHeightAttr(), t, 2.0)), sections=32)
        elif prim.IsA(UsdGeom.Cone):
            g = UsdGeom.Cone(prim)
            axis = _get(g.GetAxisAttr(), t, "Z")
            h = float(_get(g.GetHeightAttr(), t, 2.0))
            m = trimesh.creation.cone(radius=float(_get(g.GetRadiusAttr(), t, 1.0)), height=h, sections=32)
            m.apply_translation((0, 0, -h / 2))
        elif prim.IsA(UsdGeom.Capsule):
            g = UsdGeom.Capsule(prim)
            axis = _get(g.GetAxisAttr(), t, "Z")
            m = trimesh.creation.capsule(height=float(_get(g.GetHeightAttr(), t, 1.0)),
                                         radius=float(_get(g.GetRadiusAttr(), t, 0.5)), count=(24, 24))
        elif prim.IsA(UsdGeom.Plane):
            g = UsdGeom.Plane(prim)
            axis = _get(g.GetAxisAttr(), t, "Z")
            w, ln = float(_get(g.GetWidthAttr(), t, 2.0)), float(_get(g.GetLengthAttr(), t, 2.0))
            v = np.array([[-w / 2, -ln / 2, 0], [w / 2, -ln / 2, 0], [w / 2, ln / 2, 0], [-w / 2, ln / 2, 0]])
            m = trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)
        else:
            if not self.options.skip_unsupported_prims:
                raise ReadError(self.path, f"{prim.GetTypeName()} prims are not supported (no surface the "
                                "solver can light); bake without them with --skip-unsupported-prims", name)
            self.builder.note(name, f"{prim.GetTypeName()} prim skipped (not supported: no surface to light)")
            return None
        pts = np.asarray(m.vertices, dtype=np.float64)
        if axis == "X":
            pts = pts[:, [2, 0, 1]]
        elif axis == "Y":
            pts = pts[:, [1, 2, 0]]
        tris = np.asarray(m.faces, dtype=np.int64)
        double = bool(_get(UsdGeom.Gprim(prim).GetDoubleSidedAttr(), t, False))
        faces = np.arange(len(tris))
        return pts, tris, faces, len(tris), self._subset_materials(prim, len(tris)), double, None, None

    def _point_instancer(self, prim) -> None:
        UsdGeom, Usd = self.UsdGeom, self.Usd
        inst = UsdGeom.PointInstancer(prim)
        name = str(prim.GetPath())
        xforms = inst.ComputeInstanceTransformsAtTime(self.time, self.time)
        if xforms is None:
            self.builder.note(name, "PointInstancer without valid instance transforms skipped")
            return
        protos = inst.GetPrototypesRel().GetTargets()
        proto_idx = np.asarray(_get(inst.GetProtoIndicesAttr(), self.time, []), dtype=np.int64)
        if len(proto_idx) and (proto_idx.min() < 0 or proto_idx.max() >= len(protos)):
            raise ReadError(self.path, "protoIndices out of range of the prototypes", name)
        world = self._world(prim)
        for j, ppath in enumerate(protos):
            proto = self.stage.GetPrimAtPath(ppath)
            if not proto:
                raise ReadError(self.path, f"prototype {ppath} does not exist", name)
            # The prototype root's own transform applies under each instance.
            parent_world = self._world(proto.GetParent())
            inv_parent = np.linalg.inv(parent_world)
            for k in np.nonzero(proto_idx == j)[0]:
                inst_m = _matrix(xforms[int(k)])
                for sub in Usd.PrimRange(proto, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
                    if sub.IsA(UsdGeom.Gprim):
                        rel = self._world(sub) @ inv_parent
                        self._gprim(sub, rel @ inst_m @ world, name=f"{name}[{int(k)}]{sub.GetPath()}")

    # ---------------------------------------------------------------- materials
    def _subset_materials(self, prim, n_faces: int):
        """[(face indices or None for all, material prim or None)] in binding priority order."""
        UsdShade = self.UsdShade
        api = UsdShade.MaterialBindingAPI(prim)
        mat, _ = api.ComputeBoundMaterial()
        out = [(None, mat.GetPrim() if mat else None)]
        for subset in api.GetMaterialBindSubsets():
            smat, _ = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial()
            ind = np.asarray(_get(subset.GetIndicesAttr(), self.time, []), dtype=np.int64)
            if len(ind) and n_faces and (ind.min() < 0 or ind.max() >= n_faces):
                raise ReadError(self.path, "GeomSubset face index out of range", str(subset.GetPath()))
            out.append((ind, smat.GetPrim() if smat else None))
        return out

    def _face_materials(self, prim, name: str, bindings, n_faces: int) -> np.ndarray:
        ids = np.zeros(max(int(n_faces), 1), dtype=np.int32)
        for faces, mprim in bindings:
            mid = self._material_id(mprim, prim, name)
            if faces is None:
                ids[:] = mid
            elif len(faces):
                ids[faces] = mid
        return ids

    def _material_id(self, mprim, gprim, gname: str) -> int:
        if mprim is None:
            rho = self._display_color(gprim)
            if rho is None:
                rho = np.full(3, self.options.default_reflectance)
                key = "<default>"
            else:
                key = f"<displayColor>{gname}"
            return self.builder.material(key, rho)
        key = str(mprim.GetPath())
        if key not in self._materials:
            self._materials[key] = self._preview_surface(mprim, gprim)
        rho, radiance, texture, factor, cutout = self._materials[key]
        return self.builder.material(key, rho, radiometry.exitance_from_radiance(radiance),
                                     albedo_texture=texture, albedo_factor=factor, cutout=cutout)

    def _display_color(self, gprim):
        pv = self.UsdGeom.PrimvarsAPI(gprim).GetPrimvar("displayColor")
        if not pv or not pv.HasValue():
            return None
        v = pv.ComputeFlattened(self.time)
        if v is None or len(v) == 0:
            return None
        return np.asarray(v, dtype=np.float64).reshape(-1, 3).mean(axis=0)

    def _preview_surface(self, mprim, gprim) -> tuple[np.ndarray, np.ndarray]:
        UsdShade = self.UsdShade
        name = str(mprim.GetPath())
        mat = UsdShade.Material(mprim)
        shader = None
        src = mat.ComputeSurfaceSource()
        if src and src[0]:
            shader = UsdShade.Shader(src[0].GetPrim())
        if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
            rho = self._display_color(gprim)
            self.builder.note(name, "no UsdPreviewSurface; diffuse reflectance taken from "
                              + ("displayColor" if rho is not None else "the default"))
            return (rho if rho is not None else np.full(3, self.options.default_reflectance)), np.zeros(3), None, None, None
        cutout = self._cutout(shader, name)
        # A cut-out's colour is the mean over its solid texels (what is under alpha 0 reflects nothing).
        diffuse = self._input_rgb(shader, "diffuseColor", PREVIEW_DIFFUSE_DEFAULT, name,
                                  present=None if cutout is None else cutout.present)
        emissive = self._input_rgb(shader, "emissiveColor", (0.0, 0.0, 0.0), name)
        use_specular = bool(self._input_scalar(shader, "useSpecularWorkflow", 0, name))
        metallic = 0.0 if use_specular else float(self._input_scalar(shader, "metallic", 0.0, name))
        if metallic > 0:
            self.builder.note(name, f"metallic {metallic:g}: diffuse reflectance scaled by {1 - metallic:g}")
        if np.any(diffuse > 1):
            self.builder.note(name, "diffuseColor above 1 clamped (energy conservation)")
        keep = 1 - min(max(metallic, 0), 1)
        texture, factor = self._albedo_texture(shader, name)
        return (np.clip(diffuse * keep, 0, 1), np.maximum(emissive, 0), texture,
                None if factor is None else factor * keep, cutout)

    def _cutout(self, shader, element: str):
        """The material's :class:`Cutout` (opacity below ``opacityThreshold`` > 0 is cut away:
        a constant or a UsdUVTexture channel x scale + bias), or None. Opacity < 1 without a
        threshold is translucency: recorded and treated as opaque."""
        thr_in = shader.GetInput("opacityThreshold")
        threshold = float(thr_in.Get(self.time)) if thr_in and thr_in.Get(self.time) is not None else 0.0
        inp = shader.GetInput("opacity")
        if not inp:
            return None
        tex = None
        if inp.HasConnectedSource():
            src, out_name, _ = inp.GetConnectedSource()
            tex = self.UsdShade.Shader(src.GetPrim())
            out_name = str(out_name)
            if not tex or tex.GetIdAttr().Get() != "UsdUVTexture" or out_name not in ("r", "g", "b", "a"):
                tex = None
        if tex is not None:
            asset = tex.GetInput("file").Get(self.time) if tex.GetInput("file") else None
            if asset is None or not asset.path:
                tex = None
        if tex is None:
            opacity = float(self._input_scalar(shader, "opacity", 1.0, element))
            if threshold > 0:
                return cutout_constant(opacity, threshold) if opacity < threshold else None
            if opacity < 1:
                self.builder.translucent_material(element, opacity)
            return None
        channel = {"r": 0, "g": 1, "b": 2, "a": 3}[out_name]

        def component(input_name: str, default: float) -> float:
            v = tex.GetInput(input_name)
            v = v.Get(self.time) if v else None
            return default if v is None else float(np.asarray(v, dtype=np.float64).reshape(-1)[channel])

        path = self._local_file(asset)
        if threshold <= 0:
            self.builder.translucent_material(element, float(np.mean(texture_channel(
                path, out_name, scene_file=self.path, element=element))))
            return None
        return cutout_from_texture(path, out_name, threshold, scene_file=self.path, element=element,
                                   scale=component("scale", 1.0), bias=component("bias", 0.0))

    def _albedo_texture(self, shader, element: str):
        """(Texture, factor (3,)) of a diffuseColor fed by a UsdUVTexture's rgb, else (None, None)."""
        from ..scene import Texture

        inp = shader.GetInput("diffuseColor")
        if not inp or not inp.HasConnectedSource():
            return None, None
        src, out_name, _ = inp.GetConnectedSource()
        tex = self.UsdShade.Shader(src.GetPrim())
        if not tex or tex.GetIdAttr().Get() != "UsdUVTexture" or str(out_name) != "rgb":
            return None, None
        asset = tex.GetInput("file").Get(self.time) if tex.GetInput("file") else None
        if asset is None or not asset.path:
            return None, None
        resolved = self._local_file(asset)
        try:
            data = resolved.read_bytes()
        except OSError:
            raise ReadError(self.path, f"texture not found: {resolved}", element) from None
        scale = tex.GetInput("scale")
        factor = (np.asarray(scale.Get(), dtype=np.float64)[:3] if scale and scale.Get() is not None
                  else np.ones(3))
        cs = tex.GetInput("sourceColorSpace")
        cs = str(cs.Get()) if cs and cs.Get() else "auto"
        return Texture(resolved.name, data, cs if cs in ("sRGB", "raw") else "auto"), factor

    def _texture_mean(self, tex_shader, output_name: str, element: str, present=None) -> np.ndarray | None:
        UsdShade = self.UsdShade
        if tex_shader.GetIdAttr().Get() != "UsdUVTexture":
            return None
        finput = tex_shader.GetInput("file")
        asset = finput.Get(self.time) if finput else None
        if asset is None or not asset.path:
            return None
        resolved = self._local_file(asset)
        cs = tex_shader.GetInput("sourceColorSpace")
        cs = str(cs.Get()) if cs and cs.Get() else "auto"
        space = "raw" if cs == "raw" else ("sRGB" if cs == "sRGB" else "auto")
        if present is not None:
            mean = texture_mean_rgb_where(resolved, present, scene_file=self.path, element=element, colorspace=space)
        else:
            mean = texture_mean_rgb(resolved, scene_file=self.path, element=element, colorspace=space)
        scale = tex_shader.GetInput("scale")
        bias = tex_shader.GetInput("bias")
        sc = np.asarray(scale.Get(), dtype=np.float64)[:3] if scale and scale.Get() is not None else 1.0
        bi = np.asarray(bias.Get(), dtype=np.float64)[:3] if bias and bias.Get() is not None else 0.0
        value = mean * sc + bi
        channel = {"r": 0, "g": 1, "b": 2}.get(output_name)
        if channel is not None:
            value = np.full(3, value[channel])
        del UsdShade
        return value

    def _connected_value(self, shader, input_name: str, element: str, present=None):
        UsdShade = self.UsdShade
        inp = shader.GetInput(input_name)
        if not inp:
            return None, False
        if inp.HasConnectedSource():
            src, out_name, _ = inp.GetConnectedSource()
            src_shader = UsdShade.Shader(src.GetPrim())
            if src_shader:
                tex = self._texture_mean(src_shader, str(out_name), element, present)
                if tex is not None:
                    return tex, True
                fb = src_shader.GetInput("fallback")
                if fb and fb.Get() is not None:
                    return fb.Get(), True
            self.builder.note(element, f"{input_name} is connected to a network the bake cannot "
                              "evaluate; its authored value or default is used")
        return inp.Get(self.time), False

    def _input_rgb(self, shader, name: str, default, element: str, present=None) -> np.ndarray:
        v, _ = self._connected_value(shader, name, element, present)
        if v is None:
            return np.asarray(default, dtype=np.float64)
        arr = np.asarray(v, dtype=np.float64).reshape(-1)
        arr = np.repeat(arr, 3) if arr.size == 1 else arr[:3]
        if not np.all(np.isfinite(arr)):
            raise ReadError(self.path, f"non-finite {name} {tuple(arr)}", element)
        return arr

    def _input_scalar(self, shader, name: str, default, element: str) -> float:
        v, _ = self._connected_value(shader, name, element)
        if v is None:
            return default
        arr = np.asarray(v, dtype=np.float64).reshape(-1)
        return float(arr[0]) if arr.size else default

    # ---------------------------------------------------------------- lights
    def _light_radiance(self, prim, name: str) -> tuple[np.ndarray, bool]:
        UsdLux = self.UsdLux
        api = UsdLux.LightAPI(prim)
        t = self.time
        intensity = float(_get(api.GetIntensityAttr(), t, 1.0))
        exposure = float(_get(api.GetExposureAttr(), t, 0.0))
        color = np.asarray(_get(api.GetColorAttr(), t, (1.0, 1.0, 1.0)), dtype=np.float64)
        diffuse = float(_get(api.GetDiffuseAttr(), t, 1.0))
        normalize = bool(_get(api.GetNormalizeAttr(), t, False))
        values = [intensity, exposure, diffuse, *color]
        if not all(math.isfinite(x) for x in values):
            raise ReadError(self.path, "light has non-finite intensity, exposure, colour or diffuse", name)
        if intensity < 0 or np.any(color < 0) or diffuse < 0:
            raise ReadError(self.path, f"negative light intensity/colour/diffuse (intensity "
                            f"{intensity:g}, color ({', '.join(f'{float(c):g}' for c in color)}), diffuse {diffuse:g})", name)
        if exposure > 126:
            raise ReadError(self.path, f"light exposure {exposure:g} is out of range", name)
        temp = None
        if bool(_get(api.GetEnableColorTemperatureAttr(), t, False)):
            kelvin = float(_get(api.GetColorTemperatureAttr(), t, 6500.0))
            temp = np.asarray(UsdLux.BlackbodyTemperatureAsRgb(kelvin), dtype=np.float64)
        if prim.HasAPI(UsdLux.ShapingAPI):
            shaping = UsdLux.ShapingAPI(prim)
            cone = float(_get(shaping.GetShapingConeAngleAttr(), t, 90.0))
            focus = float(_get(shaping.GetShapingFocusAttr(), t, 0.0))
            ies = _get(shaping.GetShapingIesFileAttr(), t, None)
            if cone < 90.0 or focus > 0 or (ies is not None and ies.path):
                self._unsupported(prim, "light shaping (cone, focus or IES profile) is not simulated: "
                                  "the radiosity solver models diffuse emitters only")
                return np.zeros(3), normalize
        return radiometry.light_radiance(intensity, exposure, color, diffuse=diffuse,
                                         temperature_rgb=temp), normalize

    def _unsupported(self, prim, why: str) -> None:
        name = str(prim.GetPath())
        if not self.options.skip_unsupported_lights:
            raise ReadError(self.path, f"{prim.GetTypeName() or 'light'}: {why} "
                            "(bake anyway with --skip-unsupported-lights)", name)
        self.builder.note(name, f"light skipped: {why}")

    def _light(self, prim) -> None:
        UsdLux = self.UsdLux
        name = str(prim.GetPath())
        t = self.time
        shape = None
        if prim.IsA(UsdLux.RectLight):
            light = UsdLux.RectLight(prim)
            w, h = float(_get(light.GetWidthAttr(), t, 1.0)), float(_get(light.GetHeightAttr(), t, 1.0))
            self._check_size(name, w, h)
            shape = light_shapes.rect(w, h)
        elif prim.IsA(UsdLux.DiskLight):
            r = float(_get(UsdLux.DiskLight(prim).GetRadiusAttr(), t, 0.5))
            self._check_size(name, r)
            shape = light_shapes.disk(r)
        elif prim.IsA(UsdLux.SphereLight):
            r = float(_get(UsdLux.SphereLight(prim).GetRadiusAttr(), t, 0.5))
            self._check_size(name, r)
            shape = light_shapes.sphere(r)
        elif prim.IsA(UsdLux.CylinderLight):
            light = UsdLux.CylinderLight(prim)
            ln, r = float(_get(light.GetLengthAttr(), t, 1.0)), float(_get(light.GetRadiusAttr(), t, 0.5))
            self._check_size(name, ln, r)
            shape = light_shapes.cylinder(ln, r)
        elif prim.IsA(UsdLux.DistantLight):
            self._distant(prim, name)
            return
        elif prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1):
            self._dome(prim, name)
            return
        elif prim.IsA(UsdLux.PortalLight):
            self._portal(prim, name)
            return
        else:
            self._unsupported(prim, "this light type is not supported by the radiosity solver yet")
            return
        radiance, normalize = self._light_radiance(prim, name)
        if prim.IsA(UsdLux.RectLight):
            tex = _get(UsdLux.RectLight(prim).GetTextureFileAttr(), t, None)
            if tex is not None and tex.path:
                mean = texture_mean_rgb(self._local_file(tex),
                                        scene_file=self.path, element=name)
                radiance = radiance * mean
                self.builder.note(name, "RectLight texture: its mean colour is emitted uniformly")
        pts, tris, exact_area = shape
        world = self._world(prim)
        if np.linalg.det(world[:3, :3]) < 0:
            tris = tris[:, ::-1]
        wpts = _transform(pts, world)
        tess_world = light_shapes.tessellated_area(wpts, tris)
        tess_local = light_shapes.tessellated_area(pts, tris)
        if tess_world <= 0:
            raise ReadError(self.path, "light has zero area after its transform", name)
        world_area = tess_world * exact_area / tess_local   # stage units^2, as UsdLux specifies
        exitance = radiometry.area_light_exitance(radiance, normalize=normalize, world_area_m2=world_area)
        exitance = exitance * (exact_area / tess_local)      # keep the ideal shape's power
        mid = self.builder.material(f"light:{name}", (0.0, 0.0, 0.0), exitance)
        self.builder.add_mesh(name, wpts * self.mpu, tris, mid, is_light=True)

    def _check_size(self, name: str, *sizes: float) -> None:
        if not all(math.isfinite(s) for s in sizes) or min(sizes) <= 0:
            raise ReadError(self.path, f"light size must be positive and finite, got {sizes}", name)

    def _distant(self, prim, name: str) -> None:
        UsdLux = self.UsdLux
        angle = float(_get(UsdLux.DistantLight(prim).GetAngleAttr(), self.time, 0.53))
        if not math.isfinite(angle) or angle < 0:
            raise ReadError(self.path, f"DistantLight angle must be >= 0, got {angle:g}", name)
        angle = min(angle, 179.0)
        radiance, normalize = self._light_radiance(prim, name)
        e_perp = radiometry.distant_light_irradiance(radiance, normalize=normalize, angle_deg=angle)
        world = self._world(prim)
        direction = -world[2, :3]  # emits along its local -Z
        self.builder.add_directional(name, direction, e_perp, math.radians(angle) / 2)

    def _portal(self, prim, name: str) -> None:
        """PortalLight: a width x height rectangle in its local XY plane through which the skies
        light what lies on its local -Z side (the direction it transmits light)."""
        light = self.UsdLux.PortalLight(prim)
        w = float(_get(light.GetWidthAttr(), self.time, 1.0))
        h = float(_get(light.GetHeightAttr(), self.time, 1.0))
        self._check_size(name, w, h)
        # Counter-clockwise seen from -Z: the corners' normal is the direction of transmission.
        local = np.array([[w / 2, -h / 2, 0.0], [-w / 2, -h / 2, 0.0], [-w / 2, h / 2, 0.0], [w / 2, h / 2, 0.0]])
        world = self._world(prim)
        corners = _transform(local, world)
        if np.linalg.det(world[:3, :3]) < 0:
            corners = corners[::-1]
        self.builder.add_portal(name, corners * self.mpu)

    def _dome(self, prim, name: str) -> None:
        """DomeLight / DomeLight_1: radiance = the light's radiance x its lat-long texture, in
        the dome's frame (the prim's rotation; DomeLight_1's poleAxis "Z", or "scene" on a Z-up
        stage, turns the map's +Y pole to +Z). ``normalize`` and ``guideRadius`` do not apply."""
        UsdLux = self.UsdLux
        t = self.time
        v1 = prim.IsA(UsdLux.DomeLight_1)
        dome = UsdLux.DomeLight_1(prim) if v1 else UsdLux.DomeLight(prim)
        radiance, _ = self._light_radiance(prim, name)
        fmt = str(_get(dome.GetTextureFormatAttr(), t, "automatic"))
        tex = _get(dome.GetTextureFileAttr(), t, None)
        texture = None
        if tex is not None and tex.path:
            if fmt not in ("latlong", "automatic"):
                self._unsupported(prim, f"texture {tex.path} has format {fmt!r}: only lat-long maps are "
                                  "read; convert the map to lat-long")
                return
            f = self._local_file(tex)
            if not f.is_file():
                raise ReadError(self.path, f"DomeLight texture not found: {tex.path}", name)
            try:
                px = read_image(f)
            except ReadError:
                raise ReadError(self.path, f"DomeLight texture {tex.path} cannot be read as an image", name) from None
            h, w = px.shape[:2]
            if w != 2 * h:
                self._unsupported(prim, f"texture {tex.path} is {w}x{h}: a lat-long map is twice as wide "
                                  "as high (other layouts are not read); convert the map to lat-long")
                return
            rgb = np.repeat(px[..., :1], 3, axis=2) if px.shape[2] < 3 else px[..., :3]
            if Path(f).suffix.lower() not in (".exr", ".hdr", ".pfm", ".tif", ".tiff"):
                rgb = srgb_to_linear(rgb)            # 8-bit maps are sRGB-encoded
                self.builder.note(name, f"DomeLight texture {tex.path}: 8-bit, decoded from sRGB")
            map_rgb = rgb.astype(np.float32) * radiance.astype(np.float32)[None, None, :]
            texture = str(tex.path)
        else:
            map_rgb = radiance.astype(np.float32).reshape(1, 1, 3)
        world = self._world(prim)[:3, :3].T                   # column vectors: world <- dome
        pole = str(_get(dome.GetPoleAxisAttr(), t, "scene")) if v1 else "Y"
        if pole == "Z" or (pole == "scene" and self.builder.up_axis == "Z"):
            world = world @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])   # map +Y -> +Z
        self.builder.add_sky(name, map_rgb, world, texture)

    def _mesh_light_exitance(self, prim, name: str, points_m: np.ndarray, tris: np.ndarray):
        UsdLux = self.UsdLux
        if not prim.HasAPI(UsdLux.MeshLightAPI):
            return None
        radiance, normalize = self._light_radiance(prim, name)
        area_stage = light_shapes.tessellated_area(points_m / self.mpu, tris)
        if normalize and area_stage <= 0:
            raise ReadError(self.path, "normalized mesh light has zero area", name)
        return radiometry.area_light_exitance(radiance, normalize=normalize, world_area_m2=area_stage)


def read_usd(path: Path, options: LoadOptions) -> Scene:
    from pxr import Tf

    reader = _UsdReader(Path(path), options)
    try:
        return reader.read()
    except Tf.ErrorException as exc:
        raise ReadError(path, f"invalid content ({describe_exception(exc)})") from None
    finally:
        if reader._tmpdir is not None:
            reader._tmpdir.cleanup()


register((".usd", ".usda", ".usdc", ".usdz"), "USD", reader=read_usd)
