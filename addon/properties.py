# SPDX-License-Identifier: GPL-3.0-or-later
"""Per-material editing state, stored in a PropertyGroup on ``bpy.types.Material.perceptual``.

Everything needed to restore an edit lives here, so it is saved in the .blend file and restored by
undo together with the material: which control space (``space_kind`` and ``space_path``, checked
against ``space_fingerprint``), the starting material (``source``), the current per-component Lab
(``lab``, 5 x 3 floats, *before* the colour controls), the 14 slider values, hue shift,
saturation and lightness, the slider values ``lab`` was solved for (``solved``), the edit path and the last
solve's report.

Why ``solved`` as well as the sliders: a slider change is solved later, by a timer (see
:mod:`.live`), so an undo step or a saved file can hold a slider that was moved but not yet solved.
The sliders that differ from ``solved`` are exactly the pending targets. Each solve starts from the
starting material with every slider set since then (``targeted``) as a target, so a slider value gives
one state whatever the path taken to it; the solve is deterministic, so :mod:`.live` can finish the edit after an undo, a redo or a file load and reach the
same state the timer would have.
"""

import math

import bpy
from bpy.props import (
    BoolProperty,
    BoolVectorProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    PointerProperty,
    StringProperty,
)
from bpy.types import PropertyGroup

from ..core import limits
from ..core.perception.ratings import ATTRIBUTE_LABELS, ATTRIBUTE_TOOLTIPS, ATTRIBUTES
from . import guard

#: The sliders as the paper groups them: (panel heading, attribute keys).
ATTRIBUTE_GROUPS = (
    ("Material-like", ("plastic", "rubber", "metallic", "fabric", "ceramic")),
    ("Visual", ("soft", "hard", "matte", "glossy", "bright", "rough")),
    ("Reflections", ("refstrng", "refsharp", "reftint")),
)
#: Slider labels inside the "Reflections" group, where "... of reflections" would be repeated.
SHORT_LABELS = {"refstrng": "Strength", "refsharp": "Sharpness", "reftint": "Tint"}

N_COMPONENTS = 5  # per-component Lab: 5 principal components x (L, a, b)
N_LAB = 3 * N_COMPONENTS
#: Most points kept in the edit path shown by the slice plot (older ones are dropped).
PATH_LENGTH = 64

SPACE_KINDS = (
    ('NONE', "None", "No control space chosen yet"),
    ('BUILTIN', "Built-in", "The built-in space: offline, attributes predicted by a model"),
    ('HUMAN', "Human-rated", "The space of Serrano et al. 2016, built from public human ratings"),
    ('FILE', "File", "A control space loaded from a .npz file"),
)
_AXES = tuple((str(i), f"L{i + 1}", f"Coordinate {i + 1}: lightness L of principal component {i + 1}, / 100")
              for i in range(N_COMPONENTS))


def active_material(context):
    """The material the add-on edits in ``context``, or None.

    ``context.material`` first (the Properties editor's material tab sets it), then the active
    object's active material. ``getattr`` because contexts differ: some have neither member.
    """
    material = getattr(context, "material", None)
    if material is not None:
        return material
    obj = getattr(context, "active_object", None)
    return getattr(obj, "active_material", None) if obj is not None else None


def _status(text: str, props, *_args) -> None:
    """Show a failed ``update`` callback on the material's status line (the :mod:`.guard` hook)."""
    props.status = text


def _attribute_update(name):
    """The ``update`` callback of one slider: hand the change to :mod:`.live` (which debounces it)."""
    @guard.guarded_update(f"the {name} slider", show=_status)
    def update(self, context):
        from . import live  # deferred: live imports this module

        live.on_attribute_changed(self.id_data, name)
    return update


@guard.guarded_update("the colour controls", show=_status)
def _colour_update(self, context):
    from . import live

    live.on_colour_changed(self.id_data)


@guard.guarded_update("the slice plot settings", show=_status)
def _plot_update(self, context):
    from . import plot

    plot.schedule(self.id_data)


class PerceptualPathPoint(PropertyGroup):
    """One point of the edit path: control-space coordinates (the five L / 100)."""

    x: FloatVectorProperty(name="Coordinates", size=N_COMPONENTS, options=set(),
                           description="Control-space coordinates of this point: the five L / 100")


