# SPDX-License-Identifier: GPL-3.0-or-later
"""Per-material editing state, stored in a PropertyGroup on ``bpy.types.Material.perceptual``.

Everything needed to restore an edit lives here, so it is saved in the .blend file and restored by
undo together with the material: which control space (``space_kind`` and ``space_path``, checked
against ``space_fingerprint``), the starting material (``source``), the current per-component Lab
(``lab``, K x 3 floats, *before* the colour controls), one slider per attribute of the space's
vocabulary, hue shift, saturation and lightness, the slider values ``lab`` was solved for (``solved``),
the edit path and the last solve's report. Where each of these is kept, and how a space with other
attributes or fewer components fits in properties defined once, is :mod:`.stored`'s to say: read and
write sliders, Lab and path through it, never through these properties by name.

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
from ..core.perception.vocabulary import PAPER, Vocabulary
from . import guard, live, plot, session
from .stored import LAB_SIZE, MAX_COMPONENTS, stored_names

#: The paper's sliders as it groups them, (panel heading, attribute keys), and their labels under those
#: headings: views of :data:`PAPER` for the Principled panel, whose sliders are always the paper's. The
#: material panel reads the vocabulary of each material's space (:func:`material_vocabulary`).
ATTRIBUTE_GROUPS = PAPER.groups()
SHORT_LABELS = {a.name: a.short_label for a in PAPER if a.short_label}

SPACE_KINDS = (
    ('NONE', "None", "No control space chosen yet"),
    ('BUILTIN', "Built-in", "The built-in space: offline, attributes predicted by a model"),
    ('HUMAN', "Human-rated", "The space of Serrano et al. 2016, built from public human ratings"),
    ('FILE', "File", "A control space loaded from a .npz file"),
)
_AXES = tuple((str(i), f"L{i + 1}", f"Coordinate {i + 1}: lightness L of principal component {i + 1}, / 100")
              for i in range(MAX_COMPONENTS))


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


def material_vocabulary(props) -> Vocabulary:
    """The attributes the material's sliders are for: its space's vocabulary once the space is loaded.

    Before that (a file just opened, its space loading in the background), the paper's vocabulary, or
    for a material that stores sliders of other keys (:mod:`.stored`), a plain one of those keys: the
    sliders can then still be moved (which loads the space), with labels made from their keys.
    """
    loaded = session.cached(session.space_file(props))
    if loaded is not None:
        return loaded.space.vocabulary
    others = stored_names(props)
    return Vocabulary.generic(others) if others else PAPER


#: Enum items per vocabulary. Blender keeps only pointers to the strings an ``items`` callback returns,
#: so they must stay alive here while any UI may show them.
_ITEMS: dict[Vocabulary, tuple] = {}
#: Enum number of the first attribute outside the paper's; the paper's keep their index, which is what
#: files of the add-on from before vocabularies store (the enum had the 14 as its items).
_OTHER_NUMBERS = 1000


def _attribute_items(self, context):
    vocabulary = PAPER if self is None else material_vocabulary(self)  # None: asked of the class, no material
    items = _ITEMS.get(vocabulary)
    if items is None:
        items = _ITEMS[vocabulary] = tuple(
            (a.name, a.label, a.description, 'NONE',
             PAPER.index(a.name) if a.name in PAPER else _OTHER_NUMBERS + i)
            for i, a in enumerate(vocabulary))
    return items


def _status(text: str, props, *_args) -> None:
    """Show a failed ``update`` callback on the material's status line (the :mod:`.guard` hook)."""
    props.status = text


def _attribute_update(name):
    """The ``update`` callback of one slider: hand the change to :mod:`.live` (which debounces it)."""
    @guard.guarded_update(f"the {name} slider", show=_status)
    def update(self, context):
        live.on_attribute_changed(self.id_data, name)
    return update


def _status_of_item(text: str, item, *_args) -> None:
    """:func:`_status` for a callback of a :class:`PerceptualSlider` (whose material holds the status)."""
    item.id_data.perceptual.status = text


@guard.guarded_update("a slider", show=_status_of_item)
def _slider_update(self, context):
    live.on_attribute_changed(self.id_data, self.name)


@guard.guarded_update("the colour controls", show=_status)
def _colour_update(self, context):
    live.on_colour_changed(self.id_data)


@guard.guarded_update("the slice plot settings", show=_status)
def _plot_update(self, context):
    plot.schedule(self.id_data)


class PerceptualPathPoint(PropertyGroup):
    """One point of the edit path: control-space coordinates (L / 100 of each component)."""

    x: FloatVectorProperty(name="Coordinates", size=MAX_COMPONENTS, options=set(),
                           description="Control-space coordinates of this point: L / 100 of each principal "
                                       "component (a space of fewer than five uses the first ones)")


