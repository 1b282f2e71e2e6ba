"""The generated daylight interiors of the benchmarks (texvis_bake.bench.daylight)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from texvis_bake.bench.daylight import write_daylight_scenes
from texvis_bake.io import read_scene


@pytest.mark.slow
def test_daylight_scenes_are_what_the_benchmark_says_and_the_same_every_time(tmp_path):
    a = write_daylight_scenes(tmp_path / "a")
    b = write_daylight_scenes(tmp_path / "b")
    for pa, pb in zip(a, b):
        assert pa.read_bytes() == pb.read_bytes()
        sky = pa.with_name(pa.stem.replace("_sky", "") + "_sky.exr")
        assert sky.read_bytes() == (pb.parent / sky.name).read_bytes()
    living, office = (read_scene(p) for p in a)
    # A 130-150k-triangle interior under a textured sky through windows, with cut-out plants.
    assert 130_000 <= living.n_triangles <= 150_000
    assert len(living.skies) == 1 and living.skies[0].texture and len(living.directional) == 0
    assert len(living.portals) == 2
    assert any(c is not None for c in living.material_cutout)
    # A 250-300k-triangle interior under a low sun (a fraction of a degree) and a sky, blinds.
    assert 250_000 <= office.n_triangles <= 300_000
    assert len(office.directional) == 1 and len(office.portals) == 3
    assert math.degrees(2 * office.directional.half_angle_rad[0]) < 1.0
    elevation = math.degrees(math.asin(-office.directional.direction[0][1]))
    assert 5.0 < elevation < 20.0
    # Every portal transmits into the room (+z), in its opening (the office's room-side of the
    # blinds).
    for p in living.portals + office.portals:
        np.testing.assert_allclose(p.normal, [0, 0, 1], atol=1e-9)
        assert np.all(p.corners[:, 2] < 0.01)
    assert len(living.cameras) == 1 and len(office.cameras) == 1
