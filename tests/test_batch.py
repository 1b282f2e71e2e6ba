"""Batch runs (``texvis-bake run``): the pipeline file, up-to-date skipping by content hash,
bad inputs among good ones, and the same bytes from one process, local processes and a Dask
LocalCluster of 2 workers (one of them killed mid-bake)."""
from __future__ import annotations

import io
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from scene_files import write_card_usd, write_rgba_png

from texvis_bake.batch.run import run_batch
from texvis_bake.batch.spec import load_batch
from texvis_bake.cli import main
from texvis_bake.errors import ConfigError

PIPELINE = """\
scenes = ["scenes/*.usda"]
output = "baked/{stem}.usda"

[solver]
quality = "draft"

[bake]
texels_per_m = 16.0
"""


def _alpha(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.random((16, 16)) > 0.4).astype(np.float64)


def _project(root: Path) -> Path:
    """Three small lit scenes: two cards with their own alpha textures, a bare floor."""
    scenes = root / "scenes"
    scenes.mkdir(parents=True)
    write_rgba_png(scenes / "a.png", _alpha(1))
    write_rgba_png(scenes / "b.png", _alpha(2))
    write_card_usd(scenes / "card_a.usda", texture="a.png", light=True)
    write_card_usd(scenes / "card_b.usda", texture="b.png", light=True)
    write_card_usd(scenes / "floor.usda", card=False, light=True)
    (root / "batch.toml").write_text(PIPELINE, encoding="utf-8")
    return root / "batch.toml"


