"""Shared fixtures. Caches of Mesa/drjit go to a temporary HOME (never the user's)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

_TMP_HOME = tempfile.mkdtemp(prefix="texvis-test-home-")
os.environ["HOME"] = _TMP_HOME
os.environ["XDG_CACHE_HOME"] = os.path.join(_TMP_HOME, ".cache")

# The convolution planner refuses links whose predicted FFT time passes t_max, with a machine
# constant timed on first use (solve.convolution.cost); timed inside a busy test session it moved
# by +-40 % with test order and flipped links near the limit. Tests use one fixed constant (the
# 2-core CI machine's) so their results do not depend on what ran before them.
from texvis_bake.solve.convolution import cost as _fft_cost  # noqa: E402

_fft_cost._cached = 5.0e-10

# Property tests draw the same examples every run (a CI failure reproduces); the long fuzz run
# (TEXVIS_FUZZ_EXAMPLES) draws new ones.
from hypothesis import settings as _hsettings  # noqa: E402

_hsettings.register_profile("texvis", derandomize=True, database=None)
_hsettings.load_profile("texvis")

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"


@pytest.fixture(scope="session")
def samples_dir() -> Path:
    return SAMPLES


def box_scene(size=1.0, rho=0.5, exitance=1.0, inward=True, scale=1.0):
    """A closed cube (inward-facing faces) with uniform reflectance and emission."""
    import trimesh

    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<box>")
    m = trimesh.creation.box(extents=(size, size, size))
    mid = b.material("w", (rho,) * 3, (exitance,) * 3)
    faces = m.faces[:, ::-1] if inward else m.faces
    b.add_mesh("box", np.asarray(m.vertices) * scale, faces, mid)
    return b.build()
