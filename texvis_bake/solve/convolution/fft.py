"""The one FFT helper: zero-padded 2D correlation with a kernel whose transform is computed once.

``O[k] = sum_a K[a] B[k + a]`` (a correlation, i.e. a convolution with the point-reflected
kernel, which is what the occluded part of a source is, DESIGN.md §4.1). The images are padded to
one common fast length so that the kernels' transforms serve every blocker image of a link.
"""
from __future__ import annotations

import numpy as np
import scipy.fft as sfft


def padded_shape(sizes: list[tuple[int, int]]) -> tuple[int, int]:
    """A fast FFT shape no smaller than any of ``sizes`` (so no wrap-around)."""
    sx = max(s[0] for s in sizes)
    sy = max(s[1] for s in sizes)
    return sfft.next_fast_len(int(sx), real=True), sfft.next_fast_len(int(sy), real=True)


class Correlator:
    """Correlates images of one padded ``shape`` with one or more kernels (mx, my) whose
    transforms are computed once; each image costs one forward and one inverse transform per
    kernel. Counted in :attr:`ffts`."""

    def __init__(self, kernels: list[np.ndarray], shape: tuple[int, int]):
        self.shape = shape
        self.kernel_shape = np.asarray(kernels[0]).shape
        self._k_hat = [np.conj(sfft.rfft2(np.asarray(k, dtype=np.float64), s=shape)) for k in kernels]
        self.ffts = len(kernels)

    def correlate(self, image: np.ndarray, out_shape: tuple[int, int]) -> list[np.ndarray]:
        """Per kernel, the first ``out_shape`` values of the correlation of ``image`` with it; the
        image must fit ``out_shape + kernel_shape - 1`` (checked)."""
        need = (out_shape[0] + self.kernel_shape[0] - 1, out_shape[1] + self.kernel_shape[1] - 1)
        if image.shape[0] < need[0] or image.shape[1] < need[1]:
            raise ValueError(f"image {image.shape} smaller than {need}")
        if need[0] > self.shape[0] or need[1] > self.shape[1]:
            raise ValueError(f"padded shape {self.shape} too small for {need}")
        b_hat = sfft.rfft2(image, s=self.shape)
        out = [sfft.irfft2(b_hat * k, s=self.shape)[: out_shape[0], : out_shape[1]] for k in self._k_hat]
        self.ffts += 1 + len(out)
        return out
