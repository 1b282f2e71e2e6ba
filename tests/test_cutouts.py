"""Alpha cut-outs: reading them, rays through their cut-away texels, blocker images drawn from
the alpha texture, and what the solver and the outputs make of them."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scene_files import write_card_gltf, write_card_obj, write_card_usd, write_rgba_png

from texvis_bake.io import read_scene
from texvis_bake.prepare.raytrace import AlphaMasks, RayScene

HALF = np.zeros((8, 8))
HALF[:, 4:] = 1.0             # alpha: the card's +x half (s > 0.5) is solid


def _leaf_card(tmp_path, **kw):
    write_rgba_png(tmp_path / "card.png", HALF)
    return write_card_usd(tmp_path / "card.usda", **kw)


def _cutout(scene, name):
    return scene.material_cutout[scene.material_names.index(name)]


def test_usd_opacity_texture_with_threshold_is_a_cutout(tmp_path):
    s = read_scene(_leaf_card(tmp_path))
    c = _cutout(s, "/World/leaf")
    assert c is not None and c.present.shape == (8, 8)
    assert c.present[:, 4:].all() and not c.present[:, :4].any()
    assert c.threshold == 0.5 and c.source == "card.png" and c.coverage == 0.5
    assert s.tri_cutout().sum() == 2 and not s.translucent_materials


def test_cutout_colour_is_the_mean_of_its_solid_texels(tmp_path):
    from texvis_bake.io.textures import srgb_to_linear

    rgb = np.zeros((8, 8, 3), dtype=np.uint8)
    rgb[:, 4:] = (60, 180, 60)                   # black under the cut-away half
    write_rgba_png(tmp_path / "card.png", HALF, rgb)
    want = srgb_to_linear(np.array([60, 180, 60]) / 255.0)
    s = read_scene(write_card_gltf(tmp_path / "mask.gltf", "card.png"))
    np.testing.assert_allclose(s.material_reflectance[0], want, rtol=1e-6)
    write_card_obj(tmp_path / "card.obj", "card.png")
    # OBJ: map_Kd the same image, under Kd 1.
    mtl = (tmp_path / "card.mtl").read_text().replace("Kd 0.2 0.5 0.2", "Kd 1 1 1\nmap_Kd card.png")
    (tmp_path / "card.mtl").write_text(mtl)
    o = read_scene(tmp_path / "card.obj")
    np.testing.assert_allclose(o.material_reflectance[0], want, rtol=1e-6)


def test_usd_constant_opacity_rules(tmp_path):
    gone = read_scene(write_card_usd(tmp_path / "a.usda", texture=None, opacity=0.2, threshold=0.5))
    c = _cutout(gone, "/World/leaf")
    assert c.present.shape == (1, 1) and not c.present.any()            # cut away everywhere
    solid = read_scene(write_card_usd(tmp_path / "b.usda", texture=None, opacity=0.7, threshold=0.5))
    assert _cutout(solid, "/World/leaf") is None
    glass = read_scene(write_card_usd(tmp_path / "c.usda", texture=None, opacity=0.4, threshold=0.0))
    assert _cutout(glass, "/World/leaf") is None
    assert glass.translucent_materials == ["/World/leaf"]
    assert any("treated as opaque" in n for n in glass.notes)


def test_gltf_mask_and_blend(tmp_path):
    write_rgba_png(tmp_path / "card.png", HALF)
    s = read_scene(write_card_gltf(tmp_path / "mask.gltf", "card.png", cutoff=None))   # default 0.5
    c = s.material_cutout[0]
    assert c is not None and c.threshold == 0.5
    assert c.present[:, 4:].all() and not c.present[:, :4].any()
    b = read_scene(write_card_gltf(tmp_path / "blend.gltf", "card.png", mode="BLEND"))
    assert b.material_cutout[0] is None and len(b.translucent_materials) == 1


def test_obj_map_d_is_a_cutout_and_d_alone_translucent(tmp_path):
    write_rgba_png(tmp_path / "card.png", HALF)
    s = read_scene(write_card_obj(tmp_path / "card.obj", "card.png"))
    c = s.material_cutout[s.material_names.index("leaf")]
    assert c is not None and c.present[:, 4:].all() and not c.present[:, :4].any()
    t = read_scene(write_card_obj(tmp_path / "glass.obj", None, dissolve=0.5))
    assert t.material_cutout[0] is None and t.translucent_materials == ["leaf"]


def test_rays_pass_the_cut_away_texels_only(tmp_path):
    s = read_scene(_leaf_card(tmp_path))
    rays = RayScene.for_scene(s, threads=2)
    rng = np.random.default_rng(0)
    xz = rng.uniform(-0.49, 0.49, (4000, 2))
    below = np.column_stack([xz[:, 0], np.full(len(xz), 0.5), xz[:, 1]])
    above = below + [0.0, 1.0, 0.0]
    blocked = rays.occluded(below, above)
    np.testing.assert_array_equal(blocked, xz[:, 0] > 0)          # exactly the solid half
    assert rays.cutout_rays == len(xz) and rays.cutout_rays_passed == int((xz[:, 0] <= 0).sum())
    tri, dist, _, _ = rays.intersect(above, np.tile([0.0, -1.0, 0.0], (len(xz), 1)))
    card = np.isin(tri, np.nonzero(s.tri_cutout())[0])
    np.testing.assert_array_equal(card, xz[:, 0] > 0)             # the others reach the floor
    np.testing.assert_allclose(dist[~card], 1.5, atol=1e-5)


def _mask_reference(rays, y, src_pts):
    """Kernel-weighted visibility of the square source ``src_pts`` (m,3) (facing -z) from
    receiver points ``y`` (k,3) (facing +z), by rays through the alpha masks."""
    out = np.empty(len(y))
    for i, p in enumerate(y):
        d = src_pts - p
        w = d[:, 2] ** 2 / (d ** 2).sum(1) ** 2
        blocked = rays.occluded(np.repeat(p[None], len(src_pts), 0), src_pts)
        out[i] = 1.0 - (w * blocked).sum() / w.sum()
    return out


def test_cutout_card_mask_matches_ray_traced_visibility():
    """The convolution mask of a leaf-shaped cut-out (a 64^2 alpha with a midrib cut and a hole)
    against visibility ray-traced through the same alpha: within 0.03 at 256^2."""
    from test_convolution import RECV, SOURCE, A, ZS, _square, _tris

    from texvis_bake.bench.foliage import leaf_alpha
    from texvis_bake.scene import Cutout, SceneBuilder
    from texvis_bake.solve.convolution.blockers import BlockerAlpha
    from texvis_bake.solve.convolution.mask import make_frame, shadow_mask

    present = leaf_alpha(64) > 0.5
    card = _square(0.05, 0.0, 0.25, 0.4)
    st = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    b = SceneBuilder("<leaf>")
    leaf = b.material("leaf", (0.5, 0.5, 0.5), cutout=Cutout(present, 0.5, "leaf"))
    b.add_mesh("card", card, np.array([[0, 1, 2], [0, 2, 3]]), leaf, uv0=st)
    scene = b.build()
    rays = RayScene.for_scene(scene, threads=2)
    alpha = BlockerAlpha(st.copy(), np.zeros(2, np.int32), AlphaMasks.of_scene(scene))
    frame = make_frame(SOURCE, RECV, 4)
    mask, _ = shadow_mask(frame, SOURCE, RECV, 4, [_tris(card)], 256, alpha=[alpha])
    solid, _ = shadow_mask(frame, SOURCE, RECV, 4, [_tris(card)], 256)
    rng = np.random.default_rng(0)
    y = np.column_stack([rng.uniform(-0.5, 0.5, 600), rng.uniform(-0.5, 0.5, 600), np.zeros(600)])
    c = (np.arange(40) + 0.5) / 40 * 2 * A - A
    sx, sy = np.meshgrid(c, c, indexing="ij")
    ref = _mask_reference(rays, y, np.column_stack([sx.ravel(), sy.ravel(), np.full(sx.size, ZS)]))
    err = np.abs(mask.visibility(y) - ref)
    assert mask.v.shape == (256, 256)
    assert err.max() <= 0.03, err.max()
    assert err.mean() <= 0.004
    assert np.abs(solid.visibility(y) - ref).max() > 0.5      # a solid card is another shadow


def _solve(path, **kw):
    from texvis_bake.config import SolverConfig
    from texvis_bake.prepare import prepare
    from texvis_bake.solve.solver import solve

    scene = read_scene(path)
    return scene, solve(prepare(scene), dataclasses.replace(SolverConfig(quality="low"), **kw))


def _floor_points(scene, n=400, seed=1):
    from texvis_bake.reference import sample_surface_points

    floor = np.array([scene.object_names[o].endswith("floor") for o in scene.tri_object])
    return sample_surface_points(scene, n, seed=seed, tri_mask=floor)


@pytest.mark.parametrize("how", ["constant", "texture"])
def test_fully_transparent_card_casts_no_shadow(tmp_path, how):
    if how == "texture":
        write_rgba_png(tmp_path / "clear.png", np.zeros((8, 8)))
        path = write_card_usd(tmp_path / "card.usda", texture="clear.png", light=True)
    else:
        path = write_card_usd(tmp_path / "card.usda", texture=None, opacity=0.0, light=True)
    from texvis_bake.reference import ReferenceEstimator
    from texvis_bake.solve.exposure import luminance

    bare = write_card_usd(tmp_path / "bare.usda", card=False, light=True)
    scene, sol = _solve(path)
    bscene, bsol = _solve(bare)
    tri, bary = _floor_points(bscene)
    # The floor is the first mesh of both files: the same triangles. The reference is the
    # floor's light with no card at all (a solid card's umbra would be ~0.5 of display white).
    ref = luminance(ReferenceEstimator(bscene, bsol.prepared.rays).radiosity(tri, bary, samples=256, seed=3).radiosity)
    got, bare_got = luminance(sol.evaluate(tri, bary)), luminance(bsol.evaluate(tri, bary))
    err = np.abs(got - ref) / sol.params.display_white_w_m2
    assert got.mean() / bare_got.mean() == pytest.approx(1.0, abs=0.01)
    assert err.mean() < 0.01 and err.max() < 0.05, (err.mean(), err.max())
    assert sol.prepared.rays.cutout_rays > 0


def test_half_cut_card_shadow_matches_the_reference(tmp_path):
    """Floor under a card whose -x half is cut away, solved with convolution links (blockers
    drawn from the alpha), against the Monte Carlo reference (rays through the alpha)."""
    from texvis_bake.reference import ReferenceEstimator
    from texvis_bake.solve.exposure import luminance

    write_rgba_png(tmp_path / "card.png", HALF)
    scene, sol = _solve(write_card_usd(tmp_path / "card.usda", light=True), quality="medium")
    tri, bary = _floor_points(scene, 300)
    ref = luminance(ReferenceEstimator(scene, sol.prepared.rays).radiosity(tri, bary, samples=256, seed=3).radiosity)
    got = luminance(sol.evaluate(tri, bary))
    err = np.abs(got - ref) / sol.params.display_white_w_m2
    assert err.mean() < 0.02, err.mean()
    p = np.einsum("ij,ijk->ik", bary, scene.positions[scene.triangles[tri]])
    under_gap = (p[:, 0] < -0.15) & (np.abs(p[:, 2]) < 0.3)
    under_leaf = (p[:, 0] > 0.15) & (np.abs(p[:, 2]) < 0.3)
    assert got[under_gap].mean() > 3 * got[under_leaf].mean()


def test_bake_report_preview_and_outputs_keep_the_cutout(tmp_path, samples_dir):
    import json

    from texvis_bake.cli import main

    out, rep = tmp_path / "foliage.usda", tmp_path / "report.json"
    assert main(["bake", str(samples_dir / "foliage.usda"), "-o", str(out), "--report", str(rep),
                 "--quality", "draft", "--progress", "none"]) == 0
    r = json.loads(rep.read_text())["cutouts"]
    assert [s["material"] for s in r["surfaces"]] == ["/foliage/materials/leaves"]
    assert r["surfaces"][0]["alpha"] == "foliage_leaves.png" and 0.2 < r["surfaces"][0]["texture_coverage"] < 0.8
    assert r["rays"]["let_through_by_alpha"] > 0
    # The output's leaves are cut out the same way (its own mask texture, threshold 0.5).
    src, baked = read_scene(samples_dir / "foliage.usda"), read_scene(out)
    a = _cutout(src, "/foliage/materials/leaves")
    b = next(c for c in baked.material_cutout if c is not None)
    np.testing.assert_array_equal(a.present, b.present)
    from texvis_bake.preview.load import load_preview

    assert sum(c is not None for c in load_preview(out).cutout) == 1


def test_links_mode_refuses_cutouts(tmp_path):
    from texvis_bake.errors import ConfigError

    with pytest.raises(ConfigError, match="cut-outs"):
        _solve(_leaf_card(tmp_path, light=True), indirect="links")
