"""Prepare stage: polygons, clusters, subdivision and point location."""
from __future__ import annotations

import numpy as np
import pytest

from texvis_bake.prepare import prepare
from texvis_bake.prepare.elements import child_polygons, descend, quad_inverse_bilinear
from texvis_bake.prepare.hierarchy import CLUSTER, ELEMENT
from texvis_bake.scene import SceneBuilder


def _grid_scene(n=3):
    """An n x n grid of quads (triangulated) as one object, plus a separate small box."""
    import trimesh

    b = SceneBuilder("<grid>")
    m = b.material("m", (0.5, 0.5, 0.5))
    xs = np.linspace(0, 1, n + 1)
    pts = np.array([[x, 0, z] for z in xs for x in xs])
    tris = []
    for j in range(n):
        for i in range(n):
            a, b_, c, d = j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i
            tris += [[a, d, c], [a, c, b_]]                         # +y facing
    b.add_mesh("grid", pts, tris, m)
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    b.add_mesh("box", np.asarray(box.vertices) + [0.5, 0.5, 0.5], box.faces, m)
    # A degenerate (zero-area) triangle is removed and counted.
    b.add_mesh("sliver", [[0, 1, 0], [1, 1, 0], [2, 1, 0]], [[0, 1, 2]], m)
    return b.build()


def test_coplanar_triangle_pairs_become_quads_and_zero_area_is_removed():
    s = _grid_scene(3)
    assert s.removed_zero_area == 1
    p = prepare(s).hierarchy.patches
    grid = p.object == 0
    assert grid.sum() == 9 and np.all(p.nverts[grid] == 4)
    assert np.allclose(p.area[grid], 1 / 9)
    assert np.all(p.normal[grid][:, 1] > 0.999)
    box = p.object == 1
    assert box.sum() == 6 and np.all(p.nverts[box] == 4)


def test_clusters_group_connected_objects_first():
    h = prepare(_grid_scene(4)).hierarchy
    nd = h.nodes
    n = nd.n
    objects = np.nonzero(nd.is_object[:n])[0]
    assert len(objects) >= 2
    for c in objects:                                              # object clusters hold one object
        assert nd.kind[c] == CLUSTER
        lo, hi = nd.patch_lo[c], nd.patch_hi[c]
        assert len(np.unique(h.patches.object[lo:hi])) == 1
    tops = [c for c in objects if not nd.is_object[nd.parent[c]]]
    assert sorted(len(np.unique(h.patches.object[nd.patch_lo[c]:nd.patch_hi[c]])) for c in tops) == [1, 1]
    assert not nd.is_object[h.root]
    # Children are contiguous and their patch ranges tile their parent's.
    for c in np.nonzero(nd.kind[:n] == CLUSTER)[0]:
        kids = nd.first_child[c] + np.arange(nd.n_children[c])
        assert np.all(nd.parent[kids] == c)
        assert nd.patch_lo[kids].min() == nd.patch_lo[c] and nd.patch_hi[kids].max() == nd.patch_hi[c]
        assert nd.area[kids].sum() == pytest.approx(nd.area[c])


def test_subdivision_tiles_the_parent_and_descend_finds_the_child():
    rng = np.random.default_rng(0)
    quad = np.array([[[0, 0, 0], [2, 0, 0], [2.5, 0, 1.5], [0.2, 0, 1.0]]], dtype=float)
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 1]]], dtype=float)
    for poly, nv in ((quad, 4), (tri, 3)):
        kids = child_polygons(poly, np.array([nv]))[0]
        from texvis_bake.prepare.elements import polygon_centroid_area

        _, a = polygon_centroid_area(kids, np.full(4, nv))
        _, a0 = polygon_centroid_area(poly, np.array([nv]))
        assert a.sum() == pytest.approx(a0[0])
    # Quads: the point located by (u, w) lies in the child descend picks.
    v = quad[0]
    uw = rng.random((200, 2))
    pts = ((1 - uw[:, :1]) * (1 - uw[:, 1:]) * v[0] + uw[:, :1] * (1 - uw[:, 1:]) * v[1]
           + uw[:, :1] * uw[:, 1:] * v[2] + (1 - uw[:, :1]) * uw[:, 1:] * v[3])
    back = quad_inverse_bilinear(np.repeat(quad, 200, 0), pts)
    assert np.allclose(back, uw, atol=1e-9)
    child, _ = descend(np.full(200, 4), np.column_stack([uw, np.zeros(200)]))
    expect = np.where(uw[:, 1] < 0.5, np.where(uw[:, 0] < 0.5, 0, 1), np.where(uw[:, 0] < 0.5, 3, 2))
    assert np.array_equal(child, expect)


def test_point_instancer(tmp_path):
    from pxr import Gf, Usd, UsdGeom, Vt

    from texvis_bake.io import read_scene

    path = tmp_path / "pi.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    inst = UsdGeom.PointInstancer.Define(stage, "/PI")
    proto = UsdGeom.Mesh.Define(stage, "/PI/protos/tri")
    proto.CreatePointsAttr([Gf.Vec3f(0, 0, 0), Gf.Vec3f(1, 0, 0), Gf.Vec3f(0, 1, 0)])
    proto.CreateFaceVertexCountsAttr([3])
    proto.CreateFaceVertexIndicesAttr([0, 1, 2])
    inst.CreatePrototypesRel().SetTargets([proto.GetPath()])
    inst.CreateProtoIndicesAttr(Vt.IntArray([0, 0, 0]))
    inst.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(5, 0, 0), Gf.Vec3f(10, 0, 0)]))
    light = __import__("pxr.UsdLux", fromlist=["x"]).SphereLight.Define(stage, "/L")
    light.CreateRadiusAttr(0.1)
    stage.GetRootLayer().Save()
    s = read_scene(path)
    tri_objs = [i for i, n in enumerate(s.object_names) if n.startswith("/PI[")]
    assert len(tri_objs) == 3
    xs = sorted(float(s.positions[s.triangles[s.tri_object == o]][..., 0].min()) for o in tri_objs)
    assert xs == pytest.approx([0, 5, 10])


