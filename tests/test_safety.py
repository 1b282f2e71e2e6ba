"""Determinism, resource limits and interruption: the same input gives the same bytes, a bake
over its limits stops with a clear error, and an interrupted bake leaves nothing behind."""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time

import pytest

from texvis_bake.cli import main


def _digest(d):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir()) if p.is_file()}


@pytest.mark.slow
def test_same_input_same_bytes_with_one_and_two_threads(samples_dir, tmp_path):
    """Outputs (USD, glTF, EXR, PNG) are byte-identical across runs and thread counts."""
    runs = {}
    for name, threads in (("a", "1"), ("b", "2"), ("c", "2")):
        d = tmp_path / name
        d.mkdir()
        for out in ("out.usda", "out.glb"):
            assert main(["bake", str(samples_dir / "office.usda"), "-o", str(d / out), "-q", "--quality", "low",
                         "--threads", threads]) == 0
        runs[name] = _digest(d)
    assert set(runs["a"]) == {"out.usda", "out.glb", "out_lightmap.exr", "out_lightmap.png"}
    assert runs["a"] == runs["b"] == runs["c"]


@pytest.mark.parametrize("flag, value, needle", [("--time-limit", "0.3", "time limit of 0.3 s"),
                                                 ("--max-memory", "64", "memory limit of 64 MiB")])
def test_limits_stop_the_bake_with_a_clear_error(samples_dir, tmp_path, capsys, flag, value, needle):
    out = tmp_path / "o.glb"
    assert main(["bake", str(samples_dir / "office.usda"), "-o", str(out), "-q", flag, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]
    assert list(tmp_path.iterdir()) == []                    # no output, no lightmap, no temp file


def test_memory_prediction_bounds_the_link_count():
    from texvis_bake.errors import LimitError
    from texvis_bake.limits import Budget

    b = Budget(max_memory_mib=10_000)
    b.check("x", links=1_000_000, elements=100_000)            # ~0.4 GiB: fine
    with pytest.raises(LimitError, match="--max-memory"):
        b.check("refining links", links=100_000_000, elements=1_000_000)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_bake_leaves_no_output(samples_dir, tmp_path, sig):
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "texvis_bake", "bake", str(samples_dir / "office.usda"),
                             "-o", str(tmp_path / "out.usdc"), "--quality", "ultra", "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    time.sleep(5.0)                                           # mid-bake (ultra takes ~15 s here)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()[-500:]
    assert b"interrupted" in err
    assert list(tmp_path.iterdir()) == []
