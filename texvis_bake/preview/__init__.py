"""Preview renderer: a lightmapped USD or glTF output drawn headless with OpenGL (moderngl, EGL).

``load`` reads the asset into a :class:`~texvis_bake.preview.load.PreviewScene` (geometry, both UV
sets, materials, the lightmap in W/m^2), ``camera`` builds the view (the file's camera or an
automatic framing), ``render`` draws ``albedo x lightmap + emission`` in display units (1.0 =
the bake's display white) times ``2**exposure`` and writes sRGB. ``gl`` is the one place that
creates an OpenGL context.
"""
