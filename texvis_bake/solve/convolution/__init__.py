"""Convolution links (DESIGN.md §4.1-4.2, seed §3-6): shadow masks by FFT convolution.

The stage reads as a pipeline of its own:

* :mod:`.blockers` - which surfaces lie between a source and a receiver (shaft culling, the
  seed's ``SelectBlockers``), a lower bound on the penumbra they cast, and their geometry clipped
  to the space between the two;
* :mod:`.decide` - whether a link should be a convolution link at all (receiver size, blockers,
  shadow sharpness, penumbra error, predicted cost) and with which resolution and sub-blockers;
* :mod:`.raster` - the one rasteriser (coverage of projected triangles, 4x4 supersampled);
* :mod:`.fft` - the one FFT helper (zero-padded correlation, source transform reused);
* :mod:`.mask` - the projection frame and the shadow mask of one link;
* :mod:`.textures` - radiosity textures on leaves: display grids, means, and the read-out;
* :mod:`.cost` - the FFT cost constant C, measured once per machine and cached.
"""
