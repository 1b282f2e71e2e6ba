"""Regenerate the bundled sample scenes (the .usda files next to this script).

    .venv/bin/python samples/make_samples.py

cornell_box.usda   The Cornell box (geometry from pablode/usd-assets "cornell-box", CC0, which is
                   Cornell's measured data), in centimeters (metersPerUnit 0.01, +Y up), with the
                   emissive ceiling quad replaced by a UsdLux RectLight of the same size and the
                   McGuire radiance (17, 12, 4). Each block is one connected mesh.
empty_box.usda     The Cornell box's walls and light without the blocks: concave edges only
                   (the sweep reads its error by distance to them).
occluder_floor.usda  A 2 m floor, a 0.5 m square occluder 0.5 m above it and a 0.5 m RectLight at
                   1.5 m: one soft shadow with umbra and penumbra.
office.usda        The furnished office of texvis_bake.bench.office (8 x 6 x 3 m, 11k triangles:
                   tiled floor, desks, chairs, monitors, a shelf, a cabinet) under two 1.2 x 0.6 m
                   RectLights: shadows of every sharpness, for convolution links. Meters.
window_room.usda   A 4 x 2.7 x 3 m room lit only through a 1.2 x 1.1 m window (a mullion cross in a
                   20 cm reveal) by a constant DomeLight (a uniform overcast sky), with a table.
window_room_sky.usda  The same room under a textured DomeLight: window_room_sky.exr, a 256 x 128
                   lat-long clear sky (blue zenith, bright horizon, dark ground) with a sun at 30
                   degrees elevation shining through the window onto the floor. Meters.
foliage.usda       A potted plant of 10 double-sided leaf cards (foliage_leaves.png: RGBA, leaves cut
                   out by alpha, opacityThreshold 0.5) over a 3 m floor under a 0.15 m RectLight at
                   2.2 m: shadows of leaves, not of cards. Meters.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

HERE = Path(__file__).resolve().parent

# Cornell box corner data in cm (pablode/usd-assets cornell-box, values x10), +Y up.
WALLS = {
    "floor": ("white", [(55.28, 0, 0), (0, 0, 0), (0, 0, 55.92), (54.96, 0, 55.92)]),
    "ceiling": ("white", [(55.6, 54.88, 0), (55.6, 54.88, 55.92), (0, 54.88, 55.92), (0, 54.88, 0)]),
    "back_wall": ("white", [(0, 0, 55.92), (0, 54.88, 55.92), (55.6, 54.88, 55.92), (54.96, 0, 55.92)]),
    "left_wall": ("red", [(55.28, 0, 0), (54.96, 0, 55.92), (55.6, 54.88, 55.92), (55.6, 54.88, 0)]),
    "right_wall": ("green", [(0, 0, 55.92), (0, 0, 0), (0, 54.88, 0), (0, 54.88, 55.92)]),
}
SHORT_BLOCK = [(13.0, 6.5), (29.0, 11.4), (24.0, 27.2), (8.2, 22.5)], 16.5
TALL_BLOCK = [(42.3, 24.7), (47.2, 40.6), (31.4, 45.6), (26.5, 29.6)], 33.0
MATERIALS = {"white": (0.725, 0.71, 0.68), "red": (0.63, 0.065, 0.05), "green": (0.14, 0.45, 0.091),
             "grey": (0.5, 0.5, 0.5)}


def _material(stage: Usd.Stage, root: str, name: str, rgb) -> UsdShade.Material:
    mat = UsdShade.Material.Define(stage, f"{root}/materials/{name}")
    sh = UsdShade.Shader.Define(stage, f"{root}/materials/{name}/preview")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*rgb))
    sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def _mesh(stage, path, points, faces, material, inward_to=None, outward_from=None):
    """A mesh whose faces are oriented toward ``inward_to`` or away from ``outward_from``."""
    pts = np.asarray(points, dtype=np.float64)
    fixed = []
    for f in faces:
        v = pts[list(f)]
        n = np.cross(v[1] - v[0], v[2] - v[0])
        c = v.mean(axis=0)
        want = (np.asarray(inward_to) - c) if inward_to is not None else (c - np.asarray(outward_from))
        fixed.append(list(f) if np.dot(n, want) > 0 else list(f)[::-1])
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
    mesh.CreateFaceVertexCountsAttr([len(f) for f in fixed])
    mesh.CreateFaceVertexIndicesAttr([i for f in fixed for i in f])
    mesh.CreateSubdivisionSchemeAttr("none")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def _new_stage(path: Path, comment: str, meters_per_unit: float, root: str) -> Usd.Stage:
    """A +Y-up stage with its default prim ``root``."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetMetadata("comment", comment)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, root).GetPrim())
    return stage


