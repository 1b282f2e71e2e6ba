"""glTF 2.0 (.gltf/.glb): read into a Scene.

Node transforms (matrix or TRS) of the default scene; triangle primitives (strips and fans are
converted, points and lines are reported); ``baseColorFactor`` x mean of ``baseColorTexture`` as
albedo, times ``1 - metallic`` (metallicFactor x mean of the metallicRoughness texture's blue
channel) for the diffuse reflectance; ``emissiveFactor`` x mean ``emissiveTexture`` x
``KHR_materials_emissive_strength`` as emitted radiance; ``KHR_lights_punctual`` directional
(lux) and point (candela, as a small sphere) lights. glTF is meters and +Y up.
"""
from __future__ import annotations

import base64
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .. import radiometry
from ..config import LoadOptions
from ..errors import ReadError
from ..scene import Scene, SceneBuilder
from . import MALFORMED, describe_exception, light_shapes, register
from .textures import cutout_constant, cutout_from_texture, texture_mean_rgb, texture_mean_rgb_where

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
              5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
POINT_LIGHT_RADIUS_FRACTION = 2e-3  # of the scene diagonal


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = (float(c) for c in q)
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class _GltfReader:
    def __init__(self, path: Path, options: LoadOptions):
        import pygltflib

        self.path = path
        self.options = options
        try:
            if path.suffix.lower() == ".glb":
                self.gltf = pygltflib.GLTF2().load_binary(str(path))
            else:
                self.gltf = pygltflib.GLTF2().load_json(str(path))
        except Exception as exc:  # pygltflib raises many kinds on bad input
            raise ReadError(path, f"not a readable glTF file ({type(exc).__name__}: "
                            f"{str(exc).splitlines()[0][:160] if str(exc) else 'parse error'})") from None
        if self.gltf is None:
            raise ReadError(path, "not a readable glTF file")
        self.builder = SceneBuilder(str(path))
        self.builder.up_axis = "Y"
        self.mpu = float(options.meters_per_unit or 1.0)
        self.builder.meters_per_unit = self.mpu
        self._buffers: dict[int, bytes] = {}
        self._materials: dict[int, int] = {}
        self._point_lights: list[tuple[str, np.ndarray, np.ndarray]] = []
        self._tmpdir: tempfile.TemporaryDirectory | None = None

    # ---------------------------------------------------------------- buffers
    def _uri_bytes(self, uri: str, what: str) -> bytes:
        if uri.startswith("data:"):
            try:
                return base64.b64decode(uri.split(",", 1)[1])
            except Exception:
                raise ReadError(self.path, f"{what}: malformed data URI") from None
        from urllib.parse import unquote

        f = self.path.parent / unquote(uri)
        if not f.is_file():
            raise ReadError(self.path, f"{what}: file not found: {f}")
        return f.read_bytes()

    def _buffer(self, i: int) -> bytes:
        if i not in self._buffers:
            if i < 0 or i >= len(self.gltf.buffers):
                raise ReadError(self.path, f"buffer {i} does not exist")
            buf = self.gltf.buffers[i]
            data = self.gltf.binary_blob() if buf.uri is None else self._uri_bytes(buf.uri, f"buffer {i}")
            if data is None or len(data) < (buf.byteLength or 0):
                raise ReadError(self.path, f"buffer {i} is truncated ({0 if data is None else len(data)} "
                                f"of {buf.byteLength} bytes)")
            self._buffers[i] = data
        return self._buffers[i]

    def _view_bytes(self, view_index: int) -> tuple[bytes, int, int | None]:
        views = self.gltf.bufferViews
        if view_index is None or view_index < 0 or view_index >= len(views):
            raise ReadError(self.path, f"bufferView {view_index} does not exist")
        v = views[view_index]
        data = self._buffer(v.buffer)
        start = v.byteOffset or 0
        if start + v.byteLength > len(data):
            raise ReadError(self.path, f"bufferView {view_index} runs past the end of its buffer")
        return data[start:start + v.byteLength], v.byteLength, v.byteStride

    def accessor(self, index: int) -> np.ndarray:
        """(count, ncomp) array of accessor ``index`` (normalized integers mapped to [0,1]/[-1,1])."""
        accs = self.gltf.accessors
        if index is None or index < 0 or index >= len(accs):
            raise ReadError(self.path, f"accessor {index} does not exist")
        a = accs[index]
        dtype = _COMPONENT.get(a.componentType)
        ncomp = _NCOMP.get(a.type)
        if dtype is None or ncomp is None:
            raise ReadError(self.path, f"accessor {index}: unsupported componentType/type")
        itemsize = np.dtype(dtype).itemsize
        if a.bufferView is None:
            out = np.zeros((a.count, ncomp), dtype=dtype)
        else:
            data, length, stride = self._view_bytes(a.bufferView)
            stride = stride or itemsize * ncomp
            off = a.byteOffset or 0
            need = off + (a.count - 1) * stride + itemsize * ncomp if a.count else 0
            if need > length:
                raise ReadError(self.path, f"accessor {index} reads past the end of its bufferView")
            raw = np.frombuffer(data, dtype=np.uint8)
            rows = np.lib.stride_tricks.as_strided(raw[off:], shape=(a.count, itemsize * ncomp),
                                                   strides=(stride, 1)) if a.count else raw[:0].reshape(0, itemsize * ncomp)
            out = np.ascontiguousarray(rows).view(dtype).reshape(a.count, ncomp).copy()
        if a.sparse is not None and a.sparse.count:
            sp = a.sparse
            idx_dtype = _COMPONENT[sp.indices.componentType]
            idata, _, _ = self._view_bytes(sp.indices.bufferView)
            ind = np.frombuffer(idata, dtype=idx_dtype, count=sp.count, offset=sp.indices.byteOffset or 0)
            vdata, _, _ = self._view_bytes(sp.values.bufferView)
            vals = np.frombuffer(vdata, dtype=dtype, count=sp.count * ncomp,
                                 offset=sp.values.byteOffset or 0).reshape(sp.count, ncomp)
            if len(ind) and ind.max() >= a.count:
                raise ReadError(self.path, f"accessor {index}: sparse index out of range")
            out[ind.astype(np.int64)] = vals
        if a.normalized and dtype is not np.float32:
            info = np.iinfo(dtype)
            res = out.astype(np.float64) / info.max
            return np.maximum(res, -1.0)
        return out.astype(np.float64) if dtype is np.float32 else out

    # ---------------------------------------------------------------- images
    def _image_file(self, tex_index: int, what: str) -> Path:
        tex = self.gltf.textures[tex_index] if 0 <= tex_index < len(self.gltf.textures) else None
        if tex is None or tex.source is None or tex.source >= len(self.gltf.images):
            raise ReadError(self.path, f"{what}: texture {tex_index} has no image")
        img = self.gltf.images[tex.source]
        if img.uri and not img.uri.startswith("data:"):
            from urllib.parse import unquote

            return self.path.parent / unquote(img.uri)
        data = self._uri_bytes(img.uri, what) if img.uri else self._view_bytes(img.bufferView)[0]
        if self._tmpdir is None:
            self._tmpdir = tempfile.TemporaryDirectory(prefix="texvis-gltf-")
        ext = {"image/png": ".png", "image/jpeg": ".jpg"}.get(img.mimeType or "", ".img")
        f = Path(self._tmpdir.name) / f"image{tex.source}{ext}"
        if not f.exists():
            f.write_bytes(data)
        return f

    def _texture(self, info, what: str):
        """The image of texture info ``info`` as a :class:`Texture` (its encoded bytes)."""
        from ..scene import Texture

        f = self._image_file(info.index, what)
        if not f.is_file():
            raise ReadError(self.path, f"{what}: image file not found: {f}")
        return Texture(f.name, f.read_bytes(), "sRGB")

    def _texture_mean(self, info, what: str, colorspace: str) -> np.ndarray:
        return texture_mean_rgb(self._image_file(info.index, what), scene_file=self.path,
                                element=what, colorspace=colorspace)

    # ---------------------------------------------------------------- materials
    def _material(self, index: int | None) -> int:
        if index is None:
            return self.builder.material("<default>", np.full(3, self.options.default_reflectance))
        if index in self._materials:
            return self._materials[index]
        if index < 0 or index >= len(self.gltf.materials):
            raise ReadError(self.path, f"material {index} does not exist")
        m = self.gltf.materials[index]
        name = f"material {index} ({m.name})" if m.name else f"material {index}"
        pbr = m.pbrMetallicRoughness
        base = np.ones(3)
        metallic = 1.0
        texture, factor = None, None
        cutout = self._cutout(m, pbr, name)
        if pbr is not None:
            if pbr.baseColorFactor is not None:
                base = np.asarray(pbr.baseColorFactor[:3], dtype=np.float64)
            if pbr.baseColorTexture is not None:
                if (pbr.baseColorTexture.texCoord or 0) == 0:
                    texture, factor = self._texture(pbr.baseColorTexture, name), base.copy()
                if cutout is not None and cutout.present.size > 1:   # the colour of the solid texels only
                    base = base * texture_mean_rgb_where(self._image_file(pbr.baseColorTexture.index, name),
                                                         cutout.present, scene_file=self.path, element=name,
                                                         colorspace="sRGB")
                else:
                    base = base * self._texture_mean(pbr.baseColorTexture, name, "sRGB")
            metallic = 1.0 if pbr.metallicFactor is None else float(pbr.metallicFactor)
            if pbr.metallicRoughnessTexture is not None and metallic > 0:
                metallic *= float(self._texture_mean(pbr.metallicRoughnessTexture, name, "raw")[2])
        if metallic > 0:
            self.builder.note(name, f"metallic {metallic:.3g}: diffuse reflectance scaled by {1 - metallic:.3g}")
        rho = base * (1.0 - min(max(metallic, 0.0), 1.0))
        emissive = np.asarray(m.emissiveFactor or (0, 0, 0), dtype=np.float64)
        if m.emissiveTexture is not None and np.any(emissive > 0):
            emissive = emissive * self._texture_mean(m.emissiveTexture, name, "sRGB")
        ext = (m.extensions or {}).get("KHR_materials_emissive_strength")
        if ext:
            emissive = emissive * float(ext.get("emissiveStrength", 1.0))
        exitance = radiometry.exitance_from_radiance(emissive)
        kept = (m.extras or {}).get("texvis:exitance_W_m2") if isinstance(m.extras, dict) else None
        if kept is not None:      # a texvis-bake output: its emission is display-referred, M kept here
            try:
                exitance = np.asarray(kept, dtype=np.float64).reshape(3)
            except (TypeError, ValueError):
                raise ReadError(self.path, "extras texvis:exitance_W_m2 is not 3 numbers", name) from None
        keep = 1.0 - min(max(metallic, 0.0), 1.0)
        mid = self.builder.material(name, rho, exitance, cutout=cutout,
                                    albedo_texture=texture, albedo_factor=None if factor is None else factor * keep)
        self._materials[index] = mid
        return mid

    def _cutout(self, m, pbr, name: str):
        """alphaMode MASK: present where baseColorFactor.a x baseColorTexture.a >= alphaCutoff
        (default 0.5); BLEND (or a factor alpha < 1 under OPAQUE, which glTF ignores) is
        translucency, recorded and treated as opaque."""
        alpha = 1.0
        if pbr is not None and pbr.baseColorFactor is not None and len(pbr.baseColorFactor) > 3:
            alpha = float(pbr.baseColorFactor[3])
        mode = m.alphaMode or "OPAQUE"
        if mode == "BLEND":
            self.builder.translucent_material(name, alpha)
            return None
        if mode != "MASK":
            return None
        cutoff = 0.5 if m.alphaCutoff is None else float(m.alphaCutoff)
        info = pbr.baseColorTexture if pbr is not None else None
        if info is None:
            return cutout_constant(alpha, cutoff) if alpha < cutoff else None
        if (info.texCoord or 0) != 0:
            self.builder.note(name, "alpha mask on TEXCOORD_1 is not read (the surface is baked opaque)")
            return None
        return cutout_from_texture(self._image_file(info.index, name), "a", cutoff, scene_file=self.path,
                                   element=name, factor=alpha)

    # ---------------------------------------------------------------- nodes
    def _local(self, node) -> np.ndarray:
        if node.matrix is not None and len(node.matrix) == 16:
            return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T  # column-major
        m = np.eye(4)
        s = np.asarray(node.scale if node.scale is not None else (1, 1, 1), dtype=np.float64)
        r = _quat_matrix(node.rotation) if node.rotation is not None else np.eye(3)
        m[:3, :3] = r * s[None, :]
        if node.translation is not None:
            m[:3, 3] = node.translation
        return m

    def read(self) -> Scene:
        g = self.gltf
        try:
            scene_index = g.scene if g.scene is not None else 0
            roots = g.scenes[scene_index].nodes if g.scenes else list(range(len(g.nodes)))
            stack = [(int(n), np.eye(4), (int(n),)) for n in reversed(roots or [])]
            while stack:
                ni, parent, chain = stack.pop()
                if ni < 0 or ni >= len(g.nodes):
                    raise ReadError(self.path, f"node {ni} does not exist")
                node = g.nodes[ni]
                try:
                    world = self._node(node, ni, parent)
                except ReadError:
                    raise
                except MALFORMED as exc:
                    raise ReadError(self.path, f"invalid value ({describe_exception(exc)})",
                                    self._node_name(ni)) from None
                for c in reversed(node.children or []):
                    if int(c) in chain:
                        raise ReadError(self.path, "node hierarchy has a cycle", self._node_name(ni))
                    stack.append((int(c), world, chain + (int(c),)))
            self._add_point_lights()
            scene = self.builder.build(self.options.coincident)
        finally:
            if self._tmpdir is not None:
                self._tmpdir.cleanup()
        if scene.n_triangles == 0:
            raise ReadError(self.path, "the file holds no triangles to bake")
        return scene

    def _node(self, node, ni: int, parent: np.ndarray) -> np.ndarray:
        """Read one node's mesh, camera and light; returns its world matrix."""
        world = parent @ self._local(node)
        if not np.all(np.isfinite(world)):
            raise ReadError(self.path, "non-finite node transform", self._node_name(ni))
        if node.mesh is not None:
            self._mesh(int(node.mesh), world, self._node_name(ni))
        if node.camera is not None:
            self._camera(int(node.camera), world, self._node_name(ni))
        light = (node.extensions or {}).get("KHR_lights_punctual")
        if light is not None:
            self._light(int(light.get("light", -1)), world, self._node_name(ni))
        return world

    def _camera(self, ci: int, world: np.ndarray, name: str) -> None:
        from ..scene import Camera

        if ci < 0 or ci >= len(self.gltf.cameras):
            raise ReadError(self.path, f"camera {ci} does not exist", name)
        cam = self.gltf.cameras[ci]
        if cam.type != "perspective" or cam.perspective is None:
            self.builder.note(name, "orthographic camera ignored")
            return
        p = cam.perspective
        m = world.copy()
        m[:3, 3] *= self.mpu
        self.builder.add_camera(Camera(cam.name or name, m, float(p.yfov), float(p.aspectRatio or 1.0),
                                       float(p.znear or 0.01) * self.mpu, float(p.zfar or 1e4) * self.mpu))

    def _node_name(self, ni: int) -> str:
        n = self.gltf.nodes[ni].name
        return f"node {ni} ({n})" if n else f"node {ni}"

    def _mesh(self, mesh_index: int, world: np.ndarray, name: str) -> None:
        if mesh_index < 0 or mesh_index >= len(self.gltf.meshes):
            raise ReadError(self.path, f"mesh {mesh_index} does not exist", name)
        mesh = self.gltf.meshes[mesh_index]
        flip = np.linalg.det(world[:3, :3]) < 0
        for pi, prim in enumerate(mesh.primitives):
            pname = f"{name}/mesh {mesh_index}/primitive {pi}"
            mode = 4 if prim.mode is None else prim.mode
            if mode not in (4, 5, 6):
                self.builder.note(pname, "points/lines primitive not baked")
                continue
            pos_index = getattr(prim.attributes, "POSITION", None)
            if pos_index is None:
                raise ReadError(self.path, "primitive without POSITION", pname)
            pos = self.accessor(pos_index)[:, :3].astype(np.float64)
            if not np.all(np.isfinite(pos)):
                raise ReadError(self.path, "non-finite (NaN or infinite) POSITION values", pname)
            idx = (self.accessor(prim.indices).reshape(-1).astype(np.int64)
                   if prim.indices is not None else np.arange(len(pos)))
            if len(idx) and (idx.min() < 0 or idx.max() >= len(pos)):
                raise ReadError(self.path, f"index {int(idx.max())} out of range ({len(pos)} vertices)", pname)
            if mode == 4:
                tris = idx[: len(idx) // 3 * 3].reshape(-1, 3)
            elif mode == 5:  # strip: alternate winding
                k = np.arange(max(len(idx) - 2, 0))
                a, b, c = idx[k], idx[k + 1], idx[k + 2]
                odd = (k % 2) == 1
                tris = np.stack([a, np.where(odd, c, b), np.where(odd, b, c)], axis=1)
            else:  # fan
                k = np.arange(1, max(len(idx) - 1, 1))
                tris = np.stack([np.full(len(k), idx[0]), idx[k], idx[k + 1]], axis=1) if len(idx) >= 3 \
                    else np.zeros((0, 3), np.int64)
            if flip:
                tris = tris[:, ::-1]
            uvs = []
            for attr in ("TEXCOORD_0", "TEXCOORD_1"):
                ti = getattr(prim.attributes, attr, None)
                uv = None
                if ti is not None:
                    uv = self.accessor(ti)[:, :2].astype(np.float64)
                    if len(uv) != len(pos):
                        raise ReadError(self.path, f"{attr} has {len(uv)} values for {len(pos)} vertices", pname)
                    uv = uv[tris] * np.array([1.0, -1.0]) + np.array([0.0, 1.0])    # glTF v down -> st
                uvs.append(uv)
            wpos = (pos @ world[:3, :3].T + world[:3, 3]) * self.mpu
            mid = self._material(prim.material)
            ds = bool(self.gltf.materials[prim.material].doubleSided) if prim.material is not None else False
            if self.options.double_sided != "auto":
                ds = self.options.double_sided == "always"
            is_light = bool(np.any(self.builder.material_exitance_of([mid]) > 0))
            self.builder.add_mesh(pname, wpos, tris, mid, double_sided=ds, is_light=is_light,
                                  uv0=uvs[0], uv1=uvs[1])

    def _light(self, li: int, world: np.ndarray, name: str) -> None:
        ext = (self.gltf.extensions or {}).get("KHR_lights_punctual") or {}
        lights = ext.get("lights") or []
        if li < 0 or li >= len(lights):
            raise ReadError(self.path, f"KHR_lights_punctual light {li} does not exist", name)
        L = lights[li]
        lname = f"{name}/light {li}" + (f" ({L['name']})" if L.get("name") else "")
        color = np.asarray(L.get("color", (1, 1, 1)), dtype=np.float64)
        intensity = float(L.get("intensity", 1.0))
        if not (math.isfinite(intensity) and np.all(np.isfinite(color))) or intensity < 0 or np.any(color < 0):
            raise ReadError(self.path, f"invalid light intensity {intensity!r} / color", lname)
        kind = L.get("type")
        if kind == "directional":
            direction = -world[:3, 2]
            self.builder.add_directional(lname, direction, color * intensity, 0.0)
        elif kind == "point":
            self._point_lights.append((lname, world[:3, 3] * self.mpu, color * intensity))
        elif kind == "spot":
            if not self.options.skip_unsupported_lights:
                raise ReadError(self.path, "spot lights are not supported by the radiosity solver "
                                "(diffuse emitters only); bake anyway with --skip-unsupported-lights", lname)
            self.builder.note(lname, "spot light skipped (not supported)")
        else:
            raise ReadError(self.path, f"unknown light type {kind!r}", lname)

    def _add_point_lights(self) -> None:
        if not self._point_lights:
            return
        allp = np.vstack([self.builder.all_positions(), np.array([c for _, c, _ in self._point_lights])])
        diag = float(np.linalg.norm(allp.max(0) - allp.min(0))) or 1.0
        r = max(diag * POINT_LIGHT_RADIUS_FRACTION, 1e-4)
        for lname, centre, intensity in self._point_lights:
            pts, tris, exact = light_shapes.sphere(r)
            exitance = radiometry.point_light_sphere_exitance(intensity, r)
            exitance = exitance * exact / light_shapes.tessellated_area(pts, tris)
            mid = self.builder.material(f"light:{lname}", (0, 0, 0), exitance)
            self.builder.add_mesh(lname, pts + centre, tris, mid, is_light=True)
            self.builder.note(lname, f"point light baked as a sphere of radius {r:.3g} m")


def read_gltf(path: Path, options: LoadOptions) -> Scene:
    return _GltfReader(Path(path), options).read()


os.environ.setdefault("PYGLTFLIB_QUIET", "1")
register((".gltf", ".glb"), "glTF", reader=read_gltf)


def gltf_document(path: str | Path):
    """(the pygltflib document, ``image_bytes(texture_index) -> (bytes, file name)``) of a glTF
    file, loaded once (for readers of texvis-bake's extensions, such as the preview)."""
    reader = _GltfReader(Path(path), LoadOptions())

    def image_bytes(texture_index: int) -> tuple[bytes, str]:
        try:
            f = reader._image_file(int(texture_index), f"texture {texture_index}")
            if not f.is_file():
                raise ReadError(path, f"texture {texture_index}: image file not found: {f}")
            return f.read_bytes(), f.name
        finally:
            if reader._tmpdir is not None:        # embedded images are extracted to a temp dir
                reader._tmpdir.cleanup()
                reader._tmpdir = None

    return reader.gltf, image_bytes
