# SPDX-License-Identifier: GPL-3.0-or-later
"""State of the Principled sliders on ``Material.perceptual_principled``: the sliders, the solved parameters."""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    BoolVectorProperty,
    FloatProperty,
    FloatVectorProperty,
    PointerProperty,
    StringProperty,
)
from bpy.types import PropertyGroup

from ...core.perception.ratings import ATTRIBUTE_LABELS, ATTRIBUTE_TOOLTIPS, ATTRIBUTES
from .. import guard
from .sliders import on_slider


def _show_status(text: str, props, *_args) -> None:
    props.status = text


def _slider_update(name):
    @guard.guarded_update(f"the Principled {name} slider", show=_show_status)  # a failure is a status line
    def update(self, context):
        on_slider(self.id_data, name)
    return update


class PerceptualPrincipledProperties(PropertyGroup):
    """Perceptual sliders driving a material's Principled BSDF (see :mod:`addon.principled`)."""

    enabled: BoolProperty(name="Enabled", default=False, options=set(),
                          description="The sliders drive this material's Principled BSDF")
    functionals_path: StringProperty(
        name="Functionals File", subtype='FILE_PATH', options={'PATH_SUPPORTS_BLEND_RELATIVE'}, default="",
        description="Parameter-space functionals (.npz of `python -m core analytic-functionals`)")
    source_label: StringProperty(name="Predicted From", options=set(),
                                 description="Library and score kind the functionals were fitted to")
    node_name: StringProperty(name="Node", options=set(), description="The Principled BSDF node driven")
    base_color: FloatVectorProperty(name="Base Color", size=3, subtype='COLOR', min=0.0, max=1.0,
                                    default=(0.8, 0.8, 0.8), options=set(),
                                    description="Solved base colour (linear RGB)")
    metallic_input: FloatProperty(name="Metallic", min=0.0, max=1.0, default=0.0, options=set(),
                            description="Solved Metallic input")
    roughness_input: FloatProperty(name="Roughness", min=0.0, max=1.0, default=0.5, options=set(),
                             description="Solved Roughness input")
    specular_input: FloatProperty(name="Specular IOR Level", min=0.0, max=1.0, default=0.5, options=set(),
                            description="Solved Specular IOR Level input (at IOR 1.5)")
    # The edit's start, which every slider solve begins from (as the main edit's does), and the sliders
    # set since: the targets. ``has_start`` is False on materials enabled by a version that kept none.
    has_start: BoolProperty(name="Has Start", default=False, options=set(),
                            description="The parameters the sliders' edit began with are recorded")
    start: FloatVectorProperty(name="Start", size=6, min=0.0, max=1.0, default=(0.8, 0.8, 0.8, 0.0, 0.5, 0.5),
                               options=set(), description="Parameters the edit began with: base colour "
                               "(linear RGB), Metallic, Roughness and Specular IOR Level inputs")
    targeted: BoolVectorProperty(name="Set Sliders", size=len(ATTRIBUTES), options=set(),
                                 description="Sliders the artist has set since the edit began (the targets)")
    predicted: FloatVectorProperty(name="Predicted", size=len(ATTRIBUTES), options=set(),
                                   description="Attributes predicted for the solved parameters")
    status: StringProperty(name="Status", options=set(), description="Last message of the sliders (lines)")
    outdated_recipe: BoolProperty(name="Earlier Recipe", default=False, options=set(),
                                  description="The functionals were fitted by an earlier version's recipe")

    # The 14 sliders are named by the attribute keys ("metallic" is the *attribute*; the node's
    # Metallic input is ``metallic_input``).

    for _name in ATTRIBUTES:
        __annotations__[_name] = FloatProperty(
            name=ATTRIBUTE_LABELS[_name], description=ATTRIBUTE_TOOLTIPS[_name],
            default=0.5, min=0.0, max=1.0, subtype='FACTOR', precision=3,
            options=set(), update=_slider_update(_name))
    del _name


def register_pointer():
    """Attach ``Material.perceptual_principled`` (idempotent)."""
    if not hasattr(bpy.types.Material, "perceptual_principled"):
        bpy.types.Material.perceptual_principled = PointerProperty(type=PerceptualPrincipledProperties)


def unregister_pointer():
    """Detach ``Material.perceptual_principled`` (idempotent)."""
    if hasattr(bpy.types.Material, "perceptual_principled"):
        del bpy.types.Material.perceptual_principled
