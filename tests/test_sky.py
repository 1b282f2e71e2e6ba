"""Sky light (UsdLux.DomeLight): the furnace cases, the map's orientation, the error cases and a
room lit through its window against the independent estimator."""
from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SAMPLES

from texvis_bake.config import SolverConfig
from texvis_bake.errors import ReadError
from texvis_bake.io import read_scene
from texvis_bake.io.images import write_exr
from texvis_bake.prepare import prepare
from texvis_bake.prepare.sky import sky_sources
from texvis_bake.reference import ReferenceEstimator, sample_surface_points
from texvis_bake.scene import SceneBuilder, latlong_directions, latlong_pixel_directions, latlong_solid_angles
from texvis_bake.solve.solver import solve

RHO = 0.5
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def _open_floor(sky_rgb=(1.0, 1.0, 1.0), closed: bool = False):
    """A 10 m floor facing +Y under a constant sky; ``closed`` puts it inside a 10 m box whose
    walls face inward."""
    b = SceneBuilder("<sky>")
    grey = b.material("grey", (RHO, RHO, RHO))
    s = 5.0
    b.add_mesh("floor", [[-s, 0, -s], [s, 0, -s], [s, 0, s], [-s, 0, s]], [[0, 2, 1], [0, 3, 2]], grey)
    if closed:
        c = np.array([[x, y, z] for x in (-s, s) for y in (0.0, 2 * s) for z in (-s, s)])
        # Corner i is (x, y, z) = bits (4, 2, 1) of i; the floor is the sixth side.
        quads = [(1, 3, 7, 5), (0, 4, 6, 2), (2, 6, 7, 3), (0, 2, 3, 1), (4, 5, 7, 6)]
        tris = []
        for q in quads:
            a, bb, cc, d = q
            for t in ((a, bb, cc), (a, cc, d)):
                v = c[list(t)]
                n = np.cross(v[1] - v[0], v[2] - v[0])
                inward = np.array([0, s, 0]) - v.mean(axis=0)
                tris.append(list(t) if n @ inward > 0 else list(t)[::-1])
        b.add_mesh("box", c, tris, grey)
    b.add_sky("sky", np.asarray(sky_rgb, dtype=np.float32).reshape(1, 1, 3), np.eye(3))
    return b.build()


def _floor_points(scene, n=64, seed=0):
    return sample_surface_points(scene, n, seed=seed, tri_mask=scene.tri_object == 0)


def test_constant_sky_on_an_open_floor_gives_pi_L():
    """The furnace: a floor under a sky of radiance L receives E = pi L (within 1 %), in the
    solution and in the reference estimator."""
    L = np.array([1.0, 0.5, 0.25])
    scene = _open_floor(L)
    prepared = prepare(scene)
    solution = solve(prepared, SolverConfig(quality="draft"))
    tri, bary = _floor_points(scene)
    want = RHO * math.pi * L
    got = solution.evaluate(tri, bary)
    assert np.allclose(got, want, rtol=0.01), (got.min(axis=0), got.max(axis=0), want)
    ref = ReferenceEstimator(scene, prepared.rays).direct_radiosity(tri[:8], bary[:8], samples=4000, seed=1)
    assert np.allclose(ref.radiosity, want, rtol=0.01)


def test_a_closed_box_under_the_sky_gets_nothing():
    scene = _open_floor(closed=True)
    solution = solve(prepare(scene), SolverConfig(quality="draft"))
    tri, bary = sample_surface_points(scene, 200, seed=2)
    assert np.all(solution.evaluate(tri, bary) == 0.0)


