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


@lru_cache(maxsize=8)
def _pixels(path: str) -> tuple[np.ndarray, bool]:
    """((h,w,c) float32 pixels as stored, read-only; whether the file holds floats) of an image,
    row 0 its top. The one reader of this module (a few recent images are kept)."""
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
    px.setflags(write=False)
    return px, spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)


def _linear_rgb(px: np.ndarray, is_float: bool, colorspace: str) -> np.ndarray:
    """(...,3) float64 linear RGB of pixels (...,c): grey (and grey + alpha) repeated; 8-bit
    decoded from sRGB unless ``colorspace`` is 'raw'."""
    rgb = np.repeat(px[..., :1], 3, axis=-1) if px.shape[-1] < 3 else px[..., :3]
    rgb = rgb.astype(np.float64)
    if colorspace == "sRGB" or (colorspace == "auto" and not is_float):
        rgb = srgb_to_linear(rgb)
    return rgb


def nearest_resample(present: np.ndarray, h: int, w: int) -> np.ndarray:
    """(h,w) of a (hp,wp) map read at the nearest texel of each of h x w texel centres."""
    rows = np.minimum(((np.arange(h) + 0.5) * present.shape[0] / h).astype(int), present.shape[0] - 1)
    cols = np.minimum(((np.arange(w) + 0.5) * present.shape[1] / w).astype(int), present.shape[1] - 1)
    return present[rows][:, cols]


@lru_cache(maxsize=256)
def _mean_rgba(path: str, colorspace: str) -> tuple[float, float, float, float]:
    px, is_float = _pixels(path)
    px = px.reshape(-1, px.shape[-1])
    rgb = _linear_rgb(px, is_float, colorspace)
    alpha = px[:, 3] if px.shape[-1] >= 4 else np.ones(len(px))
    mean = rgb.mean(axis=0) if len(rgb) else np.zeros(3)
    return float(mean[0]), float(mean[1]), float(mean[2]), float(alpha.mean() if len(alpha) else 1.0)


def _checked(path, scene_file, element, read):
    """``read(resolved path string)`` with a missing or unreadable image as :class:`ReadError`."""
    p = Path(path)
    if not p.is_file():
        raise ReadError(scene_file, f"texture not found: {p}", element)
    try:
        return read(str(p.resolve()))
    except (ValueError, RuntimeError) as exc:
        raise ReadError(scene_file, f"cannot read texture {p}: {exc}", element) from None


def texture_mean_rgb(path: str | Path, *, scene_file: str | Path, element: str,
                     colorspace: str = "auto") -> np.ndarray:
    """Mean linear RGB (3,) of an image; 8-bit images are sRGB unless ``colorspace='raw'``.

    Raises :class:`ReadError` naming ``scene_file`` and ``element`` when the image is missing or
    unreadable (a missing texture would silently change the lighting).
    """
    return np.array(_checked(path, scene_file, element, lambda f: _mean_rgba(f, colorspace))[:3])


def _channel(path: str, channel: str) -> np.ndarray:
    px = _pixels(path)[0]
    n = px.shape[-1]
    if channel == "a":
        # An image without alpha is opaque; grey + alpha keeps alpha second.
        return px[..., 3] if n >= 4 else (px[..., 1] if n == 2 else np.ones(px.shape[:2], np.float32))
    return px[..., min({"r": 0, "g": 1, "b": 2}[channel], n - 1 if n != 2 else 0)]


def texture_channel(path: str | Path, channel: str, *, scene_file: str | Path, element: str) -> np.ndarray:
    """(h,w) float32 one channel of an image as stored (alpha and opacity maps are linear):
    ``channel`` 'r', 'g', 'b' or 'a' (an image without alpha reads 1). Row 0 is the image's top.
    Raises :class:`ReadError` like :func:`texture_mean_rgb`."""
    return _checked(path, scene_file, element, lambda f: _channel(f, channel))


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
    full = texture_mean_rgb(path, scene_file=scene_file, element=element, colorspace=colorspace)
    if not present.any() or present.all():
        return full
    px, is_float = _checked(path, scene_file, element, _pixels)
    rgb = _linear_rgb(px, is_float, colorspace)
    return rgb[nearest_resample(present, *px.shape[:2])].mean(axis=0)
