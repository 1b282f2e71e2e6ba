"""Texture files read for their radiometry only: the mean linear RGB of an image.

Display textures are kept by path for later stages; the solver needs only the mean reflectance
(DESIGN.md §2). Reading goes through OpenImageIO, which handles PNG/JPEG/EXR/HDR/TIFF.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import ReadError


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """The inverse of :func:`srgb_to_linear`, for values clipped to [0, 1]."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


@lru_cache(maxsize=256)
def _mean_rgba(path: str, colorspace: str) -> tuple[float, float, float, float]:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise ValueError(oiio.geterror() or "unreadable image")
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
    finally:
        inp.close()
    if pixels is None:
        raise ValueError("could not decode pixels")
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, spec.nchannels)
    if spec.nchannels == 1:
        rgb = np.repeat(px, 3, axis=1)
    elif spec.nchannels == 2:  # grey + alpha
        rgb = np.repeat(px[:, :1], 3, axis=1)
    else:
        rgb = px[:, :3]
    alpha = px[:, 3] if spec.nchannels >= 4 else np.ones(len(px))
    is_float = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    if colorspace == "sRGB" or (colorspace == "auto" and not is_float):
        rgb = srgb_to_linear(rgb)
    mean = rgb.mean(axis=0) if len(rgb) else np.zeros(3)
    return float(mean[0]), float(mean[1]), float(mean[2]), float(alpha.mean() if len(alpha) else 1.0)


def texture_mean_rgb(path: str | Path, *, scene_file: str | Path, element: str,
                     colorspace: str = "auto") -> np.ndarray:
    """Mean linear RGB (3,) of an image; 8-bit images are sRGB unless ``colorspace='raw'``.

    Raises :class:`ReadError` naming ``scene_file`` and ``element`` when the image is missing or
    unreadable (a missing texture would silently change the lighting).
    """
    p = Path(path)
    if not p.is_file():
        raise ReadError(scene_file, f"texture not found: {p}", element)
    try:
        return np.array(_mean_rgba(str(p.resolve()), colorspace)[:3])
    except (ValueError, RuntimeError) as exc:
        raise ReadError(scene_file, f"cannot read texture {p}: {exc}", element) from None