def _outputs(folder: Path) -> dict[str, bytes]:
    """Every file a bake made, by name (the reports hold timings; the manifest its seconds)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith("_report.json") and p.name != "texvis-manifest.json"}


def _statuses(summary) -> dict[str, str]:
    return {Path(o.scene).name: o.status for o in summary.outcomes}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The project baked once in this process: (pipeline path, its outputs)."""
    pipeline = _project(tmp_path_factory.mktemp("serial"))
    summary = run_batch(pipeline, out=io.StringIO())
    assert summary.exit_code == 0, summary.outcomes
    return pipeline, _outputs(pipeline.parent / "baked")


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, host="127.0.0.1")
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def test_pipeline_file_errors_name_file_key_and_line(tmp_path):
    pipeline = _project(tmp_path)
    pipeline.write_text(PIPELINE + "\n[[jobs]]\nscenes = [\"scenes/floor.usda\"]\n[jobs.solver]\nqualty = \"high\"\n",
                        encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_batch(pipeline)
    assert "batch.toml, line 13" in str(err.value) and "'qualty'" in str(err.value)
    pipeline.write_text("colour = 1\n" + PIPELINE, encoding="utf-8")
    with pytest.raises(ConfigError, match=r"batch.toml, line 1: unknown key 'colour' in the top level"):
        load_batch(pipeline)
    pipeline.write_text(PIPELINE + "colour = 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"batch.toml, line 9: unknown key 'colour' in \[bake\]"):
        load_batch(pipeline)
    pipeline.write_text(PIPELINE.replace("scenes/*.usda", "levels/*.usd"), encoding="utf-8")
    with pytest.raises(ConfigError, match="matches no scene file"):
        load_batch(pipeline)
    pipeline.write_text(PIPELINE.replace("baked/{stem}.usda", "baked/all.usda"), encoding="utf-8")
    with pytest.raises(ConfigError, match="would both write"):
        load_batch(pipeline)


def test_per_job_values_override_the_shared_ones(tmp_path):
    pipeline = _project(tmp_path)
    pipeline.write_text(PIPELINE + "\n[[jobs]]\nscenes = [\"scenes/floor.usda\"]\noutput = \"hero/{stem}.usdc\"\n"
                        "[jobs.solver]\nquality = \"high\"\n", encoding="utf-8")
    tasks = {Path(t.job.scene).name: t for t in load_batch(pipeline).tasks}
    assert len(tasks) == 3
    assert tasks["floor.usda"].job.solver.quality == "high" and tasks["floor.usda"].origin == "jobs[0]"
    assert tasks["floor.usda"].job.output == str(tmp_path / "hero" / "floor.usdc")
    assert tasks["card_a.usda"].job.solver.quality == "draft"
    assert tasks["card_a.usda"].job.atlas.texels_per_m == 16.0 == tasks["floor.usda"].job.atlas.texels_per_m


def test_up_to_date_scenes_are_skipped_and_a_changed_texture_rebakes_its_scene(serial, tmp_path):
    pipeline, first = serial
    root = tmp_path / "p"
    shutil.copytree(pipeline.parent, root)
    pipeline = root / "batch.toml"
    again = run_batch(pipeline, out=io.StringIO())
    assert set(_statuses(again).values()) == {"skipped"}, again.outcomes
    write_rgba_png(root / "scenes" / "b.png", _alpha(7))
    third = run_batch(pipeline, out=io.StringIO())
    assert _statuses(third) == {"card_a.usda": "skipped", "card_b.usda": "baked", "floor.usda": "skipped"}
    assert _outputs(root / "baked")["card_b_lightmap.exr"] != first["card_b_lightmap.exr"]
    forced = run_batch(pipeline, force=True, out=io.StringIO())
    assert set(_statuses(forced).values()) == {"baked"}


def test_a_bad_scene_among_good_ones_exits_2_and_the_others_bake(tmp_path, capsys):
    pipeline = _project(tmp_path)
    (tmp_path / "scenes" / "broken.usda").write_text("#usda 1.0\ndef Mesh \"m\" {\n", encoding="utf-8")
    rc = main(["run", str(pipeline)])
    out = capsys.readouterr().out
    assert rc == 2
    assert "bad input" in out and "broken.usda" in out
    for stem in ("card_a", "card_b", "floor"):
        assert (tmp_path / "baked" / f"{stem}.usda").is_file()
    assert not (tmp_path / "baked" / "broken.usda").exists()


@pytest.mark.slow
def test_local_processes_give_the_same_bytes(serial):
    """The same pipeline (the outputs name their source by path: same folder), ``--jobs 2``."""
    pipeline, first = serial
    summary = run_batch(pipeline, jobs=2, force=True, out=io.StringIO())
    assert summary.exit_code == 0, summary.outcomes
    assert _outputs(pipeline.parent / "baked") == first


@pytest.mark.slow
def test_dask_cluster_gives_the_same_bytes_and_survives_a_killed_worker(serial, dask_client):
    pipeline, first = serial
    root = pipeline.parent
    pids = dask_client.run(os.getpid)
    killed = []

    def kill_one_busy_worker():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            busy = [addr for addr, keys in dask_client.processing().items() if keys]
            if busy:
                time.sleep(0.5)                   # into the bake
                os.kill(pids[busy[0]], signal.SIGKILL)
                killed.append(busy[0])
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one_busy_worker)
    killer.start()
    summary = run_batch(pipeline, client=dask_client, force=True, out=io.StringIO())
    killer.join()
    assert killed, "no worker was seen baking"
    assert summary.exit_code == 0, summary.outcomes
    assert _outputs(root / "baked") == first
    assert not [p.name for p in (root / "baked").iterdir() if p.name.startswith(".")]


def test_bake_key_follows_sublayers_and_textures_of_a_layer_stack(tmp_path):
    """A shot layer over a set layer that holds the card and its alpha texture: the key lists
    all three files and changes when the sublayer (not the file named in the pipeline) changes."""
    from texvis_bake.batch.inputs import bake_key, dependencies
    from texvis_bake.config import BakeJob, SolverConfig

    write_rgba_png(tmp_path / "a.png", _alpha(1))
    write_card_usd(tmp_path / "set.usda", texture="a.png", light=True)
    (tmp_path / "shot.usda").write_text('#usda 1.0\n(\n    subLayers = [@./set.usda@]\n    metersPerUnit = 1\n'
                                        '    upAxis = "Y"\n)\n', encoding="utf-8")
    files, missing = dependencies(tmp_path / "shot.usda")
    assert [f.name for f in files] == ["shot.usda", "set.usda", "a.png"] and missing == []
    job = BakeJob(scene=str(tmp_path / "shot.usda"), output=str(tmp_path / "out.usda"))
    before, record = bake_key(job)
    assert set(record["inputs"]) == {"shot.usda", "set.usda", "a.png"}
    (tmp_path / "set.usda").write_text((tmp_path / "set.usda").read_text() + "\n", encoding="utf-8")
    assert bake_key(job)[0] != before
    # Thread counts do not change the bytes, so not the key either.
    assert bake_key(BakeJob(scene=job.scene, output=job.output, solver=SolverConfig(threads=1)))[0] == bake_key(job)[0]
