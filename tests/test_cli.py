"""The command line end to end: bake a sample, report, safety of inputs and outputs."""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import SAMPLES

from texvis_bake.cli import main
from texvis_bake.config import load_pipeline
from texvis_bake.errors import ConfigError


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    d = tmp_path_factory.mktemp("bake")
    scene = SAMPLES / "cornell_box.usda"
    before = _sha(scene)
    out, rep = d / "cornell.usda", d / "cornell.json"
    assert main(["bake", str(scene), "-o", str(out), "--report", str(rep), "--quiet", "--vertex-colors"]) == 0
    return scene, before, out, rep


def test_bake_writes_new_usd_with_vertex_radiosity(baked):
    from pxr import Usd, UsdGeom

    scene, before, out, _ = baked
    assert _sha(scene) == before                      # the input is never modified
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert len(meshes) >= 7
    for prim in meshes:
        pv = UsdGeom.PrimvarsAPI(prim)
        dc = np.asarray(pv.GetPrimvar("displayColor").Get())
        rad = np.asarray(pv.GetPrimvar("texvis:radiosity").Get())
        pts = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get())
        assert dc.shape == rad.shape == pts.shape
        assert np.all(np.isfinite(rad)) and np.all(rad >= 0)
    white = stage.GetRootLayer().customLayerData["texvis:displayWhite_W_m2"]
    floor = next(p for p in meshes if p.GetName() == "floor")
    rad = np.asarray(UsdGeom.PrimvarsAPI(floor).GetPrimvar("texvis:radiosity").Get())
    dc = np.asarray(UsdGeom.PrimvarsAPI(floor).GetPrimvar("displayColor").Get())
    assert np.allclose(dc * white, rad, rtol=1e-5)


def test_report(baked):
    _, _, _, rep = baked
    r = json.loads(rep.read_text())
    for stage in ("load", "prepare", "solve", "bake", "export", "total"):
        assert r["times_s"][stage] >= 0
    assert r["hierarchy"]["leaf_elements"] > 0 and r["hierarchy"]["links"]["total"] > 0
    assert r["solve"]["iterations"] > 0 and r["solve"]["residual_relative_to_display_white"] < 1e-3
    ind = r["solve"]["indirect"]
    assert ind["method"] == "rays" and ind["rays_landing"] > 0 and ind["bytes"] > 0
    assert 0 < ind["bounces"] <= ind["max_bounces"] and ind["residual_rel"] < 1e-3
    assert r["solve"]["energy_normalisation"].startswith("not used")
    assert r["memory"]["peak_rss_mib"] > 0
    assert r["parameters"]["resolved"]["eps_max_w_m2"] > 0


@pytest.mark.slow
def test_existing_output_is_not_replaced_without_overwrite(baked, tmp_path):
    scene, _, out, _ = baked
    target = tmp_path / "x.usda"
    target.write_text("keep me")
    proc = subprocess.run([sys.executable, "-m", "texvis_bake", "bake", str(scene), "-o", str(target), "-q"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "--overwrite" in proc.stderr
    assert target.read_text() == "keep me"
    assert main(["bake", str(scene), "-o", str(target), "-q", "--overwrite", "--eps-max", "0.5"]) == 0
    assert target.read_text().startswith("#usda")


def test_refuses_to_write_over_its_input(tmp_path):
    src = tmp_path / "scene.usda"
    src.write_bytes((SAMPLES / "occluder_floor.usda").read_bytes())
    assert main(["bake", str(src), "-o", str(src), "-q", "--overwrite"]) == 2
    assert src.read_bytes() == (SAMPLES / "occluder_floor.usda").read_bytes()


def test_no_light_needs_explicit_flag(tmp_path):
    from pxr import Usd

    src = tmp_path / "dark.usda"
    stage = Usd.Stage.Open(str(SAMPLES / "occluder_floor.usda"))
    stage.GetPrimAtPath("/occluder_floor/light").SetActive(False)
    stage.Export(str(src))
    assert main(["bake", str(src), "-o", str(tmp_path / "a.usda"), "-q"]) == 2
    assert main(["bake", str(src), "-o", str(tmp_path / "a.usda"), "-q", "--allow-no-lights"]) == 0


def test_pipeline_file_unknown_key_names_file_and_key(tmp_path):
    p = tmp_path / "job.toml"
    p.write_text('[bake]\nscene = "s.usda"\noutput = "o.usda"\n[solver]\neps_maxx = 0.1\n')
    with pytest.raises(ConfigError, match=r"job\.toml.*eps_maxx"):
        load_pipeline(p)
    p.write_text('[bake]\nscene = "s.usda"\n[solver]\neps_max = "big"\n')
    with pytest.raises(ConfigError, match=r"solver\.eps_max"):
        load_pipeline(p)


def test_pipeline_file_bakes(tmp_path):
    p = tmp_path / "job.toml"
    p.write_text(f'[bake]\nscene = "{SAMPLES / "occluder_floor.usda"}"\noutput = "o.usda"\n'
                 '[solver]\neps_max = 0.5\nrefine_passes = 2\n[load]\ndefault_reflectance = 0.4\n')
    assert main(["bake", "--config", str(p), "-q"]) == 0
    assert (tmp_path / "o.usda").exists()


@pytest.mark.slow
def test_pipeline_file_with_several_jobs_runs_them_all(tmp_path):
    p = tmp_path / "jobs.toml"
    scene = SAMPLES / "occluder_floor.usda"
    p.write_text(f'[[jobs]]\n[jobs.bake]\nscene = "{scene}"\noutput = "a.usda"\n'
                 f'[[jobs]]\n[jobs.bake]\nscene = "{scene}"\noutput = "b.usda"\n[jobs.solver]\nno_convolution = true\n')
    assert main(["bake", "--config", str(p), "-q"]) == 0
    assert (tmp_path / "a.usda").exists() and (tmp_path / "b.usda").exists()
    # One output for several jobs would overwrite itself: refused.
    assert main(["bake", "--config", str(p), "-o", str(tmp_path / "c.usda"), "-q"]) == 2
