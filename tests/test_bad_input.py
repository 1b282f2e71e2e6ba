"""Bad input, class by class: each gives exit code 2 and one line on stderr naming the file and
the prim or element, writes no output and leaves the input untouched."""
from __future__ import annotations

import hashlib

import pytest

from scene_files import write_gltf
from texvis_bake.cli import main

FLOOR = '''#usda 1.0
(
    metersPerUnit = 1
    upAxis = "Y"
)
def Mesh "floor"
{
    int[] faceVertexCounts = [4]
    int[] faceVertexIndices = [%s]
    point3f[] points = [(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)]
}
'''
LIGHT = '''def SphereLight "bulb"
{
    float inputs:radius = 0.1
    %s
    double3 xformOp:translate = (0, 1, 0)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
'''


def _usda(body: str, indices: str = "0, 3, 2, 1"):
    return lambda d: _write(d / "scene.usda", FLOOR % indices + body)


def _write(path, text):
    path.write_text(text)
    return path


def _textured(d):
    bound = FLOOR.replace('def Mesh "floor"\n{', 'def Mesh "floor" (\n    prepend apiSchemas = ["MaterialBindingAPI"]\n)\n'
                                                  '{\n    rel material:binding = </M>')
    return _write(d / "scene.usda", bound % "0, 3, 2, 1" + LIGHT % "" + '''def Material "M"
{
    token outputs:surface.connect = </M/s.outputs:surface>
    def Shader "s"
    {
        uniform token info:id = "UsdPreviewSurface"
        color3f inputs:diffuseColor.connect = </M/t.outputs:rgb>
        token outputs:surface
    }
    def Shader "t"
    {
        uniform token info:id = "UsdUVTexture"
        asset inputs:file = @missing.png@
        float3 outputs:rgb
    }
}
''')


def _truncated_glb(d):
    full = write_gltf(d / "full.glb", binary=True).read_bytes()
    (d / "full.glb").unlink()
    p = d / "scene.glb"
    p.write_bytes(full[: len(full) // 2])
    return p


def _garbage_usdc(d):
    p = d / "scene.usdc"
    p.write_bytes(b"PXR-USDC" + bytes(range(256)) * 8)
    return p


def _gltf_bad_index(d):
    import json

    p = write_gltf(d / "scene.gltf")
    g = json.loads(p.read_text())
    g["meshes"][0]["primitives"][0]["material"] = 7
    p.write_text(json.dumps(g))
    return p


CASES = {
    # name: (writer, text the message must hold, element it must name)
    "malformed usda": (lambda d: _write(d / "scene.usda", '#usda 1.0\ndef Mesh "floor" {\n  point3f[] points = [(0,0\n'),
                       "not a readable USD file", None),
    "garbage usdc": (_garbage_usdc, "not a readable USD file", None),
    "truncated glb": (_truncated_glb, "not a readable glTF file", None),
    "index out of range (USD)": (_usda(LIGHT % "", "0, 3, 2, 9"), "out of range", "/floor"),
    "index out of range (glTF material)": (_gltf_bad_index, "material 7 does not exist", None),
    "missing texture": (_textured, "texture not found", "/M"),
    "negative intensity": (_usda(LIGHT % "float inputs:intensity = -3"), "negative light intensity", "/bulb"),
    "NaN intensity": (_usda(LIGHT % "float inputs:intensity = nan"), "non-finite", "/bulb"),
    "zero-size light": (_usda(LIGHT.replace("float inputs:radius = 0.1", "float inputs:radius = 0") % ""),
                        "size must be positive", "/bulb"),
    "unsupported prim": (_usda(LIGHT % "" + 'def BasisCurves "hair"\n{\n    int[] curveVertexCounts = [2]\n'
                               '    point3f[] points = [(0, 0, 0), (0, 1, 0)]\n}\n'), "not supported", "/hair"),
    "unsupported light": (_usda('def DomeLight "sky"\n{\n    asset inputs:texture:file = @sky.exr@\n'
                                '    token inputs:texture:format = "mirroredBall"\n}\n'), "mirroredBall", "/sky"),
    "empty scene": (lambda d: _write(d / "scene.usda", '#usda 1.0\ndef Xform "world"\n{\n}\n'), "no geometry", None),
    "no lights": (_usda(""), "no light", None),
    "absurd coordinates": (lambda d: _write(d / "scene.usda", (FLOOR % "0, 3, 2, 1").replace("(1, 0, 1)", "(1e20, 0, 1)")
                                            + LIGHT % ""), "not a plausible scene scale", "/floor"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_exit_2_one_line_no_output(tmp_path, capsys, case):
    writer, needle, element = CASES[case]
    src = writer(tmp_path)
    before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in tmp_path.iterdir()}
    out = tmp_path / "out" / "baked.glb"
    assert main(["bake", str(src), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    line = err[0]
    assert line.startswith("texvis-bake: error: ") and "Traceback" not in line
    assert str(src) in line and needle in line, line
    if element:
        assert f"[{element}]" in line, line
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []
    assert {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in tmp_path.iterdir() if p.is_file()} == before


@pytest.mark.slow
def test_skip_flags_bake_around_unsupported_content(tmp_path):
    src = CASES["unsupported prim"][0](tmp_path)
    assert main(["bake", str(src), "-o", str(tmp_path / "o.glb"), "-q", "--skip-unsupported-prims",
                 "--quality", "draft"]) == 0
    (tmp_path / "b").mkdir()
    src2 = _usda(LIGHT % "" + 'def DomeLight "sky"\n{\n}\n')(tmp_path / "b")
    assert main(["bake", str(src2), "-o", str(tmp_path / "o2.glb"), "-q", "--skip-unsupported-lights",
                 "--quality", "draft"]) == 0


def test_no_lights_bakes_black_only_when_asked(tmp_path):
    src = _usda("")(tmp_path)
    out = tmp_path / "o.glb"
    assert main(["bake", str(src), "-o", str(out), "-q", "--allow-no-lights", "--quality", "draft"]) == 0
    assert out.is_file()
