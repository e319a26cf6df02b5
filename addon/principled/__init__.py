# SPDX-License-Identifier: GPL-3.0-or-later
"""Perceptual sliders that drive an ordinary Principled BSDF, no baking (Serrano et al. 2016, Sec. 7).

A part of the add-on of its own, in the add-on's layout: state on ``Material.perceptual_principled``
(:mod:`.properties`), the functionals they solve with (:mod:`.space`), the node they drive
(:mod:`.node`), the slider solve (:mod:`.sliders`), the operators (:mod:`.operators`) and the panels
(:mod:`.panel`). ``addon/__init__.py`` registers :data:`classes` and attaches the pointer
(:func:`register_pointer`) as it does the main edit's.

State lives on ``Material.perceptual_principled`` (:class:`.properties.PerceptualPrincipledProperties`):
the 14 sliders, the parameters the edit began with (the start: base colour, metallic, roughness,
specular), the sliders set since (the targets), the parameters last solved to, the attribute values
those are predicted to have, the node being driven and the functionals file
(:class:`core.edit.analytic.AnalyticFunctionals`). Enabling (or its refresh button) starts the edit
again at the node's current values; so does a slider moved, or a pin clicked, after the artist changed the
node's Base Color, Metallic, Roughness or Specular IOR Level by hand (the change is kept, not undone by
the sliders). The sliders set IOR to 1.5, the value their model of the Principled BSDF assumes.

:class:`.operators.APPEARANCE_OT_principled_enable` finds the material's Principled BSDF (the one feeding
the active Material Output, else the first; with none, one is added and wired to an unlinked output;
a surface driven by another shader is an error), reads its current inputs and loads the
parameter-space functionals: from the given ``.npz``, or from the cache under the extension's user
folder, or -- built with :func:`core.edit.analytic.build_from_space` from the built-in space -- in a
background job of :mod:`..session`.

A slider change is solved synchronously in its ``update`` callback: :meth:`PrincipledSpace.edit` from the
start, with every set slider as a target (so a slider value gives one set of parameters, whatever the
path to it, as in the main edit), on the 4 parameter features takes a few milliseconds, far below a
redraw, so no debounce timer is needed (unlike :mod:`..live`, which bakes a BRDF). The solved
parameters are written to the node's sockets and the sliders not set follow the new predictions. A pin
beside each set slider releases it (:class:`.operators.APPEARANCE_OT_principled_release`): the parameters
are solved again from the start for the sliders still set (after a change by hand: the edit starts again
at the node, with no slider set).
"""

from .operators import (APPEARANCE_OT_principled_disable, APPEARANCE_OT_principled_enable,
                        APPEARANCE_OT_principled_release)
from .panel import APPEARANCE_PT_principled, APPEARANCE_PT_principled_material
from .properties import PerceptualPrincipledProperties, register_pointer, unregister_pointer

classes = (
    PerceptualPrincipledProperties,
    APPEARANCE_OT_principled_enable,
    APPEARANCE_OT_principled_release,
    APPEARANCE_OT_principled_disable,
    APPEARANCE_PT_principled,
    APPEARANCE_PT_principled_material,
)

__all__ = ("classes", "register_pointer", "unregister_pointer")