def test_evaluate_is_the_leaf_value_at_centroids():
    from texvis_bake.config import SolverConfig
    from texvis_bake.io import read_scene
    from texvis_bake.solve.solver import solve
    from texvis_bake.bake.vertex_colors import locate_on_triangles
    from conftest import SAMPLES

    sol = solve(prepare(read_scene(SAMPLES / "occluder_floor.usda")), SolverConfig())
    nd = sol.hierarchy.nodes
    n = nd.n
    leaves = np.nonzero((nd.n_children[:n] == 0) & (nd.kind[:n] == ELEMENT))[0]
    leaves = leaves[~sol.hierarchy.patches.is_back[nd.patch[leaves]]][:500]
    tri, bary = locate_on_triangles(sol, nd.patch[leaves], nd.centre[leaves])
    node, _ = sol.locate(tri, bary)
    assert np.array_equal(node, leaves)
    assert np.allclose(sol.evaluate(tri, bary, smooth=False), sol.b[leaves])


class _Tree:
    def __init__(self, children, is_object):
        self.children, self.is_object = children, is_object


def _bvh_by_recursion(items, centroids, is_object):
    """The median-split tree written as the plain recursion (the definition)."""
    from texvis_bake.prepare.hierarchy import LEAF_ITEMS

    if len(items) <= LEAF_ITEMS:
        return _Tree(list(items), is_object)
    groups = [np.arange(len(items))]
    for _ in range(3):
        nxt = []
        for g in groups:
            if len(g) <= 1:
                nxt.append(g)
                continue
            c = centroids[g]
            axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
            order = g[np.argsort(c[:, axis], kind="stable")]
            nxt.extend([order[: len(order) // 2], order[len(order) // 2:]])
        groups = nxt
    children = []
    for g in groups:
        if len(g) == 1:
            children.append(items[int(g[0])])
        elif len(g):
            children.append(_bvh_by_recursion([items[int(i)] for i in g], centroids[g], is_object))
    return _Tree(children, is_object)


def _tables_by_recursion(cen, comp):
    """The cluster tree's tables by the definition: a tree per connected piece, one over the
    pieces, patches numbered depth-first, nodes breadth-first."""
    order = np.argsort(comp, kind="stable")
    pieces = np.split(order, np.nonzero(np.diff(comp[order]))[0] + 1)
    top, top_cen = [], []
    for piece in pieces:
        top.append(int(piece[0]) if len(piece) == 1 else _bvh_by_recursion([int(i) for i in piece], cen[piece], True))
        top_cen.append(cen[piece].sum(axis=0) / len(piece))
    root = _bvh_by_recursion(top, np.asarray(top_cen), False)
    dfs, stack = [], [root]
    while stack:
        t = stack.pop()
        if isinstance(t, _Tree):
            stack.extend(reversed(t.children))
        else:
            dfs.append(t)
    new_id = np.empty(len(cen), np.int64)
    new_id[dfs] = np.arange(len(cen))
    queue, rows = [root], [(1, -1, 0, -1, False)]
    first, count = [], []
    for head, t in enumerate(queue):       # the queue grows while it is read
        if not isinstance(t, _Tree):
            first.append(-1)
            count.append(0)
            continue
        first.append(len(queue))
        count.append(len(t.children))
        for c in t.children:
            queue.append(c)
            tree = isinstance(c, _Tree)
            rows.append((1 if tree else 0, head, rows[head][2] + 1, -1 if tree else int(new_id[c]),
                         c.is_object if tree else False))
    kind, parent, depth, patch_of, is_obj = (np.array(col) for col in zip(*rows))
    return dfs, kind, parent, depth, patch_of, is_obj, first, count


@pytest.mark.parametrize("n, ties", [(9, False), (1000, False), (5000, True)])
def test_array_bvh_builds_the_tree_of_the_recursion(n, ties):
    from texvis_bake.prepare.hierarchy import LEAF_ITEMS, _cluster_tree

    rng = np.random.default_rng(n)
    cen = rng.random((n, 3)) * [4.0, 1.0, 2.0]
    if ties:                                  # many equal coordinates: the stable order decides
        cen = np.round(cen * 3) / 3
    # Pieces of every size: single patches, small pieces, large ones (their ids interleaved).
    kind = rng.integers(0, 3, n)
    comp = np.where(kind == 0, np.arange(n) + 2 * n,                 # pieces of one patch
                    np.where(kind == 1, rng.integers(0, n // 5 + 1, n),  # about 1.7 patches
                             rng.integers(0, n // 40 + 1, n) + n))        # about 13 patches
    comp = np.searchsorted(np.unique(comp), comp).astype(np.int64)
    sizes = np.bincount(comp)
    assert (sizes == 1).any() and ((sizes > 1) & (sizes <= 8)).any() and (n < 100 or (sizes > 8).any())
    order = np.argsort(comp, kind="stable")
    bounds = np.concatenate([[0], np.nonzero(np.diff(comp[order]))[0] + 1, [n]]).astype(np.int64)
    got = _cluster_tree(cen, order, bounds, LEAF_ITEMS)
    want = _tables_by_recursion(cen, comp)
    for g, w in zip(got, want):
        assert np.array_equal(np.asarray(g), np.asarray(w))
