"""Perceptual control space for measured BRDFs (Serrano et al. 2016), Blender-independent core.

Pure numpy/scipy; never imports bpy. Sub-packages follow the pipeline, each importing only from those
before it (tests/test_layers.py checks this):

- base modules: ``errors`` (the one exception hierarchy), ``artifact`` (versioned files, atomic writes,
  readers that check sizes first), ``outputs`` (output-path checks), ``limits`` (the colour controls' bounds),
  ``forked`` (tasks mapped over forked processes, one per core).
- ``brdf``: the MERL grid, MERL files, neural and analytic BRDF models, colour, the analytic library.
- ``upstream``: locating, verifying and downloading the public data; the authors' published numbers.
- ``perception``: survey ratings and mean opinion scores, RBF functionals, the attribute predictor.
- ``space``: the log-relative PC space, its basis, the hull of real materials, control spaces.
- ``bake``: a tabulated BRDF as shader lobes; the lookup-texture file.
- ``render``: the numpy reference renderer, HDRIs, image differences, validation against Cycles.
- ``edit``: the inverse solve, edit state and colour, presets, gamut guidance, similarity, analytic spaces.
- ``report``: the paper's figures from the data; the headless PCA demo.
- ``cli``: ``python -m core ...``, the top layer.
"""

__version__ = "0.1.0"
