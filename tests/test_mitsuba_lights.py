"""Every light kind the solver honours reaches the Mitsuba check with the same emission.

Each case is a USD stage with one light above a large single-sided grey floor; the floor point
under the light is rendered by Mitsuba (direct light only) from the side and its irradiance
pi L / rho is compared with the closed form computed here from the light's USD attributes
(UsdLux radiance = intensity x 2^exposure x colour). A camera outside a room must see in through
the room's single-sided walls, as the preview does, and a black reference is an error.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from texvis_bake.evaluate.mitsuba import available

pytestmark = pytest.mark.skipif(available() is not None, reason=str(available()))

RHO = 0.5
H = 1.0           # light centre height above the floor, m


def _stage(path, add_light):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    mat = UsdShade.Material.Define(stage, "/World/grey")
    sh = UsdShade.Shader.Define(stage, "/World/grey/pbr")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(RHO, RHO, RHO))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    floor = UsdGeom.Mesh.Define(stage, "/World/floor")
    s = 20.0
    floor.CreatePointsAttr([(-s, 0, -s), (-s, 0, s), (s, 0, s), (s, 0, -s)])   # faces +Y
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    floor.CreateDoubleSidedAttr(False)
    UsdShade.MaterialBindingAPI.Apply(floor.GetPrim()).Bind(mat)
    add_light(stage)
    stage.Save()
    return path


def _floor_irradiance(path, spp: int = 128) -> float:
    """Mitsuba's irradiance (W/m^2, luminance) at the floor point under the light."""
    from texvis_bake.evaluate.mitsuba import _mitsuba, mitsuba_scene
    from texvis_bake.io import read_scene
    from texvis_bake.preview.camera import View, look_at

    mi = _mitsuba()
    scene = read_scene(path)
    eye = np.array([2.5, 4.0, 2.0])          # steep, so the spot seen is small
    view = View(look_at(eye, np.zeros(3)), math.radians(0.5), 0.01, 100.0, "test")
    img = np.array(mi.render(mitsuba_scene(scene, view, (16, 16), spp, max_depth=2), seed=3))[..., :3]
    radiance = float(np.mean(img @ np.array([0.2126, 0.7152, 0.0722])))
    return math.pi * radiance / RHO


def _rect_corner(a: float, b: float, c: float) -> float:
    """Irradiance per unit radiance under the corner of an a x b rectangle parallel at height c."""
    ra, rb = math.hypot(a, c), math.hypot(b, c)
    return 0.5 * (a / ra * math.atan(b / ra) + b / rb * math.atan(a / rb))


def _down(xf, height=H):
    from pxr import Gf, UsdGeom

    api = UsdGeom.XformCommonAPI(xf)
    api.SetTranslate(Gf.Vec3d(0, height, 0))
    api.SetRotate(Gf.Vec3f(-90, 0, 0))       # local -Z (emission) -> world -Y


def test_rect_light(tmp_path):
    from pxr import UsdLux

    def add(stage):
        light = UsdLux.RectLight.Define(stage, "/World/rect")
        light.CreateWidthAttr(0.8)
        light.CreateHeightAttr(0.4)
        light.CreateIntensityAttr(5.0)
        light.CreateExposureAttr(1.0)
        _down(light)

    e = _floor_irradiance(_stage(tmp_path / "s.usda", add))
    expect = 10.0 * 4 * _rect_corner(0.4, 0.2, H)
    assert e == pytest.approx(expect, rel=0.02)


def test_rect_light_normalized(tmp_path):
    from pxr import UsdLux

    def add(stage):
        light = UsdLux.RectLight.Define(stage, "/World/rect")
        light.CreateWidthAttr(0.5)
        light.CreateHeightAttr(0.5)
        light.CreateIntensityAttr(3.0)
        light.CreateNormalizeAttr(True)
        _down(light)

    e = _floor_irradiance(_stage(tmp_path / "s.usda", add))
    assert e == pytest.approx(3.0 / 0.25 * 4 * _rect_corner(0.25, 0.25, H), rel=0.02)


def test_disk_light(tmp_path):
    from pxr import UsdLux

    def add(stage):
        light = UsdLux.DiskLight.Define(stage, "/World/disk")
        light.CreateRadiusAttr(0.3)
        light.CreateIntensityAttr(4.0)
        _down(light)

    e = _floor_irradiance(_stage(tmp_path / "s.usda", add))
    assert e == pytest.approx(4.0 * math.pi * 0.09 / (0.09 + H * H), rel=0.02)


