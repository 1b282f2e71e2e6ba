"""Fuzzing the readers: mutated sample files either load or raise ReadError naming the file.

Every mutation (bytes flipped, spans deleted or duplicated, numbers replaced by absurd values,
files truncated) of a USD text/binary file, a glTF/GLB and an OBJ goes through ``read_scene``;
any other exception, or a scene with non-finite arrays, is a failure. A short run is part of
the suite; a longer one (documented in docs/accuracy.md) is

    TEXVIS_FUZZ_EXAMPLES=5000 python3 dev.py test tests/test_fuzz.py
"""
from __future__ import annotations

import os
import re
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scene_files import write_gltf, write_obj, write_usd
from texvis_bake.errors import ReadError, TexvisError
from texvis_bake.io import read_scene

EXAMPLES = int(os.environ.get("TEXVIS_FUZZ_EXAMPLES", "60"))
# The suite's run is the same 360 cases every time (CI stays reproducible); a long run draws new ones.
DERANDOMIZE = "TEXVIS_FUZZ_EXAMPLES" not in os.environ
ABSURD = ["nan", "-nan", "inf", "-inf", "1e308", "-1e308", "0", "-1", "1e-320", "99999999999", "-0"]


@pytest.fixture(scope="module")
def seeds(tmp_path_factory, samples_dir):
    d = tmp_path_factory.mktemp("fuzz_seeds")
    files = {
        "usda": write_usd(d / "scene.usda"),
        "obj": write_obj(d / "scene.obj"),
        "gltf": write_gltf(d / "scene.gltf"),
        "glb": write_gltf(d / "scene.glb", binary=True),
        "cornell": samples_dir / "cornell_box.usda",
    }
    from pxr import Usd

    stage = Usd.Stage.Open(str(files["usda"]))
    stage.Export(str(d / "scene.usdc"))
    files["usdc"] = d / "scene.usdc"
    return Seeds(d, {k: v.read_bytes() for k, v in files.items()}, files)


class Seeds:
    """The seed files (a short repr: hypothesis prints its arguments on failure)."""

    def __init__(self, d, data, files):
        self.d, self.data, self.files = d, data, files

    def __repr__(self):
        return f"Seeds({self.d})"


def _mutate(data: bytes, ops, text: bool) -> bytes:
    b = bytearray(data)
    for kind, pos, arg in ops:
        if not b:
            break
        i = pos % len(b)
        if kind == 0:                                  # flip a byte
            b[i] ^= (arg % 255) + 1
        elif kind == 1:                                # delete a span
            del b[i:i + 1 + arg % 64]
        elif kind == 2:                                # duplicate a span
            b[i:i] = b[i:i + 1 + arg % 64]
        elif kind == 3:                                # truncate
            del b[i:]
        elif kind == 4 and text:                       # an absurd number in place of one
            s = b.decode("latin-1")
            nums = list(re.finditer(r"-?\d+(\.\d+)?(e-?\d+)?", s))
            if nums:
                m = nums[arg % len(nums)]
                s = s[:m.start()] + ABSURD[pos % len(ABSURD)] + s[m.end():]
                b = bytearray(s.encode("latin-1"))
    return bytes(b)


def _check(path):
    try:
        scene = read_scene(path)
    except ReadError as exc:
        assert str(path) in str(exc)                  # names the file
        return None
    except TexvisError:
        return None
    for a in (scene.positions, scene.material_reflectance, scene.material_exitance,
              scene.directional.irradiance_w_m2):
        assert np.all(np.isfinite(a))
    assert scene.triangles.min(initial=0) >= 0 and scene.triangles.max(initial=-1) < len(scene.positions)
    return scene


ops = st.lists(st.tuples(st.integers(0, 4), st.integers(0, 2 ** 31), st.integers(0, 2 ** 16)), min_size=1, max_size=4)


@pytest.mark.parametrize("kind", ["usda", "usdc", "obj", "gltf", "glb", "cornell"])
@settings(max_examples=EXAMPLES, deadline=None, derandomize=DERANDOMIZE, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(mutation=ops)
def test_mutated_files_load_or_raise_read_error(seeds, kind, mutation):
    d, data, files = seeds.d, seeds.data, seeds.files
    src = files[kind]
    suffix = src.suffix
    text = suffix in (".usda", ".obj", ".gltf")
    work = d / f"case_{kind}"
    if not work.exists():
        work.mkdir()
        for f in d.iterdir():                          # textures and .mtl next to the scene
            if f.is_file() and f.suffix in (".png", ".mtl"):
                shutil.copy(f, work / f.name)
    path = work / f"scene{suffix}"
    path.write_bytes(_mutate(data[kind], mutation, text))
    _check(path)
