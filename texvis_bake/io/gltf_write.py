"""glTF writer (.glb/.gltf, pygltflib): the lightmapped asset.

One node and mesh per scene object (world-space positions in meters, Y up as glTF requires: a Z-up
input is turned by -90 degrees about X), one primitive per material, attributes POSITION, NORMAL,
TEXCOORD_0 (the input's texture coordinates, when it had any) and TEXCOORD_1 (the lightmap).
Materials keep the base colour (factor and texture) and carry the lightmap through the
``MOZ_lightmap`` extension: ``{"index": lightmap texture, "texCoord": 1, "intensity": s}`` with
the 8-bit sRGB PNG lightmap and ``s = png_scale / displayWhite``, so a viewer drawing
``baseColor x lightmap x intensity`` shows the radiosity in display units (1.0 = display white).
Emission is display-referred too: ``emissiveFactor`` x ``KHR_materials_emissive_strength`` =
M / displayWhite; the exitance M in W/m^2 is kept in the material's ``extras``
(``texvis:exitance_W_m2``), which the glTF reader prefers. An alpha cut-out is ``alphaMode: MASK``
at 0.5 with the mask in the base colour texture's alpha (the colour texture, or white under the
factor, re-encoded as RGBA).

``unlit=True``: ``KHR_materials_unlit`` materials whose base colour texture (TEXCOORD_1) is the
radiosity itself (sRGB of B / displayWhite), for viewers without lightmap support (cut-outs are
not kept there: the base colour texture reads TEXCOORD_1).

In a ``.glb`` every image is embedded; a ``.gltf`` references ``<stem>.bin``, the lightmap PNG and
``<stem>_textures/`` beside it.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..bake.asset import texture_file_names
from ..outputs import atomic_path, place_file
from ..scene import y_up_rotation
from . import register
from .images import cutout_rgba, encoded_png_bytes, png_bytes

class _Buffer:
    """One binary buffer built view by view (4-byte aligned)."""

    def __init__(self, gltf):
        self.gltf = gltf
        self.chunks: list[bytes] = []
        self.size = 0

    def view(self, data: bytes, target: int | None = None) -> int:
        import pygltflib

        pad = (-self.size) % 4
        if pad:
            self.chunks.append(b"\0" * pad)
            self.size += pad
        self.gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=self.size,
                                                          byteLength=len(data), target=target))
        self.chunks.append(data)
        self.size += len(data)
        return len(self.gltf.bufferViews) - 1

    def accessor(self, array: np.ndarray, kind: str, target: int, with_bounds: bool = False) -> int:
        import pygltflib

        arr = np.ascontiguousarray(array)
        comp = pygltflib.UNSIGNED_INT if arr.dtype == np.uint32 else pygltflib.FLOAT
        view = self.view(arr.tobytes(), target)
        acc = pygltflib.Accessor(bufferView=view, componentType=comp, count=len(arr), type=kind)
        if with_bounds:
            acc.min = arr.min(axis=0).tolist()
            acc.max = arr.max(axis=0).tolist()
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def bytes(self) -> bytes:
        return b"".join(self.chunks) + b"\0" * ((-self.size) % 4)


def _image(gltf, buf: _Buffer, data: bytes, uri: str | None, mime: str, name: str) -> int:
    """A texture of image ``data`` (embedded) or ``uri`` (beside the file)."""
    import pygltflib

    if uri is None:
        gltf.images.append(pygltflib.Image(name=name, mimeType=mime, bufferView=buf.view(data)))
    else:
        gltf.images.append(pygltflib.Image(name=name, uri=uri))
    gltf.textures.append(pygltflib.Texture(source=len(gltf.images) - 1, sampler=0))
    return len(gltf.textures) - 1


def _mime(name: str) -> str:
    return "image/jpeg" if name.lower().endswith((".jpg", ".jpeg")) else "image/png"


def write_gltf(path: Path, asset, *, lightmap_png: Path, overwrite: bool = False, unlit: bool = False, **_) -> None:
    import pygltflib

    path = Path(path)
    glb = path.suffix.lower() == ".glb"
    rot = y_up_rotation(asset.up_axis)
    white = asset.display_white_w_m2
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(generator="texvis-bake", version="2.0"))
    gltf.asset.extras = {"texvis:source": str(asset.source), "texvis:displayWhite_W_m2": white,
                         "texvis:lightmap": "MOZ_lightmap: radiosity / displayWhite = baseColor * lightmap * intensity"}
    gltf.samplers.append(pygltflib.Sampler(magFilter=pygltflib.LINEAR, minFilter=pygltflib.LINEAR,
                                           wrapS=pygltflib.CLAMP_TO_EDGE, wrapT=pygltflib.CLAMP_TO_EDGE))
    gltf.samplers.append(pygltflib.Sampler(magFilter=pygltflib.LINEAR, minFilter=pygltflib.LINEAR_MIPMAP_LINEAR))
    buf = _Buffer(gltf)
    beside: list[tuple[Path, bytes]] = []

    def image(data: bytes, file_name: str) -> int:
        if glb:
            return _image(gltf, buf, data, None, _mime(file_name), file_name)
        beside.append((path.parent / file_name, data))
        return _image(gltf, buf, data, file_name, _mime(file_name), file_name)

    if unlit:
        if asset.radiosity_w_m2 is None:
            raise ValueError("unlit glTF needs the asset's radiosity image (build_asset(with_radiosity=True))")
        baked = image(png_bytes(asset.radiosity_w_m2, white), f"{path.stem}_radiosity.png")
        gltf.extensionsUsed.append("KHR_materials_unlit")
    else:
        lm_name = lightmap_png.name if glb else os.path.relpath(lightmap_png, path.parent).replace(os.sep, "/")
        if glb:
            lightmap = _image(gltf, buf, lightmap_png.read_bytes(), None, "image/png", lm_name)
        else:
            lightmap = _image(gltf, buf, b"", lm_name, "image/png", lm_name)
        gltf.extensionsUsed.append("MOZ_lightmap")
    tex_names = texture_file_names(asset)
    tex_index: dict[str, int] = {}
    emissive_used = False
    # doubleSided is a glTF material's: a material used by double-sided meshes and by meshes
    # written single-sided (both sides with their own light, see bake.sides) gets two.
    variants = sorted({(int(k), bool(md.double_sided)) for md in asset.meshes for k in np.unique(md.tri_material)})
    used = {m for m, _ in variants}
    variants = sorted(variants + [(m, False) for m in range(len(asset.material_names)) if m not in used])
    both = {m for m, d in variants if (m, not d) in variants}
    material_of = {}
    for m, two in variants:
        name = asset.material_names[m] + ("_one_sided" if m in both and not two else "")
        material_of[(m, two)] = len(gltf.materials)
        mat = pygltflib.Material(name=name, doubleSided=two)
        pbr = pygltflib.PbrMetallicRoughness(metallicFactor=0.0, roughnessFactor=1.0)
        mat.extras = {"texvis:exitance_W_m2": [float(x) for x in asset.exitance_w_m2[m]]}
        if unlit:
            pbr.baseColorFactor = [1.0, 1.0, 1.0, 1.0]
            pbr.baseColorTexture = pygltflib.TextureInfo(index=baked, texCoord=1)
            mat.extensions = {"KHR_materials_unlit": {}}
        else:
            tn = tex_names[m]
            cut = asset.cutout[m] if asset.cutout else None
            if cut is not None:
                # glTF reads a cut-out from the base colour's alpha: the colour texture (or white
                # under the factor) with the mask as alpha, alphaMode MASK at 0.5.
                key = f"cutout{m}"
                if key not in tex_index:
                    tex = asset.albedo_texture[m] if tn is not None else None
                    rgba = cutout_rgba(cut.present, None if tex is None else tex.data, tn or "image.png")
                    stem = (tn.rsplit(".", 1)[0] if tn else "material") + f"_{m}_cutout.png"
                    tex_index[key] = image(encoded_png_bytes(rgba), f"{path.stem}_textures/{stem}")
                    gltf.textures[tex_index[key]].sampler = 1
                pbr.baseColorTexture = pygltflib.TextureInfo(index=tex_index[key], texCoord=0)
                factor = asset.albedo_factor[m] if tn is not None else asset.albedo[m]
                pbr.baseColorFactor = [*map(float, np.clip(factor, 0, 1)), 1.0]
                mat.alphaMode, mat.alphaCutoff = "MASK", 0.5
            elif tn is not None:
                if tn not in tex_index:
                    tex_index[tn] = image(asset.albedo_texture[m].data, f"{path.stem}_textures/{tn}")
                    gltf.textures[tex_index[tn]].sampler = 1
                pbr.baseColorTexture = pygltflib.TextureInfo(index=tex_index[tn], texCoord=0)
                pbr.baseColorFactor = [*map(float, np.clip(asset.albedo_factor[m], 0, 1)), 1.0]
            else:
                pbr.baseColorFactor = [*map(float, asset.albedo[m]), 1.0]
            mat.extensions = {"MOZ_lightmap": {"index": lightmap, "texCoord": 1,
                                               "intensity": float(asset.png_scale_w_m2 / white)}}
            e = asset.exitance_w_m2[m] / white
            if np.any(e > 0):
                strength = float(max(e.max(), 1.0))
                mat.emissiveFactor = [float(x) for x in e / strength]
                if strength > 1.0:
                    mat.extensions["KHR_materials_emissive_strength"] = {"emissiveStrength": strength}
                    emissive_used = True
        mat.pbrMetallicRoughness = pbr
        gltf.materials.append(mat)
    if emissive_used:
        gltf.extensionsUsed.append("KHR_materials_emissive_strength")
    scene_nodes = []
    for md in asset.meshes:
        pos = (md.positions @ rot.T).astype(np.float32)
        attrs = pygltflib.Attributes(
            POSITION=buf.accessor(pos, "VEC3", pygltflib.ARRAY_BUFFER, with_bounds=True),
            NORMAL=buf.accessor((md.normals @ rot.T).astype(np.float32), "VEC3", pygltflib.ARRAY_BUFFER))
        flip = np.array([1.0, -1.0], dtype=np.float32)
        if md.uv0 is not None:
            attrs.TEXCOORD_0 = buf.accessor((md.uv0 * flip + [0, 1]).astype(np.float32), "VEC2", pygltflib.ARRAY_BUFFER)
        attrs.TEXCOORD_1 = buf.accessor((md.uv1 * flip + [0, 1]).astype(np.float32), "VEC2", pygltflib.ARRAY_BUFFER)
        prims = []
        for k in np.unique(md.tri_material):
            idx = md.triangles[md.tri_material == k].reshape(-1).astype(np.uint32)
            prims.append(pygltflib.Primitive(attributes=attrs, material=material_of[(int(k), bool(md.double_sided))],
                                             mode=pygltflib.TRIANGLES,
                                             indices=buf.accessor(idx, "SCALAR", pygltflib.ELEMENT_ARRAY_BUFFER)))
        gltf.meshes.append(pygltflib.Mesh(name=md.name, primitives=prims))
        gltf.nodes.append(pygltflib.Node(name=md.name, mesh=len(gltf.meshes) - 1))
        scene_nodes.append(len(gltf.nodes) - 1)
    for cam in asset.cameras:
        m = np.array(cam.world_from_camera, dtype=np.float64).copy()
        m[:3, :] = rot @ m[:3, :]
        gltf.cameras.append(pygltflib.Camera(name=cam.name, type="perspective", perspective=pygltflib.Perspective(
            yfov=float(cam.yfov_rad), aspectRatio=float(cam.aspect), znear=float(max(cam.near_m, 1e-6)),
            zfar=float(cam.far_m))))
        gltf.nodes.append(pygltflib.Node(name=cam.name, camera=len(gltf.cameras) - 1,
                                         matrix=[float(x) for x in m.T.reshape(-1)]))
        scene_nodes.append(len(gltf.nodes) - 1)
    gltf.scenes.append(pygltflib.Scene(nodes=scene_nodes))
    gltf.scene = 0
    data = buf.bytes()
    with atomic_path(path, overwrite) as tmp:
        if glb:
            gltf.buffers.append(pygltflib.Buffer(byteLength=len(data)))
            gltf.set_binary_blob(data)
            gltf.save_binary(str(tmp))
        else:
            bin_path = path.with_suffix(".bin")
            gltf.buffers.append(pygltflib.Buffer(byteLength=len(data), uri=bin_path.name))
            beside.append((bin_path, data))
            for dest, content in beside:
                if content:
                    place_file(content, dest, overwrite)
            gltf.save_json(str(tmp))


register((".gltf", ".glb"), "glTF", writer=write_gltf)