def _camera(stage, path, focal, aperture, clipping, translate, rotate_op, angle):
    """A camera at ``translate`` turned by ``angle`` degrees with ``rotate_op`` (AddRotateXOp...)."""
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateFocalLengthAttr(focal)
    cam.CreateHorizontalApertureAttr(aperture[0])
    cam.CreateVerticalApertureAttr(aperture[1])
    cam.CreateClippingRangeAttr(Gf.Vec2f(*clipping))
    xf = UsdGeom.Xformable(cam)
    xf.AddTranslateOp().Set(Gf.Vec3d(*translate))
    getattr(xf, rotate_op)().Set(angle)


def _block(stage, path, footprint, height, material):
    base = [(x, 0.0, z) for x, z in footprint]
    top = [(x, height, z) for x, z in footprint]
    pts = base + top
    faces = [(4, 5, 6, 7)] + [(i, (i + 1) % 4, 4 + (i + 1) % 4, 4 + i) for i in range(4)]
    centre = np.mean(pts, axis=0)
    return _mesh(stage, path, pts, faces, material, outward_from=centre)


def cornell(path: Path, root: str = "/cornell_box", blocks: bool = True) -> None:
    what = "Cornell box" if blocks else "The empty Cornell box (its walls, no blocks)"
    stage = _new_stage(path, f"{what} (CC0 geometry: pablode/usd-assets cornell-box, "
                       "Cornell University measured data) lit by a UsdLux RectLight. Units: cm.", 0.01, root)
    mats = {k: _material(stage, root, k, v) for k, v in MATERIALS.items() if k != "grey"}
    centre = (27.8, 27.4, 27.96)
    for name, (mat, quad) in WALLS.items():
        _mesh(stage, f"{root}/{name}", quad, [(0, 1, 2, 3)], mats[mat], inward_to=centre)
    if blocks:
        _block(stage, f"{root}/short_block", *SHORT_BLOCK, mats["white"])
        _block(stage, f"{root}/tall_block", *TALL_BLOCK, mats["white"])
    light = UsdLux.RectLight.Define(stage, f"{root}/light")
    light.CreateWidthAttr(13.0)      # x: 21.3 .. 34.3 cm
    light.CreateHeightAttr(10.5)     # z: 22.7 .. 33.2 cm
    light.CreateIntensityAttr(17.0)
    light.CreateColorAttr(Gf.Vec3f(1.0, 12.0 / 17.0, 4.0 / 17.0))
    light.CreateNormalizeAttr(False)
    xf = UsdGeom.Xformable(light)
    xf.AddTranslateOp().Set(Gf.Vec3d(27.8, 54.8, 27.95))   # 0.8 mm below the ceiling
    xf.AddRotateXOp().Set(-90.0)                            # emit along -Y (down)
    # Looking along +Z into the box.
    _camera(stage, f"{root}/camera", 35.0, (25.0, 25.0), (1.0, 1000.0), (27.8, 27.3, -80.0), "AddRotateYOp", 180.0)
    stage.GetRootLayer().Save()


def empty_box(path: Path) -> None:
    cornell(path, root="/empty_box", blocks=False)