def test_sky_sources_keep_the_power_and_find_the_sun():
    """The cones of a textured sky carry its irradiance on any plane (within 1 %), and a bright
    spot becomes a sun source pointing away from its direction."""
    h = 64
    d = latlong_pixel_directions(h, 2 * h)
    sun_dir = np.array([0.3, 0.6, -0.74])
    sun_dir /= np.linalg.norm(sun_dir)
    rad = np.where((d[..., 1:2] > 0), 1.0 + d[..., 1:2], 0.2) * np.array([1.0, 0.9, 0.8])
    rad = np.where(((d @ sun_dir) > math.cos(math.radians(4)))[..., None], 3000.0, rad).astype(np.float32)
    b = SceneBuilder("<sky map>")
    b.add_sky("sky", rad, np.eye(3))
    sky = b.build().skies[0]
    src = sky_sources([sky])
    assert src.is_sun.sum() == 1
    assert np.degrees(np.arccos(-src.direction[src.is_sun][0] @ sun_dir)) < 1.0
    rad, d = sky.grid(4 * h), latlong_directions(4 * h, 8 * h)        # a fine quadrature of the map's reading
    omega = latlong_solid_angles(4 * h, 8 * h)
    for normal in ([0, 1, 0], [1, 0, 0], [0, 0.6, 0.8], [0, -1, 0]):
        n = np.asarray(normal, dtype=float)
        want = (rad * (omega * np.maximum(d @ n, 0.0))[..., None]).sum(axis=(0, 1))
        got = (src.irradiance_w_m2 * np.maximum(-src.direction @ n, 0.0)[:, None]).sum(axis=0)
        assert np.allclose(got, want, rtol=0.01), (normal, got, want)


DOME = """#usda 1.0
(
    upAxis = "{up}"
    metersPerUnit = 1
)
def Xform "world"
{{
    def Mesh "floor"
    {{
        point3f[] points = [(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)]
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 3, 2, 1]
        uniform token subdivisionScheme = "none"
    }}
    def {schema} "sky"
    {{
        asset inputs:texture:file = @{texture}@
        token inputs:texture:format = "latlong"
        {extra}
    }}
}}
"""


def _dome_scene(tmp_path, up="Y", schema="DomeLight", extra="", texture="sky.exr"):
    f = tmp_path / "dome.usda"
    f.write_text(DOME.format(up=up, schema=schema, extra=extra, texture=texture))
    return f


def _spot_map(direction_in_map, h=32):
    d = latlong_pixel_directions(h, 2 * h)
    spot = (d @ np.asarray(direction_in_map, dtype=float)) > math.cos(math.radians(12))
    return np.where(spot[..., None], 500.0, 0.01).astype(np.float32) * np.ones(3, np.float32)


@pytest.mark.parametrize("up, schema, extra, want", [
    ("Y", "DomeLight", "", (0.0, 0.0, 1.0)),                       # the map's +Z is the world's
    ("Y", "DomeLight", "float xformOp:rotateY = 90\n        uniform token[] xformOpOrder = "
     "[\"xformOp:rotateY\"]", (1.0, 0.0, 0.0)),                   # turned: +Z -> +X
    ("Z", "DomeLight_1", "", (0.0, -1.0, 0.0)),                   # pole on the stage's +Z
])
def test_domelight_orientation_follows_the_openexr_layout_and_the_prim(tmp_path, up, schema, extra, want):
    """A spot toward the map's +Z (OpenEXR lat-long: longitude 0) lands where the prim's
    transform and the pole axis put it."""
    write_exr(tmp_path / "sky.exr", _spot_map((0.0, 0.0, 1.0)))
    scene = read_scene(_dome_scene(tmp_path, up, schema, extra))
    (sky,) = scene.skies
    src = sky_sources([sky])
    assert src.is_sun.sum() == 1
    toward = -src.direction[src.is_sun][0]
    assert np.degrees(np.arccos(np.clip(toward @ np.asarray(want), -1, 1))) < 2.0, toward


def test_domelight_with_a_missing_texture_is_a_read_error_naming_prim_and_file(tmp_path):
    with pytest.raises(ReadError) as err:
        read_scene(_dome_scene(tmp_path, texture="maps/no_such_sky.exr"))
    msg = str(err.value)
    assert "/world/sky" in msg and "no_such_sky.exr" in msg


