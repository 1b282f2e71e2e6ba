"""What accuracy costs in time: converged references, error measures, the quality sweep and the
independent Mitsuba check.

``reference`` computes (and caches on disk by scene content) Monte Carlo radiosity at random
surface points with the penumbra points marked; ``metrics`` turns a bake into error figures at
those points (read through the lightmap, as the asset delivers it); ``sweep`` runs the quality
knob with and without convolution links and writes CSV, Markdown and a plot; ``mitsuba``
renders the scene with Mitsuba 3 and compares it with the preview of the baked asset.
"""
