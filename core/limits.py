"""Ranges of the colour controls, shared by the command line, the presets, the core's saturation check and
the add-on's properties.

The add-on's ``hue_shift``, ``saturation`` and ``lightness`` properties (addon/properties.py) carry the
same bounds as Blender ``min``/``max``; ``python -m core edit`` refuses values outside them, so a value
the add-on cannot hold (``--lightness 1e39``) never reaches the solve. Each pair is ``(low, high)``,
both inclusive.
"""

from __future__ import annotations

#: Hue rotation of every component's chroma vector, in degrees.
HUE_SHIFT_DEG = (-180.0, 180.0)
#: Factor on every component's chroma (1 keeps it, 0 greys it out). Beyond 2 the luminance cannot always be
#: held: over the built-in space's 100 materials at hues 0, 120 and -120, no edit at saturation 2 moved it
#: by more than 0.9%, but 1 edit of 300 at 2.25 moved it by 47% and 3 at 2.5 by up to a factor of 160 (an
#: emptied channel cannot be scaled back; benchmarks/bench_colour.py). The core refuses more than 2.
SATURATION = (0.0, 2.0)
#: Factor on the direction-averaged luminance (1 keeps it); above 0, since 0 would be black.
LIGHTNESS = (0.05, 20.0)
#: Weight of a held attribute's drift in the solve (``edit --hold``), relative to a target's (1). The
#: add-on has no hold control. 1e6 still solves on the synthetic test space and 1e30 gives NaN (the held
#: terms swamp the normal matrix), so the command line stops well below, at a thousand.
HOLD_WEIGHT = (0.0, 1000.0)