class PerceptualMaterialProperties(PropertyGroup):
    """Perceptual-editing state of one material (see the module docstring)."""

    space_kind: EnumProperty(name="Control Space", items=SPACE_KINDS, default='NONE', options=set(),
                             description="Which control space the sliders of this material edit in")
    space_path: StringProperty(
        name="Control Space File",
        description="File holding the perceptual control space (PCA basis and attribute mappings)",
        subtype='FILE_PATH',
        # Since Blender 4.5 a path property must opt in to "//" (relative to the .blend file).
        options={'PATH_SUPPORTS_BLEND_RELATIVE'},
        default="",
    )
    space_fingerprint: StringProperty(name="Space Fingerprint", options=set(),
                                      description="SHA-256 of the control space the edit was made in")
    space_label: StringProperty(name="Space", options=set(), description="What the control space is")
    source: StringProperty(name="Starting Material", options=set(),
                           description="Material of the space's library the edit started from")
    lab: FloatVectorProperty(name="Lab", size=N_LAB, options=set(),
                             description="Per-component CIELab (5 x L, a, b) before the colour controls")
    solved: FloatVectorProperty(name="Solved", size=len(ATTRIBUTES), options=set(),
                                description="Slider values the stored Lab was solved for")
    targeted: BoolVectorProperty(name="Set Sliders", size=len(ATTRIBUTES), options=set(),
                                 description="Sliders set since the edit started: every solve, from the "
                                             "starting material, meets all of them at their values")
    # An angle: Blender shows degrees and stores radians; live.hue_shift_deg gives the core its degrees.
    hue_shift: FloatProperty(
        name="Hue Shift", description="Rotate the hue of every component's colour (an angle, -180° to 180°)",
        subtype='ANGLE', default=0.0, min=math.radians(limits.HUE_SHIFT_DEG[0]),
        max=math.radians(limits.HUE_SHIFT_DEG[1]), precision=1, options=set(),
        update=_colour_update)
    saturation: FloatProperty(
        name="Saturation", description="Scale the saturation of every component (1 keeps it, 0 greys it out)",
        default=1.0, min=limits.SATURATION[0], soft_max=2.0, max=limits.SATURATION[1], precision=3, options=set(),
        update=_colour_update)
    lightness: FloatProperty(
        name="Lightness",
        description="Scale the reflectance at every angle: lighter or darker, same finish (1 keeps it, 0.5 halves "
                    "it). Moves the attributes too, above all Bright",
        default=1.0, min=limits.LIGHTNESS[0], soft_min=0.25, soft_max=2.0, max=limits.LIGHTNESS[1], precision=3,
        options=set(),
        update=_colour_update)
    path: CollectionProperty(type=PerceptualPathPoint, name="Edit Path",
                             description="Points of the last edits, oldest first, drawn in the slice plot")
    reached: BoolProperty(name="Reached", default=True, options=set(),
                          description="The last edit met every target")
    at_boundary: BoolProperty(name="At Boundary", default=False, options=set(),
                              description="The last edit stopped at the boundary of real materials")
    active_attribute: EnumProperty(
        name="Plotted Attribute", description="Attribute whose functional the slice plot shows",
        items=tuple((a, ATTRIBUTE_LABELS[a], ATTRIBUTE_TOOLTIPS[a]) for a in ATTRIBUTES),
        default="glossy", options=set(), update=_plot_update)
    plot_x: EnumProperty(name="Horizontal Axis", items=_AXES, default="0", options=set(), update=_plot_update,
                         description="Control-space coordinate along the slice plot's horizontal axis")
    plot_y: EnumProperty(name="Vertical Axis", items=_AXES, default="1", options=set(), update=_plot_update,
                         description="Control-space coordinate along the slice plot's vertical axis")
    node_group: PointerProperty(name="Lookup Node Group", type=bpy.types.ShaderNodeTree, options=set(),
                                description="The node group (with its lookup texture) that renders the edited look")
    applied: BoolProperty(name="Applied", default=False, options=set(),
                          description="The material currently renders the edited look")
    status: StringProperty(name="Status", options=set(), description="Last message of the live update")

    # The 14 sliders, one FloatProperty each, named by the attribute keys (plastic, ..., reftint).
    for _name in ATTRIBUTES:
        __annotations__[_name] = FloatProperty(
            name=ATTRIBUTE_LABELS[_name], description=ATTRIBUTE_TOOLTIPS[_name],
            default=0.5, min=0.0, max=1.0, subtype='FACTOR', precision=3,
            options=set(),  # not animatable: every value change runs an inverse solve
            update=_attribute_update(_name))
    del _name


classes = (PerceptualPathPoint, PerceptualMaterialProperties)


def register_pointer():
    """Attach the group to every material; skipped when already attached (idempotent)."""
    if not hasattr(bpy.types.Material, "perceptual"):
        bpy.types.Material.perceptual = PointerProperty(type=PerceptualMaterialProperties)


def unregister_pointer():
    """Detach the group; skipped when not attached (idempotent)."""
    if hasattr(bpy.types.Material, "perceptual"):
        del bpy.types.Material.perceptual