@pytest.mark.slow
@pytest.mark.parametrize("sample, paths", [("window_room.usda", 64), ("window_room_sky.usda", 128)])
def test_window_room_sample_matches_the_reference_per_surface(sample, paths):
    """Sky through a window: the mean luminance of the floor, the walls, the window's reveal
    and mullions and the table top within 5 % of unbiased Monte Carlo (direct sky through the
    opening plus all bounces), under a constant sky and under a textured one with a sun. (The
    table's legs, 0.14 m^2 each in the table's shadow, are left out: see docs/accuracy.md.)"""
    scene = read_scene(SAMPLES / sample)
    prepared = prepare(scene)
    solution = solve(prepared, SolverConfig())
    # The sun's patch of floor and table lights the rest: too noisy for the first set of
    # indirect rays, traced again with more (solve.transport.rays_for_noise); the overcast is not.
    ind = solution.stats.indirect
    assert (ind["rays_per_leaf"] > ind["rays_per_leaf_first"]) == ("sky" in sample), ind
    est = ReferenceEstimator(scene, prepared.rays)
    for obj, name in enumerate(scene.object_names):
        if "table_leg" in name:
            continue
        tri, bary = sample_surface_points(scene, 300, seed=obj, tri_mask=scene.tri_object == obj)
        ref = est.radiosity(tri, bary, samples=paths, seed=obj).radiosity.mean(axis=0)
        ours = solution.evaluate(tri, bary).mean(axis=0)
        rel = abs(float((ours - ref) @ LUMINANCE) / float(ref @ LUMINANCE))
        assert rel < 0.05, f"{name}: solver {ours} vs reference {ref}"


def test_links_indirect_refuses_a_sky():
    from texvis_bake.errors import ConfigError

    with pytest.raises(ConfigError, match="DomeLight"):
        solve(prepare(_open_floor()), SolverConfig(quality="draft", indirect="links"))


def test_cluster_visibility_of_a_distant_light_is_its_members_cos_weighted_mean():
    """The visible share the refiner gives a cluster under a directional light (the sun and a
    sky cell of the textured window room) is the area x cos weighted mean visibility of its
    members, checked per cluster (the six largest) against 4096 independent random rays."""
    from texvis_bake.prepare.hierarchy import CLUSTER
    from texvis_bake.solve.links import CLUSTER_DISTANT_RAYS, cluster_distant_visibility

    prepared = prepare(read_scene(SAMPLES / "window_room_sky.usda"))
    h, dl, rays = prepared.hierarchy, prepared.directional, prepared.rays
    nd, pt = h.nodes, h.patches
    rng = np.random.default_rng(3)
    clusters = np.nonzero(nd.kind[:nd.n] == CLUSTER)[0]
    big = clusters[np.argsort(-(nd.patch_hi[clusters] - nd.patch_lo[clusters]))[:6]]
    lights = [int(np.argmax(dl.irradiance.max(axis=1))), int(np.argsort(-dl.irradiance.max(axis=1))[5])]
    for d in lights:
        got = cluster_distant_visibility(h, rays, big, np.full(len(big), d), dl)
        toward = -dl.direction[d]
        for c, v in zip(big, got):
            lo, hi = nd.patch_lo[c], nd.patch_hi[c]
            w = pt.area[lo:hi] * np.clip(pt.normal[lo:hi] @ toward, 0.0, None)
            if w.sum() <= 0:
                assert v < 0
                continue
            p = lo + rng.choice(hi - lo, 4096, p=w / w.sum())
            a, b = rng.random(4096), rng.random(4096)
            flip = a + b > 1
            a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
            v0 = pt.verts[p, 0]
            x = v0 + a[:, None] * (pt.verts[p, 1] - v0) + b[:, None] * (pt.verts[p, 2] - v0)
            quad = (pt.nverts[p] == 4) & (rng.random(4096) < 0.5)
            x[quad] = (v0 + a[:, None] * (pt.verts[p, 2] - v0) + b[:, None] * (pt.verts[p, 3] - v0))[quad]
            x += rays.epsilon_m * pt.normal[p]
            seen = 1.0 - rays.occluded(x, x + toward * 4.0 * h.diagonal_m).mean()
            # Three standard errors of 64 independent rays (the stratified ones do better).
            tol = 3.0 * math.sqrt(max(seen * (1 - seen), 0.01) / CLUSTER_DISTANT_RAYS)
            assert abs(v - seen) < tol, f"cluster {c} light {d}: {v:.3f} vs {seen:.3f}"
