"""The quality knob, the sweep command and the independent Mitsuba check."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from texvis_bake.cli import main
from texvis_bake.config import SolverConfig, quality_factor, quality_level
from texvis_bake.errors import ConfigError

# Every test here bakes a scene (module fixtures of 8-18 s): the full suite only.
pytestmark = pytest.mark.slow


def test_quality_presets_and_numbers():
    assert [quality_level(q) for q in ("draft", "low", "medium", "high", "ultra")] == [0, 1, 2, 3, 4]
    assert quality_level("2.5") == 2.5 and quality_factor("medium") == 1.0 and quality_factor("high") == 2.0
    for bad in ("best", "-1", "7"):
        with pytest.raises(ConfigError):
            SolverConfig(quality=bad)


def test_explicit_parameter_overrides_the_knob(samples_dir):
    from texvis_bake.io import read_scene
    from texvis_bake.prepare import prepare
    from texvis_bake.solve.solver import resolve_parameters

    prepared = prepare(read_scene(samples_dir / "occluder_floor.usda"))
    try:
        white = 1.0
        med = resolve_parameters(prepared, SolverConfig(display_white=white))
        high = resolve_parameters(prepared, SolverConfig(display_white=white, quality="high"))
        assert high.eps_max_w_m2 == pytest.approx(med.eps_max_w_m2 / 2)
        assert high.area_min_m2 == pytest.approx(med.area_min_m2 / 2)
        assert high.t_max_s == pytest.approx(med.t_max_s * 2)
        own = resolve_parameters(prepared, SolverConfig(display_white=white, quality="high", eps_max=0.3))
        assert own.eps_max_w_m2 == 0.3 and own.area_min_m2 == high.area_min_m2
    finally:
        prepared.close()


def test_bad_quality_on_the_command_line_is_exit_2(samples_dir, tmp_path, capsys):
    assert main(["bake", str(samples_dir / "cornell_box.usda"), "-o", str(tmp_path / "o.glb"), "--quality", "best"]) == 2
    assert "quality" in capsys.readouterr().err
    assert not (tmp_path / "o.glb").exists()


@pytest.fixture(scope="module")
def occluder_sweep(samples_dir):
    from texvis_bake.evaluate.sweep import run_sweep

    return run_sweep(samples_dir / "occluder_floor.usda", ("draft", "medium", "high"), points=800,
                     reference_samples=256, progress=lambda *_: None)


@pytest.mark.parametrize("method", ["convolution", "plain HR"])
def test_quality_knob_is_monotone_in_time_and_error(occluder_sweep, method):
    runs = [r for r in occluder_sweep["rows"] if r["method"] == method]
    assert [r["quality"] for r in runs] == ["draft", "medium", "high"]
    seconds = [r["seconds"] for r in runs]
    assert seconds[0] < seconds[1] < seconds[2], seconds
    for key in ("rel_rmse", "penumbra"):
        err = [r[key] for r in runs]
        # Non-increasing, allowing the reference's own noise (256 paths) on converged runs.
        slack = 3 * occluder_sweep["reference_noise"]
        assert all(b <= a + slack for a, b in zip(err, err[1:])), (key, err)
        assert err[-1] < err[0]


def test_sweep_command_writes_table_csv_and_plot(samples_dir, tmp_path):
    from texvis_bake.io.images import read_image

    out = tmp_path / "sw"
    args = ["sweep", str(samples_dir / "occluder_floor.usda"), "-o", str(out), "--qualities", "draft,medium",
            "--points", "300", "--reference-samples", "64"]
    assert main(args) == 0
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert len(rows) == 4 and {r["method"] for r in rows} == {"convolution", "plain HR"}
    for r in rows:
        assert float(r["seconds"]) > 0 and np.isfinite(float(r["rel_rmse"])) and int(r["links"]) > 0
        assert {"links_element_from_cluster", "convolution_links", "texture_max", "sub_blockers_mean",
                "ffts"} <= set(r)
        # The floor under a floating occluder has no concave edge: every point is in the last band.
        assert int(r["band3_points"]) == 300 and int(r["band0_points"]) == 0
        assert np.isfinite(float(r["mean_rel"])) and np.isfinite(float(r["band3_mean_rel"]))
    md = (out / "sweep.md").read_text()
    assert "| quality | method | seconds |" in md and md.count("\n| ") >= 5
    assert "0-2.5% of diagonal" in md
    img = read_image(out / "sweep.png")
    assert img.shape[0] > 100 and img.std() > 0.01
    assert main(args) == 2                                 # existing files need --overwrite


def test_mitsuba_agrees_with_the_preview_of_the_cornell_bake(samples_dir, tmp_path):
    from texvis_bake.evaluate.mitsuba import available, compare

    why = available()
    if why:
        pytest.skip(why)
    baked = tmp_path / "cornell.usdc"
    assert main(["bake", str(samples_dir / "cornell_box.usda"), "-o", str(baked), "-q"]) == 0
    r = compare(samples_dir / "cornell_box.usda", baked, tmp_path / "mts", spp=256, block=8)
    # Measured at 1024 spp / 4x4 blocks: mean 2.1 %, median 0.9 % (samples/sweeps/cornell_box); here with less
    # sampling, bounds that catch a broken conversion, camera or unit.
    assert r["mean_relative_error"] < 0.08 and r["median_relative_error"] < 0.05, r
    assert r["lit_blocks"] > 200
    for f in r["files"]:
        assert (tmp_path / "mts" / f.rsplit("/", 1)[1]).is_file()
