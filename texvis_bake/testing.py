"""Golden-image checks for pipelines: a pytest plugin (``golden`` fixture) and plain helpers.

Installed with the package, the plugin is active in every pytest run (entry point ``pytest11``)::

    def test_lobby_preview(golden, tmp_path):
        png = tmp_path / "lobby.png"
        texvis_bake.preview.render.preview_file("lobby.usdc", png)
        golden.check("lobby_preview", png)       # against tests/golden/lobby_preview.png

**Tolerance** (:class:`Tolerance`): images are compared per pixel after normalisation — 8-bit
images (PNG previews) as values in [0, 1], float images (EXR lightmaps) divided by the
reference's mean so the tolerance is relative. A pixel is *bad* when a channel differs by more
than ``pixel``; the check fails when more than ``bad_fraction`` of the pixels are bad or the mean
absolute difference is above ``mean``. Sizes must match.

**On failure** it writes ``NAME.actual.EXT`` and ``NAME.diff.png`` (difference x 8, bad pixels red)
into ``<golden dir>/_failures/`` (or ``--texvis-diff-dir``) and says where.

**Regenerating references**: ``pytest --texvis-regenerate`` (or ``TEXVIS_REGENERATE=1``) writes
every checked image as its new reference instead of comparing. The golden directory is the ini
option ``texvis_golden_dir`` (default ``tests/golden`` under pytest's rootdir).
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Tolerance:
    """``pixel``: largest per-channel difference of a good pixel (normalised units);
    ``bad_fraction``: largest share of bad pixels; ``mean``: largest mean absolute difference."""
    pixel: float = 6 / 255
    bad_fraction: float = 0.005
    mean: float = 1.5 / 255


FLOAT_TOLERANCE = Tolerance(pixel=0.05, bad_fraction=0.005, mean=0.01)   # relative to the mean


@dataclass
class Comparison:
    ok: bool
    mean_abs: float
    bad_fraction: float
    max_abs: float
    message: str
    diff: np.ndarray | None = None


def _load(image) -> tuple[np.ndarray, bool]:
    """(h,w,c) float32 and whether it is a float (HDR) image."""
    from .io.images import read_image

    if isinstance(image, np.ndarray):
        arr = image.astype(np.float32)
        return (arr[..., None] if arr.ndim == 2 else arr), arr.dtype.kind == "f" and float(arr.max(initial=0)) > 1
    p = Path(image)
    return read_image(p), p.suffix.lower() in (".exr", ".hdr")


def compare_images(actual, reference, tolerance: Tolerance | None = None) -> Comparison:
    """Compare two images (paths or arrays) under ``tolerance`` (see the module docstring)."""
    a, is_float = _load(actual)
    r, _ = _load(reference)
    if a.shape != r.shape:
        return Comparison(False, np.inf, 1.0, np.inf, f"size {a.shape[1]}x{a.shape[0]}x{a.shape[2]} differs "
                          f"from the reference's {r.shape[1]}x{r.shape[0]}x{r.shape[2]}")
    tol = tolerance or (FLOAT_TOLERANCE if is_float else Tolerance())
    if is_float:
        scale = float(np.abs(r).mean()) or 1.0
        a, r = a / scale, r / scale
    d = np.abs(a - r)
    if not np.all(np.isfinite(a)):
        return Comparison(False, np.inf, 1.0, np.inf, "the image holds NaN or infinite values")
    bad = d.max(axis=2) > tol.pixel
    mean_abs, bad_frac = float(d.mean()), float(bad.mean())
    ok = bad_frac <= tol.bad_fraction and mean_abs <= tol.mean
    msg = (f"mean |diff| {mean_abs:.4g} (limit {tol.mean:.4g}), {100 * bad_frac:.3f}% of pixels off by more than "
           f"{tol.pixel:.4g} (limit {100 * tol.bad_fraction:.3f}%), max {float(d.max()):.4g}")
    vis = np.clip(np.repeat(d.mean(axis=2, keepdims=True), 3, axis=2) * 8, 0, 1)
    vis[bad] = (1.0, 0.0, 0.0)
    return Comparison(ok, mean_abs, bad_frac, float(d.max()), msg, vis.astype(np.float32))


class GoldenChecker:
    """What the ``golden`` fixture returns; ``check(name, image)`` compares or regenerates."""

    def __init__(self, directory: Path, regenerate: bool, diff_dir: Path | None = None):
        self.directory = Path(directory)
        self.regenerate = regenerate
        self.diff_dir = Path(diff_dir) if diff_dir else self.directory / "_failures"
        self.written: list[Path] = []

    def reference_path(self, name: str, suffix: str) -> Path:
        return self.directory / f"{name}{suffix}"

    def check(self, name: str, image: str | Path, tolerance: Tolerance | None = None) -> Comparison | None:
        """Compare the image file ``image`` with reference ``name`` (same suffix); with
        regeneration on, store it as the reference instead. Fails the test with the figures
        and the paths of the written actual and diff images."""
        import pytest

        image = Path(image)
        ref = self.reference_path(name, image.suffix.lower())
        if self.regenerate:
            ref.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(image, ref)
            self.written.append(ref)
            return None
        if not ref.is_file():
            pytest.fail(f"no reference image {ref}; create it with `pytest --texvis-regenerate`", pytrace=False)
        result = compare_images(image, ref, tolerance)
        if not result.ok:
            from .io.images import write_png

            self.diff_dir.mkdir(parents=True, exist_ok=True)
            actual = self.diff_dir / f"{name}.actual{image.suffix.lower()}"
            shutil.copyfile(image, actual)
            diff = self.diff_dir / f"{name}.diff.png"
            if result.diff is not None:
                write_png(diff, result.diff, 1.0, overwrite=True, attrs={})
            pytest.fail(f"{name}: differs from {ref}: {result.message}; actual {actual}, diff {diff} "
                        "(regenerate with `pytest --texvis-regenerate` if the change is intended)", pytrace=False)
        return result


# ------------------------------------------------------------------------------ pytest plugin
def pytest_addoption(parser):
    group = parser.getgroup("texvis", "texvis-bake golden images")
    group.addoption("--texvis-regenerate", action="store_true", default=False,
                    help="write checked images as the new golden references instead of comparing")
    group.addoption("--texvis-diff-dir", default=None, help="where failed checks write actual and diff images")
    parser.addini("texvis_golden_dir", "directory of golden reference images", default="tests/golden")


def _golden(request):
    cfg = request.config
    regen = cfg.getoption("--texvis-regenerate") or os.environ.get("TEXVIS_REGENERATE") == "1"
    directory = Path(cfg.rootpath) / cfg.getini("texvis_golden_dir")
    return GoldenChecker(directory, regen, cfg.getoption("--texvis-diff-dir"))


try:
    import pytest as _pytest

    golden = _pytest.fixture(name="golden")(_golden)
except ImportError:  # pragma: no cover - the helpers work without pytest
    pass
