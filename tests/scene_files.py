"""Small scene files written on the fly for loader tests (one per format)."""
from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np


def write_png(path: Path, rgb: tuple[int, int, int], size: int = 4) -> Path:
    import OpenImageIO as oiio

    px = np.zeros((size, size, 3), dtype=np.uint8)
    px[:] = rgb
    buf = oiio.ImageBuf(oiio.ImageSpec(size, size, 3, oiio.UINT8))
    buf.set_pixels(oiio.ROI(0, size, 0, size), px)
    buf.write(str(path))
    return path


def write_usd(path: Path, *, nan: bool = False, dome: bool = False) -> Path:
    """A centimetre, Z-up stage exercising xforms, instancing, subsets, materials and lights."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())

    def material(name, diffuse=None, emissive=None, texture=None):
        mat = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
        sh = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/pbr")
        sh.CreateIdAttr("UsdPreviewSurface")
        if diffuse is not None:
            sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
        if emissive is not None:
            sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
        if texture is not None:
            tex = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/tex")
            tex.CreateIdAttr("UsdUVTexture")
            tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
            tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
            out = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
            sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(out)
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        return mat

    grey = material("grey", diffuse=(0.5, 0.5, 0.5))
    red = material("red", diffuse=(0.8, 0.1, 0.1))
    glow = material("glow", emissive=(2.0, 2.0, 2.0))
    write_png(path.parent / "tex.png", (51, 102, 204))
    textured = material("textured", texture="./tex.png")

    # A 100 x 100 cm floor of two quads, translated 10 cm and bound to two materials by subset.
    floor = UsdGeom.Mesh.Define(stage, "/World/floor")
    pts = [(-50, -50, 0), (0, -50, 0), (50, -50, 0), (-50, 50, 0), (0, 50, 0), (50, 50, 0)]
    if nan:
        pts[2] = (float("nan"), 0, 0)
    floor.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
    floor.CreateFaceVertexCountsAttr([4, 4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 4, 3, 1, 2, 5, 4])
    UsdGeom.Xformable(floor).AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    UsdShade.MaterialBindingAPI.Apply(floor.GetPrim()).Bind(grey)
    subset = UsdShade.MaterialBindingAPI(floor).CreateMaterialBindSubset("right", [1])
    UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(red)

    # A prototype quad instanced twice (native instancing), 2x scaled.
    proto = UsdGeom.Xform.Define(stage, "/World/Proto")
    q = UsdGeom.Mesh.Define(stage, "/World/Proto/quad")
    q.CreatePointsAttr([Gf.Vec3f(0, 0, 0), Gf.Vec3f(10, 0, 0), Gf.Vec3f(10, 10, 0), Gf.Vec3f(0, 10, 0)])
    q.CreateFaceVertexCountsAttr([4])
    q.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    UsdShade.MaterialBindingAPI.Apply(q.GetPrim()).Bind(textured)
    proto.GetPrim().SetSpecifier(Sdf.SpecifierClass)
    for i, x in enumerate((-30.0, 30.0)):
        inst = UsdGeom.Xform.Define(stage, f"/World/inst{i}")
        inst.GetPrim().GetReferences().AddInternalReference("/World/Proto")
        inst.GetPrim().SetInstanceable(True)
        inst.AddTranslateOp().Set(Gf.Vec3d(x, 0, 30))
        inst.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))

    # An emissive panel facing down, a MeshLightAPI panel and four UsdLux lights.
    panel = UsdGeom.Mesh.Define(stage, "/World/panel")
    panel.CreatePointsAttr([Gf.Vec3f(-5, -5, 80), Gf.Vec3f(-5, 5, 80), Gf.Vec3f(5, 5, 80), Gf.Vec3f(5, -5, 80)])
    panel.CreateFaceVertexCountsAttr([4])
    panel.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    UsdShade.MaterialBindingAPI.Apply(panel.GetPrim()).Bind(glow)
    ml = UsdGeom.Mesh.Define(stage, "/World/meshlight")
    ml.CreatePointsAttr([Gf.Vec3f(20, -5, 80), Gf.Vec3f(20, 5, 80), Gf.Vec3f(30, 5, 80), Gf.Vec3f(30, -5, 80)])
    ml.CreateFaceVertexCountsAttr([4])
    ml.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mlapi = UsdLux.MeshLightAPI.Apply(ml.GetPrim())
    UsdLux.LightAPI(ml.GetPrim()).CreateIntensityAttr(3.0)
    del mlapi
    rect = UsdLux.RectLight.Define(stage, "/World/rect")
    rect.CreateWidthAttr(20.0)
    rect.CreateHeightAttr(10.0)
    rect.CreateIntensityAttr(4.0)
    rect.CreateExposureAttr(1.0)
    rect.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    rect.CreateNormalizeAttr(True)
    UsdGeom.Xformable(rect).AddTranslateOp().Set(Gf.Vec3d(0, 0, 90))
    disk = UsdLux.DiskLight.Define(stage, "/World/disk")
    disk.CreateRadiusAttr(5.0)
    disk.CreateIntensityAttr(1.0)
    UsdGeom.Xformable(disk).AddTranslateOp().Set(Gf.Vec3d(-30, -30, 90))
    sphere = UsdLux.SphereLight.Define(stage, "/World/bulb")
    sphere.CreateRadiusAttr(2.0)
    sphere.CreateIntensityAttr(10.0)
    UsdGeom.Xformable(sphere).AddTranslateOp().Set(Gf.Vec3d(30, 30, 60))
    sun = UsdLux.DistantLight.Define(stage, "/World/sun")
    sun.CreateAngleAttr(1.0)
    sun.CreateIntensityAttr(1000.0)
    sun.CreateNormalizeAttr(True)
    if dome:      # a layout the reader does not take (mirrored ball)
        d = UsdLux.DomeLight.Define(stage, "/World/dome")
        d.CreateTextureFileAttr(Sdf.AssetPath("./probe.exr"))
        d.CreateTextureFormatAttr("mirroredBall")
    stage.GetRootLayer().Save()
    return path


def write_obj(path: Path, *, nan: bool = False) -> Path:
    write_png(path.parent / "wood.png", (255, 255, 255))
    (path.with_suffix(".mtl")).write_text(
        "newmtl floor\nKd 0.6 0.6 0.6\n"
        "newmtl lamp\nKd 0.0 0.0 0.0\nKe 5 4 3\n"
        "newmtl wood\nKd 0.5 0.25 0.125\nmap_Kd -s 1 1 1 wood.png\n")
    v2 = "nan 0 1" if nan else "1 0 1"
    path.write_text(
        f"mtllib {path.with_suffix('.mtl').name}\n"
        "o floor\nusemtl floor\n"
        f"v -1 0 -1\nv 1 0 -1\nv {v2}\nv -1 0 1\n"
        "f 1 4 3 2\n"                            # counter-clockwise seen from +y
        "g lamp\nusemtl lamp\n"
        "v -0.1\t2 -0.1\nv 0.1 2 -0.1\nv 0.1 2 0.1\nv -0.1 2 0.1\n"
        "f -4/1/1 -3/2/1 -2/3/1 -1/4/1\n"       # relative indices, faces down
        "g box\nusemtl wood\n"
        "v 0 0.5 0\nv 0.5 0.5 0\nv 0.5 0.5 0.5\n"
        "f 9 11 10\n")
    return path


def write_gltf(path: Path, *, binary: bool = False, nan: bool = False) -> Path:
    """A 2 m floor (node scaled 2x, moved up 1 m), an emissive quad, a sun and a point light."""
    pos = np.array([[-0.5, 0, -0.5], [0.5, 0, -0.5], [0.5, 0, 0.5], [-0.5, 0, 0.5]], dtype=np.float32)
    if nan:
        pos[1, 0] = np.nan
    idx = np.array([0, 2, 1, 0, 3, 2], dtype=np.uint16)      # +y facing
    lamp = np.array([[-0.1, 2, -0.1], [0.1, 2, -0.1], [0.1, 2, 0.1], [-0.1, 2, 0.1]], dtype=np.float32)
    lamp_idx = np.array([0, 1, 2, 0, 2, 3], dtype=np.uint16)  # -y facing
    blob = pos.tobytes() + idx.tobytes() + lamp.tobytes() + lamp_idx.tobytes()
    views = [(0, 48), (48, 12), (60, 48), (108, 12)]
    gltf = {
        "asset": {"version": "2.0"},
        "extensionsUsed": ["KHR_lights_punctual", "KHR_materials_emissive_strength"],
        "extensions": {"KHR_lights_punctual": {"lights": [
            {"type": "directional", "intensity": 100.0, "color": [1, 0.5, 0.5]},
            {"type": "point", "intensity": 10.0}]}},
        "scene": 0,
        "scenes": [{"nodes": [0, 1, 2, 3]}],
        "nodes": [
            {"mesh": 0, "scale": [2, 2, 2], "translation": [0, 1, 0]},
            {"mesh": 1},
            {"extensions": {"KHR_lights_punctual": {"light": 0}},
             "rotation": [-0.7071068, 0, 0, 0.7071068]},            # -z rotated to -y: sun overhead
            {"extensions": {"KHR_lights_punctual": {"light": 1}}, "translation": [0, 3, 0]},
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "material": 0}]},
                   {"primitives": [{"attributes": {"POSITION": 2}, "indices": 3, "material": 1}]}],
        "materials": [
            {"pbrMetallicRoughness": {"baseColorFactor": [0.4, 0.5, 0.6, 1], "metallicFactor": 0.25}},
            {"emissiveFactor": [1, 1, 1], "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 5.0}},
             "pbrMetallicRoughness": {"baseColorFactor": [0, 0, 0, 1], "metallicFactor": 0}},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
             "min": [-0.5, 0, -0.5], "max": [0.5, 0, 0.5]},
            {"bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR"},
            {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC3",
             "min": [-0.1, 2, -0.1], "max": [0.1, 2, 0.1]},
            {"bufferView": 3, "componentType": 5123, "count": 6, "type": "SCALAR"},
        ],
        "bufferViews": [{"buffer": 0, "byteOffset": o, "byteLength": n} for o, n in views],
        "buffers": [{"byteLength": len(blob)}],
    }
    if not binary:
        gltf["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
        path.write_text(json.dumps(gltf))
        return path
    js = json.dumps(gltf).encode()
    js += b" " * ((4 - len(js) % 4) % 4)
    bin_ = blob + b"\0" * ((4 - len(blob) % 4) % 4)
    out = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(js) + 8 + len(bin_))
    out += struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(bin_), 0x004E4942) + bin_
    path.write_bytes(out)
    return path


def write_textured_room(path: Path, *, with_st1: bool = False, box: bool = True) -> Path:
    """Meters, Y up: a 2 m floor with a checker texture (faceVarying st), a grey box on it
    (no UVs), a RectLight above and a camera. ``with_st1``: the floor also has a second UV set."""
    import OpenImageIO as oiio
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    checker = np.zeros((8, 8, 3), dtype=np.uint8)
    checker[(np.add.outer(np.arange(8), np.arange(8)) % 2) == 0] = (200, 180, 60)
    checker[(np.add.outer(np.arange(8), np.arange(8)) % 2) == 1] = (40, 90, 200)
    buf = oiio.ImageBuf(oiio.ImageSpec(8, 8, 3, oiio.UINT8))
    buf.set_pixels(oiio.ROI(0, 8, 0, 8), checker)
    buf.write(str(path.parent / "checker.png"))

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    mat = UsdShade.Material.Define(stage, "/World/Looks/checker")
    sh = UsdShade.Shader.Define(stage, "/World/Looks/checker/pbr")
    sh.CreateIdAttr("UsdPreviewSurface")
    rd = UsdShade.Shader.Define(stage, "/World/Looks/checker/st")
    rd.CreateIdAttr("UsdPrimvarReader_float2")
    rd.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    tex = UsdShade.Shader.Define(stage, "/World/Looks/checker/tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./checker.png")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(rd.CreateOutput("result", Sdf.ValueTypeNames.Float2))
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    grey = UsdShade.Material.Define(stage, "/World/Looks/grey")
    gs = UsdShade.Shader.Define(stage, "/World/Looks/grey/pbr")
    gs.CreateIdAttr("UsdPreviewSurface")
    gs.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.6, 0.6, 0.6))
    grey.CreateSurfaceOutput().ConnectToSource(gs.ConnectableAPI(), "surface")

    floor = UsdGeom.Mesh.Define(stage, "/World/floor")
    floor.CreatePointsAttr([Gf.Vec3f(-1, 0, -1), Gf.Vec3f(1, 0, -1), Gf.Vec3f(1, 0, 1), Gf.Vec3f(-1, 0, 1),
                            Gf.Vec3f(0, 0, -1), Gf.Vec3f(0, 0, 1)])
    floor.CreateFaceVertexCountsAttr([4, 4])
    floor.CreateFaceVertexIndicesAttr([0, 3, 5, 4, 4, 5, 2, 1])
    pv = UsdGeom.PrimvarsAPI(floor)
    st = pv.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set([(0, 0), (0, 2), (1, 2), (1, 0), (1, 0), (1, 2), (2, 2), (2, 0)])
    if with_st1:
        st1 = pv.CreatePrimvar("st1", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        st1.Set([(0.05, 0.05), (0.05, 0.95), (0.45, 0.95), (0.45, 0.05),
                 (0.55, 0.05), (0.55, 0.95), (0.95, 0.95), (0.95, 0.05)])
    UsdShade.MaterialBindingAPI.Apply(floor.GetPrim()).Bind(mat)
    if box:
        cube = UsdGeom.Cube.Define(stage, "/World/box")
        cube.CreateSizeAttr(0.5)
        UsdGeom.Xformable(cube).AddTranslateOp().Set(Gf.Vec3d(0.2, 0.25, 0.1))
        UsdShade.MaterialBindingAPI.Apply(cube.GetPrim()).Bind(grey)
    light = UsdLux.RectLight.Define(stage, "/World/light")
    light.CreateWidthAttr(0.6)
    light.CreateHeightAttr(0.6)
    light.CreateIntensityAttr(20.0)
    lx = UsdGeom.Xformable(light)
    lx.AddTranslateOp().Set(Gf.Vec3d(0, 1.5, 0))
    lx.AddRotateXOp().Set(-90.0)                # RectLight emits down its -Z: turned to face -Y
    cam = UsdGeom.Camera.Define(stage, "/World/cam")
    cam.CreateFocalLengthAttr(24.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    cx = UsdGeom.Xformable(cam)
    cx.AddTranslateOp().Set(Gf.Vec3d(0, 1.6, 2.6))
    cx.AddRotateXOp().Set(-30.0)
    stage.GetRootLayer().Save()
    return path


def write_rgba_png(path: Path, alpha: np.ndarray, rgb=(40, 160, 40)) -> Path:
    """An 8-bit RGBA PNG of colour ``rgb`` (3 values, or (h,w,3) uint8) with ``alpha`` (h,w) in
    [0,1] (row 0 the top)."""
    import OpenImageIO as oiio

    h, w = alpha.shape
    px = np.zeros((h, w, 4), dtype=np.uint8)
    px[..., :3] = rgb
    px[..., 3] = np.round(255 * np.clip(alpha, 0, 1))
    buf = oiio.ImageBuf(oiio.ImageSpec(w, h, 4, oiio.UINT8))
    buf.set_pixels(oiio.ROI(0, w, 0, h), px)
    buf.write(str(path))
    return path


CARD = np.array([[-0.5, 1.0, -0.5], [0.5, 1.0, -0.5], [0.5, 1.0, 0.5], [-0.5, 1.0, 0.5]])
CARD_ST = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def write_card_usd(path: Path, *, texture: str | None = "card.png", opacity: float = 1.0,
                   threshold: float = 0.5, card: bool = True, light: bool = False) -> Path:
    """A 1 m double-sided card 1 m over a 2 m floor: opacity from ``texture``'s alpha (or the
    constant ``opacity``) with ``opacityThreshold`` = ``threshold``; ``light``: a 0.5 m RectLight
    2 m over the floor. Y up, meters."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    floor = UsdGeom.Mesh.Define(stage, "/World/floor")
    floor.CreatePointsAttr([Gf.Vec3f(-1, 0, -1), Gf.Vec3f(-1, 0, 1), Gf.Vec3f(1, 0, 1), Gf.Vec3f(1, 0, -1)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    if light:
        lamp = UsdLux.RectLight.Define(stage, "/World/light")
        lamp.CreateWidthAttr(0.5)
        lamp.CreateHeightAttr(0.5)
        lamp.CreateIntensityAttr(20.0)
        xf = UsdGeom.Xformable(lamp)
        xf.AddTranslateOp().Set(Gf.Vec3d(0.0, 2.0, 0.0))
        xf.AddRotateXOp().Set(-90.0)
    if not card:
        stage.GetRootLayer().Save()
        return path
    card = UsdGeom.Mesh.Define(stage, "/World/card")
    card.CreatePointsAttr([Gf.Vec3f(*p) for p in CARD])
    card.CreateFaceVertexCountsAttr([4])
    card.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    card.CreateDoubleSidedAttr(True)
    UsdGeom.PrimvarsAPI(card).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                            UsdGeom.Tokens.faceVarying).Set([Gf.Vec2f(*t) for t in CARD_ST])
    mat = UsdShade.Material.Define(stage, "/World/leaf")
    sh = UsdShade.Shader.Define(stage, "/World/leaf/surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.2, 0.5, 0.2))
    if texture:
        tex = UsdShade.Shader.Define(stage, "/World/leaf/alpha")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"./{texture}")
        tex.CreateOutput("a", Sdf.ValueTypeNames.Float)
        sh.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(tex.ConnectableAPI(), "a")
    else:
        sh.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(opacity)
    sh.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(threshold)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(card.GetPrim()).Bind(mat)
    stage.GetRootLayer().Save()
    return path


def write_card_gltf(path: Path, texture: str, *, mode: str = "MASK", cutoff: float | None = 0.5) -> Path:
    """The card of :func:`write_card_usd` alone as glTF (TEXCOORD_0 v down), base colour texture
    ``texture`` (its alpha), ``alphaMode`` = ``mode``."""
    pos = CARD.astype(np.float32)
    uv = (CARD_ST * [1, -1] + [0, 1]).astype(np.float32)
    idx = np.array([0, 2, 1, 0, 3, 2], dtype=np.uint16)
    blob = pos.tobytes() + uv.tobytes() + idx.tobytes()
    mat = {"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0},
           "alphaMode": mode, "doubleSided": True}
    if cutoff is not None:
        mat["alphaCutoff"] = cutoff
    gltf = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
        "materials": [mat], "textures": [{"source": 0}], "images": [{"uri": texture}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
             "min": [-0.5, 1, -0.5], "max": [0.5, 1, 0.5]},
            {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
            {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48}, {"buffer": 0, "byteOffset": 48, "byteLength": 32},
                        {"buffer": 0, "byteOffset": 80, "byteLength": 12}],
        "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64,"
                     + base64.b64encode(blob).decode()}],
    }
    path.write_text(json.dumps(gltf))
    return path


def write_card_obj(path: Path, texture: str | None, *, dissolve: float = 1.0) -> Path:
    """The card as OBJ with ``map_d texture`` (or only ``d dissolve``)."""
    mtl = "newmtl leaf\nKd 0.2 0.5 0.2\n" + (f"map_d {texture}\n" if texture else "") + f"d {dissolve}\n"
    path.with_suffix(".mtl").write_text(mtl)
    lines = [f"mtllib {path.with_suffix('.mtl').name}", "o card", "usemtl leaf"]
    lines += [f"v {x} {y} {z}" for x, y, z in CARD] + [f"vt {s} {t}" for s, t in CARD_ST]
    lines += ["f 1/1 4/4 3/3 2/2"]
    path.write_text("\n".join(lines) + "\n")
    return path