def test_sphere_light(tmp_path):
    from pxr import Gf, UsdGeom, UsdLux

    def add(stage):
        light = UsdLux.SphereLight.Define(stage, "/World/sphere")
        light.CreateRadiusAttr(0.1)
        light.CreateIntensityAttr(50.0)
        UsdGeom.XformCommonAPI(light).SetTranslate(Gf.Vec3d(0, H, 0))

    e = _floor_irradiance(_stage(tmp_path / "s.usda", add))
    assert e == pytest.approx(50.0 * math.pi * (0.1 / H) ** 2, rel=0.02)


def test_cylinder_light(tmp_path):
    from pxr import Gf, UsdGeom, UsdLux

    length, radius, L = 1.0, 0.05, 20.0

    def add(stage):
        light = UsdLux.CylinderLight.Define(stage, "/World/tube")
        light.CreateLengthAttr(length)
        light.CreateRadiusAttr(radius)
        light.CreateIntensityAttr(L)
        UsdGeom.XformCommonAPI(light).SetTranslate(Gf.Vec3d(0, H, 0))

    e = _floor_irradiance(_stage(tmp_path / "s.usda", add))
    # Quadrature over the tube's side (convex: every part facing the point is seen).
    x = (np.arange(2000) + 0.5) / 2000 * length - length / 2
    phi = (np.arange(720) + 0.5) / 720 * 2 * math.pi
    X, P = np.meshgrid(x, phi, indexing="ij")
    pts = np.stack([X, H + radius * np.cos(P), radius * np.sin(P)], axis=-1)
    nrm = np.stack([np.zeros_like(P), np.cos(P), np.sin(P)], axis=-1)
    d = -pts                                            # surface point -> floor origin
    r2 = np.sum(d * d, axis=-1)
    cos_e = np.maximum(np.sum(nrm * d, axis=-1), 0) / np.sqrt(r2)
    cos_r = np.maximum(pts[..., 1], 0) / np.sqrt(r2)
    da = (length / 2000) * (2 * math.pi * radius / 720)
    expect = L * float(np.sum(cos_e * cos_r / r2) * da)
    assert e == pytest.approx(expect, rel=0.02)


def test_distant_light(tmp_path):
    from pxr import Gf, UsdGeom, UsdLux

    def add(stage):
        light = UsdLux.DistantLight.Define(stage, "/World/sun")
        light.CreateIntensityAttr(3.0)
        light.CreateAngleAttr(0.53)
        light.CreateNormalizeAttr(True)          # intensity = irradiance on a facing surface
        UsdGeom.XformCommonAPI(light).SetRotate(Gf.Vec3f(-60, 0, 0))   # 30 degrees from vertical

    e = _floor_irradiance(_stage(tmp_path / "s.usda", add))
    assert e == pytest.approx(3.0 * math.cos(math.radians(30)), rel=0.02)


@pytest.mark.parametrize("how", ["mesh_light_api", "emissive_material"])
def test_emissive_mesh(tmp_path, how):
    from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

    L = 6.0

    def add(stage):
        panel = UsdGeom.Mesh.Define(stage, "/World/panel")
        a, b = 0.3, 0.2
        panel.CreatePointsAttr([(-a, H, -b), (a, H, -b), (a, H, b), (-a, H, b)])     # faces -Y
        panel.CreateFaceVertexCountsAttr([4])
        panel.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        panel.CreateDoubleSidedAttr(False)
        if how == "mesh_light_api":
            api = UsdLux.MeshLightAPI.Apply(panel.GetPrim())
            UsdLux.LightAPI(panel.GetPrim()).CreateIntensityAttr(L)
            assert api
        else:
            mat = UsdShade.Material.Define(stage, "/World/glow")
            sh = UsdShade.Shader.Define(stage, "/World/glow/pbr")
            sh.CreateIdAttr("UsdPreviewSurface")
            sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
            sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(L, L, L))
            mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
            UsdShade.MaterialBindingAPI.Apply(panel.GetPrim()).Bind(mat)

    e = _floor_irradiance(_stage(tmp_path / "s.usda", add))
    assert e == pytest.approx(L * 4 * _rect_corner(0.3, 0.2, H), rel=0.02)


@pytest.mark.slow
def test_camera_outside_a_room_sees_in_through_its_walls(tmp_path, samples_dir):
    """The office sample's camera stands outside the room: Mitsuba, like the preview, culls the
    single-sided wall in front of it and sees the lit room."""
    from texvis_bake.cli import main
    from texvis_bake.evaluate.mitsuba import compare

    baked = tmp_path / "office.usdc"
    assert main(["bake", str(samples_dir / "office.usda"), "-o", str(baked), "-q", "--quality", "draft"]) == 0
    r = compare(samples_dir / "office.usda", baked, tmp_path / "mts", size=(64, 64), spp=64, block=8)
    assert r["lit_blocks"] == r["blocks"] == 64, r
    assert r["mean_relative_error"] < 0.15 and abs(r["bias"]) < 0.08, r


def test_a_black_reference_is_an_error(tmp_path, samples_dir, monkeypatch):
    from texvis_bake.cli import main
    from texvis_bake.errors import EvaluationError
    from texvis_bake.evaluate.mitsuba import compare, compare_images

    baked = tmp_path / "occ.usdc"
    assert main(["bake", str(samples_dir / "occluder_floor.usda"), "-o", str(baked), "-q", "--quality", "draft"]) == 0
    # A camera that looks away from everything.
    from texvis_bake.preview import camera as cam

    real = cam.choose_view

    def away(scene, name):
        v = real(scene, name)
        m = v.world_from_camera.copy()
        m[:3, 2] = -m[:3, 2]                      # look the other way
        m[:3, 0] = -m[:3, 0]
        return cam.View(m, v.yfov_rad, v.near, v.far, v.name)

    monkeypatch.setattr(cam, "choose_view", away)
    with pytest.raises(EvaluationError, match="nothing lit"):
        compare(samples_dir / "occluder_floor.usda", baked, tmp_path / "mts", size=(32, 32), spp=4, block=4)
    fig = compare_images(np.zeros((8, 8, 3)), np.zeros((8, 8, 3)), 4)
    assert fig["lit_blocks"] == 0 and fig["mean_relative_error"] is None


def test_constant_dome_light(tmp_path):
    from pxr import Gf, UsdLux

    def add(stage):
        dome = UsdLux.DomeLight.Define(stage, "/World/sky")
        dome.CreateIntensityAttr(0.5)
        dome.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 1.0))

    e = _floor_irradiance(_stage(tmp_path / "s.usda", add))
    assert e == pytest.approx(math.pi * 0.5, rel=0.02)


def test_textured_dome_light_is_oriented_as_the_solver_reads_it(tmp_path):
    """A map bright toward its own +Z, the dome turned 60 degrees about X: Mitsuba's envmap and
    the scene's sky (a fine quadrature of its reading) give the floor the same irradiance."""
    from pxr import Gf, Sdf, UsdGeom, UsdLux

    from texvis_bake.io import read_scene
    from texvis_bake.io.images import write_exr
    from texvis_bake.scene import latlong_directions, latlong_pixel_directions, latlong_solid_angles

    d = latlong_pixel_directions(64, 128)
    rad = np.where((d[..., 2] > 0.5)[..., None], 2.0, 0.2) * np.ones(3)
    write_exr(tmp_path / "sky.exr", rad)

    def add(stage):
        dome = UsdLux.DomeLight.Define(stage, "/World/sky")
        dome.CreateTextureFileAttr(Sdf.AssetPath("./sky.exr"))
        dome.CreateTextureFormatAttr("latlong")
        UsdGeom.XformCommonAPI(dome).SetRotate(Gf.Vec3f(-60, 0, 0))

    path = _stage(tmp_path / "s.usda", add)
    sky = read_scene(path).skies[0]
    up = (latlong_directions(256, 512) @ sky.world_from_sky.T)[..., 1]
    expect = float((sky.grid(256)[..., 1] * latlong_solid_angles(256, 512) * np.maximum(up, 0)).sum())
    assert expect > 1.5 * math.pi * 0.2 * 1.2        # the bright cap is turned toward the floor
    assert _floor_irradiance(path, spp=512) == pytest.approx(expect, rel=0.03)