class PerceptualSlider(PropertyGroup):
    """The slider of an attribute outside the paper's vocabulary; ``name`` is its key (see :mod:`.stored`)."""

    value: FloatProperty(
        name="Attribute", description="A perceptual attribute of this material's control space: 0 for none "
                                      "or very little, 1 for a lot (its study defines the scale)",
        default=0.5, min=0.0, max=1.0, subtype='FACTOR', precision=3,
        options=set(),  # not animatable: every value change runs an inverse solve
        update=_slider_update)
    solved: FloatProperty(name="Solved", default=0.5, options=set(),
                          description="Slider value the stored Lab was solved for")
    targeted: BoolProperty(name="Set", default=False, options=set(),
                           description="Set since the edit started: every solve, from the starting material, "
                                       "meets it at its value")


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
    lab: FloatVectorProperty(name="Lab", size=LAB_SIZE, options=set(),
                             description="Per-component CIELab (L, a, b of each principal component; a space of "
                                         "fewer than five uses the first ones) before the colour controls")
    solved: FloatVectorProperty(name="Solved", size=len(PAPER), options=set(),
                                description="Values of the paper's 14 sliders the stored Lab was solved for")
    targeted: BoolVectorProperty(name="Set Sliders", size=len(PAPER), options=set(),
                                 description="The paper's sliders set since the edit started: every solve, from "
                                             "the starting material, meets all of them at their values")
    sliders: CollectionProperty(type=PerceptualSlider, name="Other Sliders",
                                description="Sliders of the space's attributes outside the paper's 14")
    # An angle: Blender shows degrees and stores radians; live.hue_shift_deg gives the core its degrees.
    hue_shift: FloatProperty(
        name="Hue Shift", description="Rotate the hue of every component's colour (an angle, -180° to 180°)",
        subtype='ANGLE', default=0.0, min=math.radians(limits.HUE_SHIFT_DEG[0]),
        max=math.radians(limits.HUE_SHIFT_DEG[1]), precision=1, options=set(),
        update=_colour_update)
    saturation: FloatProperty(
        name="Saturation", description="Scale the saturation of every component (1 keeps it, 0 greys it out)",
        default=1.0, min=limits.SATURATION[0], max=limits.SATURATION[1], precision=3, options=set(),
        update=_colour_update)
    lightness: FloatProperty(
        name="Lightness",
        description="Scale the luminance: lighter or darker, same chromaticity (1 keeps it, 0.5 halves it). "
                    "Moves the attributes too, Bright most often",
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
        items=_attribute_items,  # the space's vocabulary (material_vocabulary)
        default=PAPER.index("glossy"), options=set(), update=_plot_update)
    plot_x: EnumProperty(name="Horizontal Axis", items=_AXES, default="0", options=set(), update=_plot_update,
                         description="Control-space coordinate along the slice plot's horizontal axis")
    plot_y: EnumProperty(name="Vertical Axis", items=_AXES, default="1", options=set(), update=_plot_update,
                         description="Control-space coordinate along the slice plot's vertical axis")
    node_group: PointerProperty(name="Lookup Node Group", type=bpy.types.ShaderNodeTree, options=set(),
                                description="The node group (with its lookup texture) that renders the edited look")
    applied: BoolProperty(name="Applied", default=False, options=set(),
                          description="The material currently renders the edited look")
    status: StringProperty(name="Status", options=set(), description="Last message of the live update")

    # The paper's 14 sliders, one FloatProperty each, named by the attribute keys (plastic, ..., reftint):
    # the storage of those attributes in every space (see .stored), with the vocabulary's labels and tooltips.
    for _attribute in PAPER:
        __annotations__[_attribute.name] = FloatProperty(
            name=_attribute.label, description=_attribute.description,
            default=0.5, min=0.0, max=1.0, subtype='FACTOR', precision=3,
            options=set(),  # not animatable: every value change runs an inverse solve
            update=_attribute_update(_attribute.name))
    del _attribute


classes = (PerceptualPathPoint, PerceptualSlider, PerceptualMaterialProperties)


def register_pointer():
    """Attach the group to every material; skipped when already attached (idempotent)."""
    if not hasattr(bpy.types.Material, "perceptual"):
        bpy.types.Material.perceptual = PointerProperty(type=PerceptualMaterialProperties)


def unregister_pointer():
    """Detach the group; skipped when not attached (idempotent)."""
    if hasattr(bpy.types.Material, "perceptual"):
        del bpy.types.Material.perceptual
