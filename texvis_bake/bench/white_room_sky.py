"""The shared "White Room" (400k triangles) as a daylight interior: sky and sun through its window.

    python -m texvis_bake.bench.white_room_sky [SCENE.usdc] OUT.usda

``SCENE.usdc`` (default ``../shared/scenes/white_room_usd/scene.usdc``, CC BY 3.0, Jay-Artist) is
not copied: ``OUT.usda`` is a small layer over it, as a lighting TD would author one. It
deactivates the four RectLights and the backdrop quad outside the window (``Rectangle1``: the
room is closed without the lights' panels only because of it) and adds a DomeLight with a
lat-long clear-sky map (``OUT.exr``, 512 x 256, :func:`texvis_bake.bench.sky.sky_map`) whose
sun shines in through the window onto the floor. The room keeps its blinds and its camera.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SRC = ROOT.parent / "shared" / "scenes" / "white_room_usd" / "scene.usdc"
#: Toward the sun (+Y up): the window looks along +Z; 30 degrees above the horizon, a little to +X.
SUN_TO = np.array([0.35, 0.5, 0.79])


def white_room_sky_usd(src: Path, out: Path) -> Path:
    """Write the layer ``out`` over ``src`` and its sky map beside it; returns ``out``."""
    from pxr import Sdf, Usd, UsdGeom, UsdLux

    from ..io.images import write_exr
    from .sky import sky_map

    src, out = Path(src).resolve(), Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    layer = Sdf.Layer.CreateNew(str(out))
    layer.subLayerPaths.append(os.path.relpath(src, out.parent.resolve()))
    stage = Usd.Stage.Open(layer)
    # Stage metadata is the root layer's, not composed from sublayers: copy the room's.
    base = Usd.Stage.Open(str(src))
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(base))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(base))
    stage.SetDefaultPrim(stage.GetPrimAtPath(base.GetDefaultPrim().GetPath()))
    stage.SetMetadata("comment", "'The White Room' (Jay-Artist, CC BY 3.0) lit by sky and sun through "
                      "its window: texvis_bake.bench.white_room_sky")
    for path in ("/World/Lights", "/World/Geometry/Rectangle1"):
        if not stage.GetPrimAtPath(path):
            raise ValueError(f"{src}: no prim {path} (not the shared white room?)")
        stage.OverridePrim(path).SetActive(False)
    exr = out.with_suffix(".exr")
    write_exr(exr, sky_map(SUN_TO, h=256), overwrite=True)
    dome = UsdLux.DomeLight.Define(stage, "/World/Sky")
    dome.CreateTextureFileAttr(Sdf.AssetPath(f"./{exr.name}"))
    dome.CreateTextureFormatAttr("latlong")
    layer.Save()
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    src = Path(args[0]) if len(args) > 1 else DEFAULT_SRC
    print("wrote", white_room_sky_usd(src, Path(args[-1])))
