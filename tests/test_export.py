"""Lightmapped outputs: bake -> export -> reload round trips (USD, glTF), the preview, goldens."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from scene_files import write_textured_room
from texvis_bake.cli import main
from texvis_bake.io import read_scene


def _sorted(scene):
    """Triangle order by centroid (meters), so two loads of one geometry line up."""
    c = scene.positions[scene.triangles].mean(axis=1)
    return np.lexsort(np.round(c, 6).T[::-1])


@pytest.fixture(scope="module")
def textured(tmp_path_factory):
    d = tmp_path_factory.mktemp("textured")
    src = write_textured_room(d / "room.usda")
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    outs = {}
    for suffix in (".usdc", ".usdz", ".glb", ".gltf"):
        out = d / f"baked_{suffix[1:]}{suffix}"
        assert main(["bake", str(src), "-o", str(out), "-q", "--texels-per-m", "96"]) == 0
        outs[suffix] = out
    return src, digest, outs


@pytest.mark.parametrize("suffix", [".usdc", ".usdz", ".glb", ".gltf"])
def test_round_trip_keeps_geometry_both_uv_sets_and_textures(textured, suffix):
    src, digest, outs = textured
    assert hashlib.sha256(src.read_bytes()).hexdigest() == digest, "the input was modified"
    a, b = read_scene(src), read_scene(outs[suffix])
    assert a.n_triangles == b.n_triangles
    ia, ib = _sorted(a), _sorted(b)
    np.testing.assert_allclose(b.positions[b.triangles[ib]], a.positions[a.triangles[ia]], atol=1e-5)
    # UV set 0: the input's texture coordinates, corner by corner (NaN where the input had none).
    ua, ub = a.corner_uv0[ia], b.corner_uv0[ib]
    has = ~np.isnan(ua).any(axis=(1, 2))
    assert has.sum() == 4                       # the floor's two quads
    np.testing.assert_allclose(ub[has], ua[has], atol=1e-6)
    # UV set 1: the lightmap, inside [0,1] on every triangle that reflects light.
    assert b.corner_uv1 is not None
    refl = b.tri_reflectance().max(axis=1)[ib] > 0
    uv1 = b.corner_uv1[ib][refl]
    assert np.all((uv1 >= 0) & (uv1 <= 1))
    # Textures: the albedo texture travels with its bytes; reflectances are kept.
    tex_a = [t for t in a.material_albedo_texture if t is not None]
    tex_b = [t for t in b.material_albedo_texture if t is not None]
    assert len(tex_b) == len(tex_a) == 1 and tex_b[0].data == tex_a[0].data
    np.testing.assert_allclose(np.sort(b.material_reflectance[b.tri_material].ravel()),
                               np.sort(a.material_reflectance[a.tri_material].ravel()), atol=1e-6)
    assert b.cameras and np.allclose(b.cameras[0].world_from_camera, a.cameras[0].world_from_camera, atol=1e-5)


def test_usd_output_wires_the_lightmap_for_hydra(textured):
    from pxr import Usd, UsdGeom, UsdShade

    _, _, outs = textured
    stage = Usd.Stage.Open(str(outs[".usdc"]))
    floor = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and p.GetName() == "floor")
    api = UsdShade.MaterialBindingAPI(floor)
    preview = api.ComputeBoundMaterial(UsdShade.Tokens.preview)[0]
    full = api.ComputeBoundMaterial(UsdShade.Tokens.full)[0]
    assert preview.GetPath().name.endswith("_lightmapped") and not full.GetPath().name.endswith("_lightmapped")
    surf = preview.ComputeSurfaceSource()[0]
    src = surf.GetInput("emissiveColor").GetConnectedSource()[0]
    tex = UsdShade.Shader(src.GetPrim())
    assert tex.GetIdAttr().Get() == "UsdUVTexture"
    assert tex.GetInput("file").Get().resolvedPath.endswith("baked_usdc_lightmap.exr")
    reader = UsdShade.Shader(tex.GetInput("st").GetConnectedSource()[0].GetPrim())
    assert reader.GetInput("varname").Get() == "st1"
    assert UsdGeom.PrimvarsAPI(floor).GetPrimvar("st1").HasValue()


def test_gltf_output_uses_moz_lightmap_on_texcoord_1(textured):
    import pygltflib

    _, _, outs = textured
    g = pygltflib.GLTF2().load(str(outs[".glb"]))
    assert "MOZ_lightmap" in g.extensionsUsed
    intensity = {m.extensions["MOZ_lightmap"]["intensity"] for m in g.materials}
    assert {m.extensions["MOZ_lightmap"]["texCoord"] for m in g.materials} == {1}
    # One scale for the whole lightmap: display white x 2^k (k >= 1, so the lit floor does not clip).
    assert len(intensity) == 1 and np.log2(intensity.pop()) % 1 == 0
    prim = g.meshes[0].primitives[0]
    assert prim.attributes.TEXCOORD_1 is not None
    textured_mat = [m for m in g.materials if m.pbrMetallicRoughness.baseColorTexture is not None]
    assert len(textured_mat) == 1 and textured_mat[0].pbrMetallicRoughness.baseColorTexture.texCoord == 0
    gl = outs[".gltf"]
    for f in (gl.with_suffix(".bin"), gl.parent / f"{gl.stem}_lightmap.png", gl.parent / f"{gl.stem}_textures" / "checker.png"):
        assert f.is_file(), f


def test_previews_of_all_outputs_agree(textured, tmp_path):
    from texvis_bake.io.images import read_image

    _, _, outs = textured
    imgs = {}
    for suffix, out in outs.items():
        png = tmp_path / f"{suffix[1:]}.png"
        assert main(["preview", str(out), "-o", str(png), "--size", "160x120"]) == 0
        imgs[suffix] = read_image(png)
    ref = imgs[".usdc"]
    assert ref.mean() > 0.05                      # lit, not black
    for suffix, img in imgs.items():
        # The glTF lightmap is 8-bit sRGB, the USD one float: a small quantisation difference.
        assert np.abs(img - ref).mean() < 0.01, suffix


@pytest.mark.slow
def test_unlit_gltf_preview_matches_lightmapped(samples_dir, tmp_path):
    from texvis_bake.io.images import read_image

    out = {}
    for unlit in (False, True):
        glb = tmp_path / f"cb_{unlit}.glb"
        args = ["bake", str(samples_dir / "cornell_box.usda"), "-o", str(glb), "-q", "--texels-per-m", "60"]
        assert main(args + (["--unlit"] if unlit else [])) == 0
        png = tmp_path / f"cb_{unlit}.png"
        assert main(["preview", str(glb), "-o", str(png), "--size", "128x128"]) == 0
        out[unlit] = read_image(png)
    # Same light; the unlit texture clips radiosity above display white (the light fixture).
    assert np.median(np.abs(out[True] - out[False])) < 0.01


def test_reuse_second_uv_set(tmp_path):
    import pygltflib

    src = write_textured_room(tmp_path / "room.usda", with_st1=True, box=False)
    out = tmp_path / "out.glb"
    assert main(["bake", str(src), "-o", str(out), "-q", "--reuse-uv", "--report", str(tmp_path / "r.json")]) == 0
    a, b = read_scene(src), read_scene(out)
    ia, ib = _sorted(a), _sorted(b)
    floor = ~np.isnan(a.corner_uv1[ia]).any(axis=(1, 2))
    np.testing.assert_allclose(b.corner_uv1[ib][floor], a.corner_uv1[ia][floor], atol=1e-6)
    assert pygltflib.GLTF2().load(str(out)).materials[0].extensions["MOZ_lightmap"]["texCoord"] == 1
    # A scene whose receivers lack the second set: a clear error, exit 2, no output.
    src2 = write_textured_room(tmp_path / "room2.usda", with_st1=True, box=True)
    assert main(["bake", str(src2), "-o", str(tmp_path / "o2.glb"), "-q", "--reuse-uv"]) == 2
    assert not (tmp_path / "o2.glb").exists()


def test_preview_refuses_bad_requests(samples_dir, tmp_path, capsys):
    assert main(["preview", str(samples_dir / "cornell_box.usda"), "-o", str(tmp_path / "v.png")]) == 2
    assert "no texvis lightmap" in capsys.readouterr().err
    assert main(["preview", str(samples_dir / "cornell_box.usda"), "-o", str(tmp_path / "v.jpg")]) == 2
    assert main(["preview", str(samples_dir / "cornell_box.usda"), "-o", str(tmp_path / "v.png"),
                 "--size", "big"]) == 2
    assert not (tmp_path / "v.png").exists()


@pytest.fixture(scope="module")
def cornell_outputs(samples_dir, tmp_path_factory):
    d = tmp_path_factory.mktemp("cornell")
    outs = {}
    for suffix in (".usdc", ".glb"):
        out = d / f"cornell{suffix}"
        assert main(["bake", str(samples_dir / "cornell_box.usda"), "-o", str(out), "-q"]) == 0
        outs[suffix] = out
    return outs


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".usdc", ".glb"])
def test_golden_cornell_preview(cornell_outputs, golden, tmp_path, suffix):
    """The default bake of the Cornell sample, previewed from its camera, against the reference
    (regenerate: `python3 dev.py test --texvis-regenerate -k golden`)."""
    png = tmp_path / "cornell.png"
    assert main(["preview", str(cornell_outputs[suffix]), "-o", str(png), "--size", "256x256"]) == 0
    golden.check("cornell_preview", png)


def test_obj_texture_coordinates_and_map_kd_reach_the_gltf(tmp_path):
    from scene_files import write_png

    write_png(tmp_path / "wood.png", (150, 100, 50))
    (tmp_path / "q.mtl").write_text("newmtl floor\nKd 0.8 0.8 0.8\nmap_Kd wood.png\n"
                                    "newmtl lamp\nKd 0 0 0\nKe 5 5 5\n")
    (tmp_path / "q.obj").write_text(
        "mtllib q.mtl\nv -1 0 -1\nv 1 0 -1\nv 1 0 1\nv -1 0 1\nv -0.2 1 -0.2\nv 0.2 1 -0.2\nv 0.2 1 0.2\n"
        "v -0.2 1 0.2\nvt 0 0\nvt 2 0\nvt 2 2\nvt 0 2\nusemtl floor\nf 1/1 4/4 3/3 2/2\n"
        "g lamp\nusemtl lamp\nf 5 8 7 6\n")
    out = tmp_path / "q.glb"
    assert main(["bake", str(tmp_path / "q.obj"), "-o", str(out), "-q"]) == 0
    a, b = read_scene(tmp_path / "q.obj"), read_scene(out)
    ia, ib = _sorted(a), _sorted(b)
    floor = ~np.isnan(a.corner_uv0[ia]).any(axis=(1, 2))
    assert floor.sum() == 2
    np.testing.assert_allclose(b.corner_uv0[ib][floor], a.corner_uv0[ia][floor], atol=1e-6)
    assert [t.data for t in b.material_albedo_texture if t] == [(tmp_path / "wood.png").read_bytes()]


def test_preview_keeps_a_panel_a_tenth_of_a_millimetre_in_front_of_a_far_wall():
    """A panel 0.1 mm in front of a wall 8 m away, seen by a camera with a 1 cm near plane
    (what converted interiors have): the panel hides the wall everywhere. The projective depth
    of a 24-bit buffer resolves about 0.4 mm there, so the two fought."""
    from texvis_bake.preview.camera import View, look_at
    from texvis_bake.preview.load import PreviewScene
    from texvis_bake.preview.render import render

    def quad(z, half):
        c = np.array([(-half, -half, z), (half, -half, z), (half, half, z), (-half, -half, z), (half, half, z),
                      (-half, half, z)], dtype=np.float32)
        return c

    positions = np.concatenate([quad(-8.0, 4.0), quad(-8.0 + 1e-4, 2.0)])
    # Lightmap: left texel 0.2 (the wall), right texel 1.0 (the panel).
    uv1 = np.concatenate([np.full((6, 2), (0.25, 0.5)), np.full((6, 2), (0.75, 0.5))]).astype(np.float32)
    lm = np.zeros((1, 2, 3), np.float32)
    lm[0, 0], lm[0, 1] = 0.2, 1.0
    scene = PreviewScene(positions, np.zeros((12, 2), np.float32), uv1, np.zeros(4, np.int32),
                         np.ones((1, 3), np.float32), [None], np.zeros((1, 3), np.float32), np.zeros(1, bool),
                         lm, 1.0, np.zeros(4, bool))
    view = View(look_at(np.zeros(3), np.array([0.0, 0.0, -1.0])), np.radians(30.0), 0.01, 100.0, "test")
    img = render(scene, view, (64, 64))
    # The panel spans +-2 m at 8 m: tan(7.1 deg) of the 15 deg half-field, the middle 30 pixels.
    centre = img[20:44, 20:44, 0]
    assert np.allclose(centre, 1.0, atol=1e-4), (centre.min(), np.mean(centre < 0.99))
