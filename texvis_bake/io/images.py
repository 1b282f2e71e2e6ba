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


def encoded_png_bytes(pixels: np.ndarray) -> bytes:
    """PNG bytes of already encoded 8-bit ``pixels`` (h,w,c) uint8, c = 1..4 (row 0 at the top)."""
    import tempfile

    import OpenImageIO as oiio

    px = np.asarray(pixels, dtype=np.uint8)
    px = px[..., None] if px.ndim == 2 else px
    with tempfile.TemporaryDirectory(prefix="texvis-png-") as d:
        f = Path(d) / "image.png"
        _write(f, px, oiio.UINT8, {}, False)
        return f.read_bytes()


def read_image_bytes(data: bytes, name: str = "image.png") -> np.ndarray:
    """(h,w,c) float32 pixels of an encoded image held in memory (``name`` gives the format by
    its suffix), as :func:`read_image` reads a file."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="texvis-image-") as d:
        f = Path(d) / (Path(name).name or "image.png")
        f.write_bytes(data)
        return read_image(f)


def cutout_rgba(present: np.ndarray, texture_data: bytes | None = None, texture_name: str = "image.png") -> np.ndarray:
    """(h,w,4) uint8: an image's colour (8-bit as stored; white without one) with alpha 255
    where ``present`` (hp,wp) bool (nearest texel, resampled to the image's size), else 0."""
    from .textures import nearest_resample

    if texture_data is not None:
        img = read_image_bytes(texture_data, texture_name)
        if img.shape[2] == 1:
            img = np.repeat(img, 3, axis=2)
        img = img[..., :3]
        if texture_name.lower().endswith((".exr", ".hdr")):      # linear: to the 8-bit sRGB glTF wants
            img = linear_to_srgb(img)
        rgb = np.round(255.0 * np.clip(img, 0.0, 1.0)).astype(np.uint8)
    else:
        rgb = np.full(present.shape + (3,), 255, dtype=np.uint8)
    alpha = np.where(nearest_resample(present, *rgb.shape[:2]), 255, 0).astype(np.uint8)
    return np.concatenate([rgb, alpha[..., None]], axis=-1)
