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


@lru_cache(maxsize=64)
def _channel(path: str, channel: str) -> np.ndarray:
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
    px = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    n = spec.nchannels
    if channel == "a":
        # An image without alpha is opaque; grey + alpha keeps alpha second.
        out = px[..., 3] if n >= 4 else (px[..., 1] if n == 2 else np.ones(px.shape[:2], np.float32))
    else:
        out = px[..., min({"r": 0, "g": 1, "b": 2}[channel], n - 1 if n != 2 else 0)]
    out = np.ascontiguousarray(out)
    out.setflags(write=False)
    return out


def texture_channel(path: str | Path, channel: str, *, scene_file: str | Path, element: str) -> np.ndarray:
    """(h,w) float32 one channel of an image as stored (alpha and opacity maps are linear):
    ``channel`` 'r', 'g', 'b' or 'a' (an image without alpha reads 1). Row 0 is the image's top.
    Raises :class:`ReadError` like :func:`texture_mean_rgb`."""
    p = Path(path)
    if not p.is_file():
        raise ReadError(scene_file, f"texture not found: {p}", element)
    try:
        return _channel(str(p.resolve()), channel)
    except (ValueError, RuntimeError) as exc:
        raise ReadError(scene_file, f"cannot read texture {p}: {exc}", element) from None


def cutout_from_texture(path: str | Path, channel: str, threshold: float, *, scene_file: str | Path,
                        element: str, scale: float = 1.0, bias: float = 0.0, factor: float = 1.0):
    """The :class:`~texvis_bake.scene.Cutout` of an opacity map: opacity = factor x (scale x
    channel + bias), present where opacity >= ``threshold``."""
    from ..scene import Cutout

    opacity = factor * (scale * texture_channel(path, channel, scene_file=scene_file, element=element) + bias)
    return Cutout(np.ascontiguousarray(opacity >= threshold), float(threshold), Path(path).name,
                  float(np.mean(opacity)) if opacity.size else 1.0)


def cutout_constant(opacity: float, threshold: float):
    """The :class:`~texvis_bake.scene.Cutout` of a constant opacity (present everywhere or nowhere)."""
    from ..scene import Cutout

    return Cutout(np.full((1, 1), opacity >= threshold), float(threshold), "constant", float(opacity))


def texture_mean_rgb_where(path: str | Path, present: np.ndarray, *, scene_file: str | Path, element: str,
                           colorspace: str = "auto") -> np.ndarray:
    """Mean linear RGB (3,) of an image over the texels where ``present`` (h,w) bool (an alpha
    cut-out's map, resampled to the image by nearest texel) is True: the colour of the surface
    that exists. Falls back to the whole image's mean where nothing is present."""
    import OpenImageIO as oiio

    p = Path(path)
    full = texture_mean_rgb(p, scene_file=scene_file, element=element, colorspace=colorspace)
    if not present.any() or present.all():
        return full
    inp = oiio.ImageInput.open(str(p.resolve()))
    try:
        spec = inp.spec()
        px = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, "float"), dtype=np.float64)
    finally:
        inp.close()
    px = px.reshape(spec.height, spec.width, spec.nchannels)
    rgb = np.repeat(px[..., :1], 3, axis=2) if spec.nchannels < 3 else px[..., :3]
    if colorspace == "sRGB" or (colorspace == "auto" and spec.format.basetype not in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)):
        rgb = srgb_to_linear(rgb)
    rows = np.minimum(((np.arange(spec.height) + 0.5) * present.shape[0] / spec.height).astype(int), present.shape[0] - 1)
    cols = np.minimum(((np.arange(spec.width) + 0.5) * present.shape[1] / spec.width).astype(int), present.shape[1] - 1)
    where = present[rows][:, cols]
    return rgb[where].mean(axis=0)
