"""First contact: importing compiles nothing, ``--help`` is quick, ``warmup`` compiles what a
bake needs (texvis_bake.warmup)."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

IMPORT_ALL = """
import importlib, pkgutil, texvis_bake
for m in pkgutil.walk_packages(texvis_bake.__path__, "texvis_bake."):
    if m.name.endswith("__main__"):
        continue
    importlib.import_module(m.name)
from texvis_bake.warmup import compiled_kernels, kernels
print(len(kernels()), compiled_kernels())
"""


def _run(code: str, env_extra: dict | None = None) -> str:
    env = {**os.environ, **(env_extra or {})}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          env=env).stdout


def test_importing_every_module_compiles_nothing():
    """Kernels compile (or load from numba's cache) on first use only: a module that called one
    at import would make every command, ``--help`` included, pay for it."""
    n_kernels, compiled = map(int, _run(IMPORT_ALL).split())
    assert n_kernels > 30                      # the walk found the kernels
    assert compiled == 0


def test_help_is_quick():
    """``texvis-bake --help`` imports no solver module (measured 0.2-0.3 s)."""
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "texvis_bake", "--help"], capture_output=True, text=True, check=True)
    elapsed = time.perf_counter() - t0
    assert "warmup" in out.stdout
    assert elapsed < 5.0, elapsed              # generous for a loaded CI machine; the target is 1 s
    loaded = _run("import sys, texvis_bake.cli; print(' '.join(m for m in sys.modules if m.startswith('texvis_bake')))")
    assert "texvis_bake.solve" not in loaded and "numba" not in _run(
        "import sys, texvis_bake.cli; print(' '.join(sys.modules))").split()


WARM_THEN_BAKE = """
import os, sys, tempfile
from texvis_bake.warmup import compiled_kernels, kernels, warm_up
from texvis_bake.config import BakeJob
from texvis_bake.pipeline import run_bake
info = warm_up()
before = compiled_kernels()
had = {(k.__module__, k.__name__): set(map(str, k.signatures)) for k in kernels()}
d = tempfile.mkdtemp()
run_bake(BakeJob(scene=sys.argv[1], output=os.path.join(d, "cornell.usdc")))
new = [f"{k.__module__}.{k.__name__}{s}" for k in kernels() for s in map(str, k.signatures)
       if s not in had.get((k.__module__, k.__name__), set())]
print(before, compiled_kernels(), info["seconds"]["bake"])
for line in new:
    print(line)
"""


@pytest.mark.slow
def test_warmup_compiles_every_kernel_a_bake_needs(samples_dir, tmp_path):
    """After ``warm_up`` (the generated room) a bake of the Cornell sample, with its convolution
    links, ray transport and final gather, needs no kernel signature the warm-up did not make."""
    env = {**os.environ, "HOME": str(tmp_path), "XDG_CACHE_HOME": str(tmp_path / "cache")}
    out = subprocess.run([sys.executable, "-c", WARM_THEN_BAKE, str(samples_dir / "cornell_box.usda")],
                         capture_output=True, text=True, check=True, env=env).stdout.splitlines()
    before, after = map(int, out[0].split()[:2])
    assert before > 25
    assert after == before, f"{after - before} kernel signatures compiled after the warm-up: {out[1:]}"


def test_plain_progress_prints_one_line_per_stage(samples_dir, tmp_path):
    """``--progress plain`` (for logs): a line per stage as it starts, no carriage returns."""
    from texvis_bake.cli import main

    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["bake", str(samples_dir / "occluder_floor.usda"), "-o", str(tmp_path / "o.usdc"),
                     "--quality", "draft", "--progress", "plain"]) == 0
    lines = err.getvalue().splitlines()
    assert "\r" not in err.getvalue()
    for stage in ("loading", "preparing hierarchy", "solving", "lightmap atlas", "lightmap texels", "writing"):
        assert any(stage in line for line in lines), (stage, lines)
    assert all(line.startswith("[texvis-bake ") for line in lines)


def test_the_packaged_occluder_scene_is_the_occluder_sample(samples_dir):
    """bench shadows builds its occluder scene in the package; it is the sample file's scene."""
    import numpy as np

    from texvis_bake.bench.occluder import make_occluder_floor
    from texvis_bake.io import read_scene

    made, read = make_occluder_floor(), read_scene(samples_dir / "occluder_floor.usda")
    assert made.object_names == read.object_names and made.material_names == read.material_names
    np.testing.assert_allclose(made.triangle_vertices(), read.triangle_vertices(), atol=1e-6)
    for name in ("tri_object", "tri_material", "tri_double_sided", "tri_source_face", "object_is_light"):
        np.testing.assert_array_equal(getattr(made, name), getattr(read, name), err_msg=name)
    np.testing.assert_allclose(made.material_reflectance, read.material_reflectance, atol=1e-6)
    np.testing.assert_allclose(made.material_exitance, read.material_exitance, rtol=1e-9)


def test_progress_estimates_the_time_left_from_the_stage_rate():
    """A stage that reports fractions gets a bar and the time left from its rate so far; a new
    stage (``force``) or a falling fraction starts the estimate again."""
    import io

    from texvis_bake.progress import Progress

    now = [0.0]
    out = io.StringIO()
    p = Progress(style="plain", stream=out, heartbeat_s=0.0, clock=lambda: now[0])
    p.update("tracing", force=True)
    p.update("tracing", fraction=0.0)
    now[0] = 10.0
    p.update("tracing", fraction=0.25)          # 25 % in 10 s: 30 s left
    now[0] = 20.0
    p.update("tracing", fraction=0.5)           # 50 % in 20 s: 20 s left
    now[0] = 21.0
    p.update("bounces", fraction=0.1)           # fraction fell: a new stage, no estimate yet
    now[0] = 23.0
    p.update("writing", force=True)
    lines = out.getvalue().splitlines()
    assert lines[2].endswith("[#####---------------]  25 %, ~30s left"), lines[2]
    assert lines[3].endswith(" 50 %, ~20s left"), lines[3]
    assert "left" not in lines[4] and lines[4].endswith(" 10 %")
    assert lines[5].endswith("writing")
    assert p.remaining_s(0.5, 30.0) is None      # after ``force`` the stage's rate is unknown


def test_terminal_progress_shows_bars_for_the_tracing_and_gather_stages(samples_dir, tmp_path):
    """On a terminal (the line style) the ray-tracing and final-gather stages show how far they
    are: the bake's progress stream carries their bars up to 100 %."""
    import io

    from texvis_bake.config import BakeJob, SolverConfig
    from texvis_bake.pipeline import run_bake
    from texvis_bake.progress import Progress

    out = io.StringIO()
    run_bake(BakeJob(scene=str(samples_dir / "occluder_floor.usda"), output=str(tmp_path / "o.usdc"),
                     solver=SolverConfig(quality="draft")), Progress(style="line", stream=out, interval_s=0.0))
    shown = out.getvalue().split("\r\x1b[K")
    for stage in ("indirect light: tracing", "final gather"):
        bars = [s for s in shown if stage in s and "%" in s]
        assert bars, (stage, shown[-5:])
        assert "] 100 %" in bars[-1], (stage, bars[-3:])
