"""One small file per loader, checked value by value; and the bad-file classes of each."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scene_files import write_gltf, write_obj, write_usd

from texvis_bake.config import LoadOptions
from texvis_bake.errors import ReadError
from texvis_bake.io import read_scene


def _object(scene, suffix):
    i = next(i for i, n in enumerate(scene.object_names) if n.endswith(suffix))
    return scene.tri_object == i


def _area(scene, mask):
    return float(scene.triangle_areas()[mask].sum())


def test_usd(tmp_path):
    s = read_scene(write_usd(tmp_path / "scene.usda"))
    assert s.up_axis == "Z" and s.meters_per_unit == 0.01
    floor = _object(s, "/floor")
    assert floor.sum() == 4 and _area(s, floor) == pytest.approx(1.0)          # 100 cm square
    assert np.allclose(s.positions[np.unique(s.triangles[floor])][:, 2], 0.10)  # translated 10 cm
    rho = s.tri_reflectance()[floor]
    assert {tuple(np.round(r, 3)) for r in rho} == {(0.5, 0.5, 0.5), (0.8, 0.1, 0.1)}  # GeomSubset
    inst = np.isin(s.tri_object, [i for i, n in enumerate(s.object_names) if "/inst" in n])
    assert inst.sum() == 4 and _area(s, inst) == pytest.approx(2 * 0.04)       # 2 instances, 2x scale
    assert np.allclose(s.tri_reflectance()[inst], [0.2, 0.4, 0.8], atol=1e-3)  # texture mean (raw)
    m = s.tri_exitance()
    assert np.allclose(m[_object(s, "/panel")], 2.0 * math.pi)                # emissiveColor
    assert np.allclose(m[_object(s, "/meshlight")], 3.0 * math.pi)            # MeshLightAPI
    # RectLight: intensity 4 * 2^1 * color, normalized by its area in stage units (200 cm^2).
    assert np.allclose(m[_object(s, "/rect")], math.pi * 8.0 / 200.0 * np.array([1, 0.5, 0.25]))
    assert _area(s, _object(s, "/rect")) == pytest.approx(0.02)
    assert np.all(s.triangle_normals()[_object(s, "/rect")][:, 2] < -0.99)    # emits along -Z
    disk = _object(s, "/disk")
    assert (m[disk] * s.triangle_areas()[disk, None]).sum(0) == pytest.approx(
        [math.pi * math.pi * 0.05 ** 2] * 3, rel=1e-6)                       # power of the ideal disk
    bulb = _object(s, "/bulb")
    assert (m[bulb] * s.triangle_areas()[bulb, None]).sum(0) == pytest.approx(
        [10 * math.pi * 4 * math.pi * 0.02 ** 2] * 3, rel=1e-6)
    d = s.directional
    assert d.names == ["/World/sun"]
    assert np.allclose(d.direction[0], [0, 0, -1]) and np.allclose(d.irradiance_w_m2[0], 1000.0)
    assert d.half_angle_rad[0] == pytest.approx(math.radians(0.5))


def test_usd_refuses_a_mirrored_ball_dome_light_unless_told(tmp_path):
    path = write_usd(tmp_path / "dome.usda", dome=True)
    with pytest.raises(ReadError, match=r"/World/dome"):
        read_scene(path)
    s = read_scene(path, LoadOptions(skip_unsupported_lights=True))
    assert any("/World/dome" in n and "skipped" in n for n in s.notes)


def test_obj(tmp_path):
    s = read_scene(write_obj(tmp_path / "scene.obj"))
    floor = _object(s, "floor")
    assert floor.sum() == 2 and _area(s, floor) == pytest.approx(4.0)
    assert np.all(s.triangle_normals()[floor][:, 1] > 0.99)
    lamp = _object(s, "lamp")
    assert np.allclose(s.tri_exitance()[lamp], math.pi * np.array([5, 4, 3]))
    assert np.all(s.triangle_normals()[lamp][:, 1] < -0.99)
    assert s.object_is_light[s.tri_object[lamp][0]]
    assert np.allclose(s.tri_reflectance()[_object(s, "box")], [0.5, 0.25, 0.125])  # Kd x map_Kd


@pytest.mark.parametrize("binary", [False, True])
def test_gltf(tmp_path, binary):
    s = read_scene(write_gltf(tmp_path / ("scene.glb" if binary else "scene.gltf"), binary=binary))
    floor = s.tri_object == 0
    assert _area(s, floor) == pytest.approx(4.0)                              # node scale 2
    assert np.allclose(s.positions[np.unique(s.triangles[floor])][:, 1], 1.0)  # node translation
    assert np.all(s.triangle_normals()[floor][:, 1] > 0.99)
    assert np.allclose(s.tri_reflectance()[floor], [0.3, 0.375, 0.45])        # (1 - metallic) x base
    lamp = s.tri_object == 1
    assert np.allclose(s.tri_exitance()[lamp], 5.0 * math.pi)                  # emissive strength 5
    d = s.directional
    assert len(d) == 1 and np.allclose(d.direction[0], [0, -1, 0], atol=1e-6)
    assert np.allclose(d.irradiance_w_m2[0], [100, 50, 50])
    point = np.nonzero([n.endswith("light 1") for n in s.object_names])[0][0]
    pm = s.tri_object == point
    power = (s.tri_exitance()[pm] * s.triangle_areas()[pm, None]).sum(axis=0)
    assert power == pytest.approx([4 * math.pi * 10.0] * 3, rel=1e-6)         # 10 cd in all directions


WRITERS = {".usda": write_usd, ".obj": write_obj, ".gltf": write_gltf, ".glb": lambda p, **k: write_gltf(p, binary=True, **k)}


@pytest.mark.parametrize("suffix", sorted(WRITERS))
def test_missing_file(tmp_path, suffix):
    path = tmp_path / f"missing{suffix}"
    with pytest.raises(ReadError, match="missing"):
        read_scene(path)


@pytest.mark.parametrize("suffix", sorted(WRITERS))
def test_corrupt_file(tmp_path, suffix):
    path = tmp_path / f"corrupt{suffix}"
    path.write_bytes(b"\x00\x01garbage\xff" * 50)
    with pytest.raises(ReadError) as exc:
        read_scene(path)
    assert str(path) in str(exc.value)


@pytest.mark.parametrize("suffix", sorted(WRITERS))
def test_nan_coordinates(tmp_path, suffix):
    path = WRITERS[suffix](tmp_path / f"nan{suffix}", nan=True)
    with pytest.raises(ReadError, match="non-finite") as exc:
        read_scene(path)
    assert str(path) in str(exc.value)


@pytest.mark.parametrize("suffix", sorted(WRITERS))
def test_cli_bad_file_exit_code_2_one_line(tmp_path, suffix):
    bad = tmp_path / f"bad{suffix}"
    bad.write_bytes(b"not a scene at all \x00\xff")
    out = tmp_path / "out.usda"
    proc = subprocess.run([sys.executable, "-m", "texvis_bake", "bake", str(bad), "-o", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith("Warning:")]
    assert len(lines) == 1 and lines[0].startswith("texvis-bake: error:") and str(bad) in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_a_reversed_pair_of_single_sided_triangles_is_one_double_sided_sheet():
    """Modellers (and lightmapped assets with two-sided light) draw a thin two-sided sheet as a
    triangle and its reversed copy. Merged, it is one double-sided triangle (both sides lit, no
    light absorbed twice); an exact repeat is dropped; ``coincident = "keep"`` keeps all."""
    from texvis_bake.scene import SceneBuilder

    def build(coincident):
        b = SceneBuilder("<sheets>")
        m = b.material("grey", (0.5,) * 3)
        q = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0)], dtype=float)
        b.add_mesh("sheet", q, np.array([[0, 1, 2], [0, 2, 1]]), m)             # reversed pair
        b.add_mesh("twice", q + (0, 0, 1), np.array([[0, 1, 2], [1, 2, 0]]), m)  # same winding
        return b.build(coincident)

    merged = build("merge")
    assert merged.n_triangles == 2
    assert merged.tri_double_sided.tolist() == [True, False]
    assert any("merged into double-sided" in n for n in merged.notes)
    assert any("duplicate triangle(s) removed" in n for n in merged.notes)
    kept = build("keep")
    assert kept.n_triangles == 4 and not kept.tri_double_sided.any()
