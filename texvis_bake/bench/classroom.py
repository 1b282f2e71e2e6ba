"""The shared "Japanese Classroom" as a USD stage lit through its windows by a textured DomeLight.

    python -m texvis_bake.bench.classroom [SRC_DIR] OUT.usda

``SRC_DIR`` (default ``../shared/scenes/classroom``): Bitterli's Mitsuba 0.6 version (``scene.xml``
and 79 OBJs, 103,832 triangles, CC BY 3.0, NovaZeeke). Each shape keeps its material's diffuse
reflectance (a bitmap's mean colour, decoded from sRGB; plastics their diffuse part; metals a
grey 0.5) and its ``twosided`` flag; the 221 m ground plane is left out (see
:func:`classroom_usd`). Mitsuba's analytic ``sunsky`` has no UsdLux counterpart:
the stage gets a DomeLight with a lat-long map (``OUT.exr``, 512 x 256) of the same sun
direction, a clear sky (:func:`texvis_bake.bench.sky.sky_map`) whose sun - 5 degrees in radius, as the file's
``sunRadiusScale`` makes it - gives a facing surface about 5 x the sky's irradiance on the
ground. The camera is the file's.
"""
from __future__ import annotations

import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SRC = ROOT.parent / "shared" / "scenes" / "classroom"


def _reflectance(bsdf: ET.Element, src: Path) -> tuple[np.ndarray, bool]:
    from ..io.images import read_image
    from ..io.textures import srgb_to_linear

    double = bsdf.get("type") == "twosided"
    inner = bsdf.find("bsdf") if double else bsdf
    for node in inner:
        if node.get("name") in ("reflectance", "diffuseReflectance"):
            if node.tag == "rgb":
                return np.array([float(x) for x in node.get("value").split(",")]), double
            if node.tag == "texture":
                f = src / node.find("string[@name='filename']").get("value")
                px = srgb_to_linear(read_image(f)[..., :3])
                return px.reshape(-1, 3).mean(axis=0), double
    return np.full(3, 0.5), double              # metals, and plastics without a diffuse part


def classroom_usd(src: Path, out: Path, max_extent_m: float | None = 100.0) -> Path:
    """Write the stage (and its sky map beside it); shapes wider than ``max_extent_m`` (the file's
    221 m ground plane) are left out: they set the scene diagonal (313 m with it, 50 m without)
    from which the automatic ``area_min`` and display white follow, and the room would be
    refined as if it were 6 x larger. None keeps them."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    from ..io import read_scene
    from ..io.images import write_exr
    from .sky import sky_map

    src, out = Path(src), Path(out)
    root = ET.parse(src / "scene.xml").getroot()
    bsdfs = {b.get("id"): _reflectance(b, src) for b in root.findall("bsdf")}
    stage = Usd.Stage.CreateNew(str(out))
    stage.SetMetadata("comment", "Japanese Classroom (NovaZeeke, CC BY 3.0; Bitterli's Mitsuba version) "
                      "under a textured DomeLight: texvis_bake.bench.classroom")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/classroom").GetPrim())
    mats = {}
    for name, (rgb, _) in bsdfs.items():
        mat = UsdShade.Material.Define(stage, f"/classroom/materials/{name}")
        sh = UsdShade.Shader.Define(stage, f"/classroom/materials/{name}/preview")
        sh.CreateIdAttr("UsdPreviewSurface")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*[float(x) for x in rgb]))
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        mats[name] = mat
    for i, shape in enumerate(root.findall("shape")):
        f = src / shape.find("string[@name='filename']").get("value")
        ref = shape.find("ref").get("id")
        m = np.array([float(x) for x in shape.find("transform/matrix").get("value").split()]).reshape(4, 4)
        part = read_scene(f)
        pts = part.positions @ m[:3, :3].T + m[:3, 3]
        if max_extent_m is not None and float(np.ptp(pts, axis=0).max()) > max_extent_m:
            continue
        mesh = UsdGeom.Mesh.Define(stage, f"/classroom/{f.stem}")
        mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
        mesh.CreateFaceVertexCountsAttr([3] * len(part.triangles))
        mesh.CreateFaceVertexIndicesAttr([int(x) for x in part.triangles.reshape(-1)])
        mesh.CreateSubdivisionSchemeAttr("none")
        mesh.CreateDoubleSidedAttr(bool(bsdfs[ref][1]))
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mats[ref])
    em = root.find("emitter")
    v = em.find("vector[@name='sunDirection']")
    sun_to = np.array([float(v.get(a)) for a in "xyz"])
    exr = out.with_suffix(".exr")
    write_exr(exr, sky_map(sun_to, h=256, sun_radius_deg=5.0, sun_over_zenith=300.0), overwrite=True)
    dome = UsdLux.DomeLight.Define(stage, "/classroom/sky")
    dome.CreateTextureFileAttr(Sdf.AssetPath(f"./{exr.name}"))
    dome.CreateTextureFormatAttr("latlong")
    sensor = root.find("sensor")
    cm = np.array([float(x) for x in sensor.find("transform/matrix").get("value").split()]).reshape(4, 4)
    cam = UsdGeom.Camera.Define(stage, "/classroom/camera")
    hfov = float(sensor.find("float[@name='fov']").get("value"))
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0 * 720 / 1280)
    cam.CreateFocalLengthAttr(18.0 / math.tan(math.radians(hfov / 2)))
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.05, 200.0))
    # Mitsuba's camera looks down its +Z with +Y up, USD's down -Z: turn it about Y.
    usd_from_local = cm @ np.diag([-1.0, 1.0, -1.0, 1.0])
    UsdGeom.Xformable(cam).AddTransformOp().Set(Gf.Matrix4d(usd_from_local.T.tolist()))
    stage.GetRootLayer().Save()
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    src = Path(args[0]) if len(args) > 1 else DEFAULT_SRC
    print("wrote", classroom_usd(src, Path(args[-1])))