def occluder_floor(path: Path) -> None:
    root = "/occluder_floor"
    stage = _new_stage(path, "A square occluder over a floor under a RectLight (meters).", 1.0, root)
    grey = _material(stage, root, "grey", MATERIALS["grey"])
    white = _material(stage, root, "white", MATERIALS["white"])
    floor = [(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)]
    _mesh(stage, f"{root}/floor", floor, [(0, 1, 2, 3)], grey, inward_to=(0, 1, 0))
    # The occluder is a thin box (1 cm) so that it has a top, a bottom and sides.
    s, y0, y1 = 0.25, 0.5, 0.51
    _block(stage, f"{root}/occluder", [(-s, -s), (s, -s), (s, s), (-s, s)], y1 - y0, white)
    UsdGeom.Xformable(stage.GetPrimAtPath(f"{root}/occluder")).AddTranslateOp().Set(Gf.Vec3d(0, y0, 0))
    light = UsdLux.RectLight.Define(stage, f"{root}/light")
    light.CreateWidthAttr(0.5)
    light.CreateHeightAttr(0.5)
    light.CreateIntensityAttr(20.0)
    xf = UsdGeom.Xformable(light)
    xf.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.5, 0.0))
    xf.AddRotateXOp().Set(-90.0)
    stage.GetRootLayer().Save()


def office(path: Path) -> None:
    import sys

    sys.path.insert(0, str(HERE.parent))
    from texvis_bake.bench.office import MATERIALS as OFFICE_MATERIALS
    from texvis_bake.bench.office import office_parts

    root = "/office"
    stage = _new_stage(path, "A furnished office (texvis_bake.bench.office) under two RectLights. Meters.", 1.0, root)
    mats = {k: _material(stage, root, k, v) for k, v in OFFICE_MATERIALS.items()}
    for name, quads, mat in office_parts():
        prim = f"{root}/" + name.replace("/", "_")
        if mat == "light":
            q = quads[0]
            centre = q.mean(axis=0)
            light = UsdLux.RectLight.Define(stage, prim)
            light.CreateWidthAttr(float(np.linalg.norm(q[1] - q[0])))
            light.CreateHeightAttr(float(np.linalg.norm(q[3] - q[0])))
            light.CreateIntensityAttr(40.0)
            xf = UsdGeom.Xformable(light)
            xf.AddTranslateOp().Set(Gf.Vec3d(*centre))
            xf.AddRotateXOp().Set(-90.0)
            continue
        pts = quads.reshape(-1, 3)
        mesh = UsdGeom.Mesh.Define(stage, prim)
        mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
        mesh.CreateFaceVertexCountsAttr([4] * len(quads))
        mesh.CreateFaceVertexIndicesAttr(list(range(len(pts))))
        mesh.CreateSubdivisionSchemeAttr("none")
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mats[mat])
    _camera(stage, f"{root}/camera", 18.0, (25.0, 18.0), (0.05, 100.0), (4.0, 2.2, 6.8), "AddRotateXOp", -20.0)
    stage.GetRootLayer().Save()


ROOM = (4.0, 2.7, 3.0)                     # x, y (up), z in meters; the window is in the z = 0 wall
WINDOW = (1.4, 2.6, 0.9, 2.0)              # x0, x1, y0, y1 of the opening
REVEAL = 0.2                               # wall thickness at the opening (m)
SUN_TO = np.array([0.35, 0.5, -0.79])      # toward the sun: 30 degrees up, outside the window


def _quad_mesh(stage, path, quads, material, inward_to=None, outward_from=None):
    pts = np.asarray(quads, dtype=np.float64).reshape(-1, 3)
    faces = [tuple(range(4 * i, 4 * i + 4)) for i in range(len(quads))]
    return _mesh(stage, path, pts, faces, material, inward_to=inward_to, outward_from=outward_from)


def _box_quads(lo, hi):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    return [[(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0)],
            [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)],
            [(x0, y0, z0), (x0, y1, z0), (x0, y1, z1), (x0, y0, z1)],
            [(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)],
            [(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)],
            [(x0, y1, z0), (x1, y1, z0), (x1, y1, z1), (x0, y1, z1)]]


