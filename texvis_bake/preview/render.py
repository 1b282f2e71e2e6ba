"""Draw a :class:`PreviewScene`: ``albedo x lightmap + emission`` (display units) x 2^EV, sRGB.

One draw call per material and sidedness; 2 x 2 supersampling (averaged here) smooths edges so
golden images are stable. Depth is logarithmic in the distance (written per fragment), so
coplanar layers far from a camera with a 1 cm near plane do not fight. Single-sided surfaces
are culled from behind (so a camera outside a room sees in through its walls, as in a
renderer); double-sided ones are drawn from both sides. Alpha cut-outs are discarded where their
mask (nearest texel) is cut away.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .camera import View, choose_view
from .gl import create_context
from .load import PreviewScene, load_preview

_VERTEX = """
#version 330
uniform mat4 clip_from_world;
in vec3 position;
in vec2 uv0;
in vec2 uv1;
out vec2 v_uv0;
out vec2 v_uv1;
out float v_w;
void main() {
    v_uv0 = uv0;
    v_uv1 = uv1;
    gl_Position = clip_from_world * vec4(position, 1.0);
    v_w = 1.0 + gl_Position.w;
}
"""

_FRAGMENT = """
#version 330
uniform sampler2D lightmap;
uniform sampler2D albedo_texture;
uniform sampler2D cutout_texture;
uniform bool has_cutout;
uniform vec3 albedo_factor;
uniform vec3 emission;
uniform bool has_texture;
uniform bool unlit;
uniform float gain;
uniform float depth_scale;
in vec2 v_uv0;
in vec2 v_uv1;
in float v_w;
out vec4 colour;
void main() {
    // Logarithmic depth: the projection's depth has too little precision far from a camera
    // with a near plane of 1 cm, so surfaces a fraction of a millimetre apart fight.
    gl_FragDepth = log2(v_w) * depth_scale;
    // Alpha cut-outs: the nearest mask texel, as the bake reads it.
    if (has_cutout && texture(cutout_texture, v_uv0).r < 0.5) discard;
    vec3 light = texture(lightmap, v_uv1).rgb;
    vec3 c;
    if (unlit) {
        c = light;
    } else {
        vec3 albedo = albedo_factor;
        if (has_texture) albedo *= texture(albedo_texture, v_uv0).rgb;
        c = albedo * light + emission;
    }
    colour = vec4(c * gain, 1.0);
}
"""

SUPERSAMPLE = 2


def _texture(ctx, image: np.ndarray, repeat: bool):
    h, w = image.shape[:2]
    tex = ctx.texture((w, h), 3, np.ascontiguousarray(image, dtype=np.float32).tobytes(), dtype="f4")
    tex.repeat_x = tex.repeat_y = repeat
    if repeat:
        tex.build_mipmaps()
        tex.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
    else:
        tex.filter = (ctx.LINEAR, ctx.LINEAR)
    return tex


def _mask_texture(ctx, present: np.ndarray):
    tex = _texture(ctx, np.repeat(present.astype(np.float32)[..., None], 3, axis=2), repeat=True)
    tex.filter = (ctx.NEAREST, ctx.NEAREST)
    return tex


def render(scene: PreviewScene, view: View, size: tuple[int, int], exposure_ev: float = 0.0,
           supersample: int = SUPERSAMPLE) -> np.ndarray:
    """(h,w,3) float32 linear display values (1.0 = display white at exposure 0), the mean of
    ``supersample`` x ``supersample`` samples per pixel."""
    import moderngl

    w, h = size
    sw, sh = w * supersample, h * supersample
    ctx = create_context()
    try:
        prog = ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((sw, sh), 4, dtype="f4")],
                              depth_attachment=ctx.depth_renderbuffer((sw, sh)))
        fbo.use()
        ctx.viewport = (0, 0, sw, sh)
        ctx.clear(0.0, 0.0, 0.0, 1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.front_face = "ccw"
        ctx.cull_face = "back"
        prog["clip_from_world"].write(view.view_projection(w / h).T.astype(np.float32).tobytes())
        prog["gain"].value = float(2.0 ** exposure_ev)
        prog["depth_scale"].value = float(1.0 / np.log2(view.far + 1.0))
        lightmap = _texture(ctx, scene.lightmap, repeat=False)
        lightmap.use(0)
        prog["lightmap"].value = 0
        prog["albedo_texture"].value = 1
        prog["cutout_texture"].value = 2
        white = _texture(ctx, np.ones((1, 1, 3), np.float32), repeat=True)
        textures = [None if t is None else _texture(ctx, t, repeat=True) for t in scene.albedo_texture]
        cutouts = [None if c is None else _mask_texture(ctx, c) for c in (scene.cutout or [None] * len(textures))]
        double = (scene.tri_double_sided if scene.tri_double_sided is not None
                  else np.ones(len(scene.tri_material), bool))
        groups = np.unique(np.column_stack([scene.tri_material, double]), axis=0)
        for m, two_sided in groups:
            sel = np.repeat((scene.tri_material == m) & (double == two_sided), 3)
            if two_sided:
                ctx.disable(moderngl.CULL_FACE)
            else:
                ctx.enable(moderngl.CULL_FACE)
            data = np.hstack([scene.positions[sel], scene.uv0[sel], scene.uv1[sel]]).astype(np.float32)
            vbo = ctx.buffer(data.tobytes())
            vao = ctx.vertex_array(prog, [(vbo, "3f 2f 2f", "position", "uv0", "uv1")])
            (textures[m] or white).use(1)
            (cutouts[m] or white).use(2)
            prog["has_cutout"].value = cutouts[m] is not None
            prog["has_texture"].value = textures[m] is not None
            prog["unlit"].value = bool(scene.unlit[m])
            prog["albedo_factor"].value = tuple(float(x) for x in scene.albedo_factor[m])
            prog["emission"].value = tuple(float(x) for x in scene.emission[m])
            vao.render(moderngl.TRIANGLES)
            vao.release()
            vbo.release()
        px = np.frombuffer(fbo.read(components=3, dtype="f4"), dtype=np.float32).reshape(sh, sw, 3)[::-1]
    finally:
        ctx.release()
    return px.reshape(h, supersample, w, supersample, 3).mean(axis=(1, 3))


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {text!r}: expected WxH, e.g. 512x512") from None
    if not (8 <= w <= 8192 and 8 <= h <= 8192):
        raise ConfigError(f"--size {text!r}: each side must be 8..8192 pixels")
    return w, h


def preview_file(asset: str | Path, output: str | Path, *, camera: str | None = None,
                 exposure_ev: float = 0.0, size: tuple[int, int] = (512, 512), overwrite: bool = False) -> dict:
    """Render ``asset`` to the 8-bit sRGB PNG ``output``; returns what was drawn."""
    from ..io.images import write_png
    from ..outputs import check_writable

    output = Path(output)
    if output.suffix.lower() != ".png":
        raise ConfigError(f"{output}: the preview is written as .png")
    check_writable(output, overwrite)
    scene = load_preview(asset)
    view = choose_view(scene, camera)
    img = render(scene, view, size, exposure_ev)
    write_png(output, img, 1.0, overwrite=overwrite, attrs={"texvis:exposure_ev": str(exposure_ev)})
    return {"camera": view.name, "size": size, "triangles": len(scene.tri_material),
            "mean_display_value": float(img.mean())}
