"""Batch bakes (``texvis-bake run PIPELINE.toml``): a pipeline file's scenes, each baked unless
its outputs are up to date, serially, in local processes or on a Dask cluster.

:mod:`.spec` reads the file into tasks, :mod:`.inputs` hashes what each scene is made of,
:mod:`.manifest` records what made each output, :mod:`.execute` runs the bakes and
:mod:`.run` ties them together.
"""