def _oriented_box(stage, path, lo, hi, material, drop_bottom=False):
    """A closed box as one mesh, faces outward (``drop_bottom`` leaves out the face at y0)."""
    quads = _box_quads(lo, hi)
    if drop_bottom:
        quads = quads[:4] + quads[5:]
    return _quad_mesh(stage, path, quads, material, outward_from=(np.add(lo, hi) / 2))


def window_room(path: Path, texture: str | None = None) -> None:
    root = "/window_room"
    what = "a textured DomeLight (a clear sky with a sun)" if texture else "a constant DomeLight (overcast)"
    stage = _new_stage(path, f"A room lit through a window by {what}. Meters.", 1.0, root)
    white = _material(stage, root, "white", (0.75, 0.75, 0.72))
    floor_m = _material(stage, root, "floor", (0.45, 0.35, 0.25))
    frame_m = _material(stage, root, "frame", (0.6, 0.6, 0.6))
    wx, wy, wz = ROOM
    x0, x1, y0, y1 = WINDOW
    centre = (wx / 2, wy / 2, wz / 2)
    _quad_mesh(stage, f"{root}/floor", [[(0, 0, 0), (wx, 0, 0), (wx, 0, wz), (0, 0, wz)]], floor_m, inward_to=centre)
    walls = [[(0, wy, 0), (wx, wy, 0), (wx, wy, wz), (0, wy, wz)],           # ceiling
             [(0, 0, wz), (wx, 0, wz), (wx, wy, wz), (0, wy, wz)],           # back
             [(0, 0, 0), (0, wy, 0), (0, wy, wz), (0, 0, wz)],               # left
             [(wx, 0, 0), (wx, wy, 0), (wx, wy, wz), (wx, 0, wz)],           # right
             # the window wall around its opening
             [(0, 0, 0), (wx, 0, 0), (wx, y0, 0), (0, y0, 0)],
             [(0, y1, 0), (wx, y1, 0), (wx, wy, 0), (0, wy, 0)],
             [(0, y0, 0), (x0, y0, 0), (x0, y1, 0), (0, y1, 0)],
             [(x1, y0, 0), (wx, y0, 0), (wx, y1, 0), (x1, y1, 0)]]
    _quad_mesh(stage, f"{root}/walls", walls, white, inward_to=centre)
    r = -REVEAL
    opening = ((x0 + x1) / 2, (y0 + y1) / 2, r / 2)
    reveal = [[(x0, y0, r), (x1, y0, r), (x1, y0, 0), (x0, y0, 0)],
              [(x0, y1, r), (x1, y1, r), (x1, y1, 0), (x0, y1, 0)],
              [(x0, y0, r), (x0, y1, r), (x0, y1, 0), (x0, y0, 0)],
              [(x1, y0, r), (x1, y1, r), (x1, y1, 0), (x1, y0, 0)]]
    _quad_mesh(stage, f"{root}/reveal", reveal, white, inward_to=opening)
    xm, ym, b = (x0 + x1) / 2, (y0 + y1) / 2, 0.03
    _oriented_box(stage, f"{root}/mullion_vertical", (xm - b, y0, -0.12), (xm + b, y1, -0.06), frame_m)
    _oriented_box(stage, f"{root}/mullion_horizontal", (x0, ym - b, -0.12), (x1, ym + b, -0.06), frame_m)
    # A table: a 5 cm top on four legs (standing on the floor: no bottom faces).
    tx0, tx1, tz0, tz1, top, leg = 1.3, 2.5, 1.4, 2.2, 0.75, 0.05
    _oriented_box(stage, f"{root}/table_top", (tx0, top - 0.05, tz0), (tx1, top, tz1), white)
    for i, (lx, lz) in enumerate(((tx0, tz0), (tx1 - leg, tz0), (tx0, tz1 - leg), (tx1 - leg, tz1 - leg))):
        _oriented_box(stage, f"{root}/table_leg{i}", (lx, 0.0, lz), (lx + leg, top - 0.05, lz + leg), white,
                      drop_bottom=True)
    dome = UsdLux.DomeLight.Define(stage, f"{root}/sky")
    if texture:
        dome.CreateTextureFileAttr(Sdf.AssetPath(texture))
        dome.CreateTextureFormatAttr("latlong")
        dome.CreateIntensityAttr(1.0)
    else:
        dome.CreateIntensityAttr(1.0)
        dome.CreateColorAttr(Gf.Vec3f(0.9, 0.95, 1.0))
    # From the back wall toward the window.
    _camera(stage, f"{root}/camera", 14.0, (25.0, 18.0), (0.05, 100.0), (2.0, 1.6, 2.9), "AddRotateXOp", -10.0)
    stage.GetRootLayer().Save()


def window_room_sky(path: Path) -> None:
    from texvis_bake.bench.sky import sky_map
    from texvis_bake.io.images import write_exr

    exr = path.with_suffix(".exr")
    write_exr(exr, sky_map(SUN_TO), overwrite=True)
    window_room(path, texture=f"./{exr.name}")


def foliage(path: Path) -> None:
    import sys

    sys.path.insert(0, str(HERE.parent))
    from texvis_bake.bench.foliage import leaf_material, plant_cards, write_leaf_png

    root = "/foliage"
    stage = _new_stage(path, "A potted plant of alpha-cut-out leaf cards under a RectLight. Meters.", 1.0, root)
    png = path.with_name("foliage_leaves.png")
    write_leaf_png(png)
    floor_m = _material(stage, root, "floor", (0.55, 0.55, 0.52))
    pot_m = _material(stage, root, "pot", (0.55, 0.3, 0.2))
    stem_m = _material(stage, root, "stem", (0.3, 0.25, 0.12))
    leaves = leaf_material(stage, f"{root}/materials/leaves", f"./{png.name}")
    _quad_mesh(stage, f"{root}/floor", [[(-1.5, 0, -1.5), (1.5, 0, -1.5), (1.5, 0, 1.5), (-1.5, 0, 1.5)]], floor_m,
               inward_to=(0, 1, 0))
    _oriented_box(stage, f"{root}/pot", (-0.15, 0.0, -0.15), (0.15, 0.35, 0.15), pot_m, drop_bottom=True)
    _oriented_box(stage, f"{root}/stem", (-0.015, 0.35, -0.015), (0.015, 0.75, 0.015), stem_m)
    cards = plant_cards(10, base=(0.0, 0.4, 0.0))
    mesh = UsdGeom.Mesh.Define(stage, f"{root}/leaf_cards")
    mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in cards.reshape(-1, 3)])
    mesh.CreateFaceVertexCountsAttr([4] * len(cards))
    mesh.CreateFaceVertexIndicesAttr(list(range(4 * len(cards))))
    mesh.CreateSubdivisionSchemeAttr("none")
    mesh.CreateDoubleSidedAttr(True)
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set([Gf.Vec2f(*uv) for _ in cards for uv in ((0, 0), (1, 0), (1, 1), (0, 1))])
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(leaves)
    light = UsdLux.RectLight.Define(stage, f"{root}/light")
    light.CreateWidthAttr(0.15)
    light.CreateHeightAttr(0.15)
    light.CreateIntensityAttr(250.0)
    xf = UsdGeom.Xformable(light)
    xf.AddTranslateOp().Set(Gf.Vec3d(-0.5, 2.2, -0.4))
    xf.AddRotateXOp().Set(-90.0)
    _camera(stage, f"{root}/camera", 18.0, (24.0, 18.0), (0.05, 100.0), (0.0, 2.6, 2.6), "AddRotateXOp", -42.0)
    stage.GetRootLayer().Save()


if __name__ == "__main__":
    for fn, name in ((cornell, "cornell_box.usda"), (empty_box, "empty_box.usda"),
                     (occluder_floor, "occluder_floor.usda"), (office, "office.usda"),
                     (window_room, "window_room.usda"), (window_room_sky, "window_room_sky.usda"),
                     (foliage, "foliage.usda")):
        out = HERE / name
        if out.exists():
            out.unlink()
        fn(out)
        print("wrote", out)
