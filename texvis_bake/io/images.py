"""Lightmap image files through OpenImageIO: linear float EXR and 8-bit sRGB PNG, both atomic.

PNG encoding (documented in docs/pipelines.md): ``png = srgb(min(E / scale_w_m2, 1))`` per channel,
``E`` the EXR's linear irradiance; ``scale_w_m2`` is stored in the PNG's metadata
(``texvis:scale_w_m2``) and in the bake report, and a renderer recovers ``E = linear(png) * scale``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ReadError, WriteError
from ..outputs import atomic_path
from .textures import linear_to_srgb


def _write(path: Path, pixels: np.ndarray, fmt, attrs: dict, overwrite: bool) -> None:
    import OpenImageIO as oiio

    h, w, ch = pixels.shape
    with atomic_path(path, overwrite) as tmp:
        spec = oiio.ImageSpec(w, h, ch, fmt)
        # No DateTime stamp (OpenImageIO adds one unless told): the same bake gives the same bytes.
        spec.attribute("DateTime", "")
        for k, v in attrs.items():
            spec.attribute(k, v)
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise WriteError(path, f"cannot write image: {oiio.geterror()}")
        ok = out.write_image(np.ascontiguousarray(pixels))
        out.close()
        if not ok:
            raise WriteError(path, f"cannot write image: {oiio.geterror()}")


def write_exr(path: str | Path, linear: np.ndarray, *, overwrite: bool = False, attrs: dict | None = None) -> None:
    """``linear`` (h,w,3) float: written as a float32 EXR (row 0 at the top)."""
    import OpenImageIO as oiio

    _write(Path(path), np.asarray(linear, dtype=np.float32), oiio.FLOAT,
           {"compression": "zip", **(attrs or {})}, overwrite)


def write_png(path: str | Path, linear: np.ndarray, scale: float, *, overwrite: bool = False,
              attrs: dict | None = None) -> None:
    """``linear`` (h,w,3): 8-bit sRGB of ``linear / scale`` (see the module docstring); the
    metadata is ``attrs`` or, by default, ``texvis:scale_w_m2``."""
    import OpenImageIO as oiio

    enc = np.round(255.0 * linear_to_srgb(np.asarray(linear) / scale)).astype(np.uint8)
    _write(Path(path), enc, oiio.UINT8, {"texvis:scale_w_m2": str(float(scale))} if attrs is None else attrs,
           overwrite)


def read_image(path: str | Path) -> np.ndarray:
    """(h,w,c) float32 pixels of any image OpenImageIO reads (8-bit scaled to [0,1])."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    px = buf.get_pixels(oiio.FLOAT)
    if px is None or buf.has_error:
        raise ReadError(path, f"cannot read image: {buf.geterror()}")
    return np.asarray(px, dtype=np.float32)


def png_bytes(linear: np.ndarray, scale: float) -> bytes:
    """The bytes of :func:`write_png`'s file (for embedding in GLB files)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="texvis-png-") as d:
        f = Path(d) / "image.png"
        write_png(f, linear, scale)
        return f.read_bytes()
