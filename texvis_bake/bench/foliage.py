"""A potted plant of alpha-cut-out leaf cards (the foliage sample, ``samples/foliage.usda``).

:func:`leaf_texture` draws five leaves fanning out from the bottom of a square card (RGBA: green
leaves, alpha 1 on the leaves and 0 between them); :func:`plant_cards` places double-sided cards
around a stem, each turned about the vertical and leaning out, as game and film foliage is built.
"""
from __future__ import annotations

import numpy as np


def leaf_alpha(n: int = 256) -> np.ndarray:
    """(n,n) float32 in [0,1]: 1 on five elliptic leaves (with a cut along each midrib), row 0
    the image's top, leaves growing from the bottom centre."""
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n
    y = 1.0 - y                                   # st: v up
    alpha = np.zeros((n, n), dtype=bool)
    for ang in np.radians([-60.0, -30.0, 0.0, 30.0, 60.0]):
        d = np.array([np.sin(ang), np.cos(ang)])
        c = np.array([0.5, 0.04]) + 0.5 * d * (0.85 if ang == 0 else 0.7)
        rel = np.stack([x - c[0], y - c[1]], axis=-1)
        along = rel @ d
        across = rel @ np.array([-d[1], d[0]])
        size = 0.42 if ang == 0 else 0.34
        leaf = (along / size) ** 2 + (across / (0.33 * size)) ** 2 < 1.0
        leaf &= np.abs(across) > 0.006                # the midrib: a thin cut
        alpha |= leaf
    return alpha.astype(np.float32)


def leaf_texture(n: int = 256) -> np.ndarray:
    """(n,n,4) uint8 sRGB RGBA leaf card: green varying along the leaves, alpha from
    :func:`leaf_alpha` (the colour under alpha 0 is kept green so filtering does not darken)."""
    a = leaf_alpha(n)
    v = np.linspace(1.0, 0.0, n)[:, None] * np.ones((1, n))
    rgb = np.stack([0.18 + 0.10 * v, 0.42 + 0.18 * v, 0.10 + 0.05 * v], axis=-1)
    out = np.concatenate([rgb, a[..., None]], axis=-1)
    return np.round(255.0 * np.clip(out, 0.0, 1.0)).astype(np.uint8)


def plant_cards(n_cards: int = 10, seed: int = 4, base=(0.0, 0.4, 0.0)) -> np.ndarray:
    """(k,4,3) card corners (meters, +Y up) around a stem at ``base``: cards 0.45-0.6 m tall, each
    turned about +Y and leaning 20-50 degrees out; corner order (0,0) (1,0) (1,1) (0,1) in st."""
    rng = np.random.default_rng(seed)
    cards = []
    for i in range(n_cards):
        yaw = 2 * np.pi * (i / n_cards) + rng.uniform(-0.3, 0.3)
        lean = np.radians(rng.uniform(20.0, 50.0))
        size = rng.uniform(0.45, 0.6)
        h0 = rng.uniform(0.0, 0.25)
        out = np.array([np.sin(yaw), 0.0, np.cos(yaw)])
        side = np.array([np.cos(yaw), 0.0, -np.sin(yaw)])
        up = np.cos(lean) * np.array([0.0, 1.0, 0.0]) + np.sin(lean) * out
        o = np.asarray(base, dtype=np.float64) + np.array([0.0, h0, 0.0])
        cards.append([o - 0.5 * size * side, o + 0.5 * size * side,
                      o + 0.5 * size * side + size * up, o - 0.5 * size * side + size * up])
    return np.asarray(cards)


def write_leaf_png(path) -> None:
    """Write :func:`leaf_texture` (256 x 256 RGBA) to ``path`` as a PNG with no time stamp (the
    same bytes every time)."""
    import OpenImageIO as oiio

    img = leaf_texture(256)
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], 4, oiio.UINT8)
    spec.attribute("DateTime", "")
    out.open(str(path), spec)
    out.write_image(img)
    out.close()


def leaf_material(stage, path: str, texture: str):
    """A UsdPreviewSurface material at ``path`` whose colour and opacity read the RGBA leaf
    texture ``texture`` (an asset path) through ``st``, cut out below opacity 0.5."""
    from pxr import Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, f"{path}/preview")
    sh.CreateIdAttr("UsdPreviewSurface")
    reader = UsdShade.Shader.Define(stage, f"{path}/st_reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    tex = UsdShade.Shader.Define(stage, f"{path}/texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    tex.CreateOutput("a", Sdf.ValueTypeNames.Float)
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    sh.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(tex.ConnectableAPI(), "a")
    sh.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
    sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat
