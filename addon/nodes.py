# SPDX-License-Identifier: GPL-3.0-or-later
"""The "PM Lookup BRDF" shader node group: a baked BRDF (core.bake.lobes.Bake) as Blender closures.

The group computes ``cos(theta_o) = dot(Incoming, Normal)`` from the Geometry node (Cycles and EEVEE
both provide them), samples the lookup texture once per closure at ``u = (j + 0.5) / (1 + n)``,
``v = cos(theta_o)`` (see core/bake/lut.py: the bin centres are the texel centres, so no half-texel offset
is needed; "Extend" clamps grazing and back-facing views to the first and last rows), and sums

    Diffuse BSDF (roughness 0, colour = texel 0) + sum_j Glossy BSDF (GGX, roughness r_j, colour = texel j)

into its single Shader output. The texture is an Image datablock with a float buffer, colour space
Non-Color, packed into the .blend (Blender packs float images losslessly as 32-bit OpenEXR).

The group and its image are rebuilt in place (same datablocks, so materials keep using them):
:func:`ensure_lut_node_group` only rewrites pixels when the lobe set is unchanged, and
:func:`update_lut_image` is the fast path for live sliders (a foreach_set of a few hundred floats).

Blender 5.0 notes: Glossy BSDF defaults to "Multiscatter GGX", which adds energy the bake did not fit,
so the distribution is set to "GGX" explicitly; ``Material.use_nodes`` is deprecated (every material
has a node tree), so it is only touched when a material has no node tree (older files, Blender 4.x).
"""

from __future__ import annotations

import json

import bpy
import numpy as np

# Relative import: Blender loads the repository root as a package, so the core is a sibling.
from ..core.bake.lut import lut_rgba

GROUP_NAME = "PM Lookup BRDF"
#: Name of the group node that :func:`assign_to_material` adds to a material.
NODE_NAME = "PM Lookup BRDF"
#: Custom property of the group: JSON with the lobe set the nodes were built for.
GROUP_PROPERTY = "perceptual_materials_lut"
#: Custom property of a material: JSON describing the Surface link before :func:`assign_to_material`.
PREVIOUS_LINK_PROPERTY = "perceptual_materials_previous_surface"

_OUTPUT = "BSDF"


def _layout(bake) -> dict:
    return {"roughness": [float(r) for r in bake.roughness], "n_theta_o": int(len(bake.cos_theta_o))}


def lut_image(group: bpy.types.ShaderNodeTree):
    """The lookup-texture Image used by a group built by :func:`ensure_lut_node_group`, or None."""
    node = group.nodes.get("LUT 0")
    return node.image if node is not None and node.bl_idname == "ShaderNodeTexImage" else None


def _new_image(name: str, bake) -> bpy.types.Image:
    m, k = bake.weights.shape[:2]
    # is_data gives the Non-Color colour space: the texels are weights, not colours to be converted.
    image = bpy.data.images.new(name, width=k, height=m, alpha=True, float_buffer=True, is_data=True)
    image.alpha_mode = "CHANNEL_PACKED"  # never premultiply: alpha is 1 and carries no meaning
    return image


def update_lut_image(image: bpy.types.Image, bake) -> None:
    """Write ``bake``'s weights into ``image`` (resizing it if the layout changed) and re-pack it.

    The fast path for live editing: no node is touched. The pixels are RGBA float, bottom row first
    (:func:`core.bake.lut.lut_rgba`). Re-packing keeps the .blend in step with what is displayed; Blender
    packs a float image as a 32-bit OpenEXR (lossless), which takes well under a millisecond here.
    """
    pixels = lut_rgba(bake)
    m, k = pixels.shape[:2]
    if tuple(image.size) != (k, m):
        image.scale(k, m)
    image.pixels.foreach_set(pixels.ravel())
    image.update()
    # pack() encodes the current (dirty) buffer. Called on an image whose buffer is unchanged since
    # the last pack, Blender 5.0 drops the packed file instead, hence the check afterwards.
    image.pack()
    if image.packed_file is None:
        image.pack()


def _build(group: bpy.types.ShaderNodeTree, bake, image: bpy.types.Image) -> None:
    """(Re)create every node and link of ``group`` for ``bake``'s lobe set, sampling ``image``."""
    group.nodes.clear()
    group.interface.clear()
    group.interface.new_socket(name=_OUTPUT, in_out="OUTPUT", socket_type="NodeSocketShader")
    nodes, links = group.nodes, group.links
    n = len(bake.roughness)
    width = n + 1

    geometry = nodes.new("ShaderNodeNewGeometry")
    geometry.location = (-900, 0)
    cos_view = nodes.new("ShaderNodeVectorMath")
    cos_view.name = cos_view.label = "cos(theta_o)"
    cos_view.operation = "DOT_PRODUCT"
    cos_view.location = (-700, 0)
    links.new(geometry.outputs["Incoming"], cos_view.inputs[0])
    links.new(geometry.outputs["Normal"], cos_view.inputs[1])

    output = nodes.new("NodeGroupOutput")
    output.location = (600, 0)
    total = None
    for j in range(width):  # one texture sample and one closure per column of the texture
        y = -220 * j
        uv = nodes.new("ShaderNodeCombineXYZ")
        uv.name = uv.label = f"UV {j}"
        uv.location = (-500, y)
        uv.inputs["X"].default_value = (j + 0.5) / width  # centre of column j: no bleeding from neighbours
        links.new(cos_view.outputs["Value"], uv.inputs["Y"])
        texture = nodes.new("ShaderNodeTexImage")
        texture.name = texture.label = f"LUT {j}"
        texture.image = image
        texture.interpolation = "Linear"
        texture.extension = "EXTEND"
        texture.location = (-320, y)
        links.new(uv.outputs["Vector"], texture.inputs["Vector"])
        if j == 0:
            bsdf = nodes.new("ShaderNodeBsdfDiffuse")
            bsdf.name = bsdf.label = "Diffuse"
            bsdf.inputs["Roughness"].default_value = 0.0  # Lambertian, as fitted (not Oren-Nayar)
        else:
            bsdf = nodes.new("ShaderNodeBsdfGlossy")
            bsdf.name = bsdf.label = f"GGX {j} (r={bake.roughness[j - 1]:.3f})"
            bsdf.distribution = "GGX"  # single scatter, as fitted; 5.0's default is MULTI_GGX
            bsdf.inputs["Roughness"].default_value = float(bake.roughness[j - 1])
        bsdf.location = (-20, y)
        links.new(texture.outputs["Color"], bsdf.inputs["Color"])
        if total is None:
            total = bsdf.outputs["BSDF"]
        else:
            add = nodes.new("ShaderNodeAddShader")
            add.location = (250, y)
            links.new(total, add.inputs[0])
            links.new(bsdf.outputs["BSDF"], add.inputs[1])
            total = add.outputs["Shader"]
    links.new(total, output.inputs[_OUTPUT])
    group[GROUP_PROPERTY] = json.dumps(_layout(bake))


def ensure_lut_node_group(bake, name: str = GROUP_NAME) -> bpy.types.ShaderNodeTree:
    """The shader node group ``name`` rendering ``bake``, created or updated in place.

    If the group exists and was built for the same roughness list and number of bins, only its
    image's pixels are rewritten (:func:`update_lut_image`). Otherwise its nodes are rebuilt inside
    the same datablock, so materials that use it follow. The image is named ``"<name> LUT"``. The group
    gets a fake user so that it survives saving while no material uses it.
    """
    group = bpy.data.node_groups.get(name)
    if group is not None and group.bl_idname != "ShaderNodeTree":
        raise TypeError(f"node group {name!r} exists but is a {group.bl_idname}, not a shader node group")
    if group is None:
        group = bpy.data.node_groups.new(name, "ShaderNodeTree")
        group.use_fake_user = True
    image = lut_image(group) or bpy.data.images.get(f"{name} LUT")
    if image is None or not image.is_float:
        image = _new_image(f"{name} LUT", bake)
    update_lut_image(image, bake)
    built_for = group.get(GROUP_PROPERTY)
    if built_for != json.dumps(_layout(bake)) or lut_image(group) != image:
        _build(group, bake, image)
    return group


def _surface_input(material: bpy.types.Material):
    tree = material.node_tree
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]
    active = [n for n in outputs if n.is_active_output]
    output = (active or outputs or [None])[0]
    if output is None:
        output = tree.nodes.new("ShaderNodeOutputMaterial")
        output.location = (300, 0)
    return output, output.inputs["Surface"]


def assign_to_material(material: bpy.types.Material, group: bpy.types.ShaderNodeTree) -> bpy.types.Node:
    """Render ``material`` with ``group``: a Group node wired to its active Material Output's Surface.

    The user's nodes are kept (only the Surface link changes); the link it replaces is remembered in
    the material's custom property :data:`PREVIOUS_LINK_PROPERTY` so :func:`revert_material` can restore
    it. Assigning again reuses the Group node and keeps the first remembered link. Returns the node.
    """
    # What this adds to the material, so that revert_material takes it away again: the node tree of a
    # Blender 4.x material without nodes (5.0 always has one), and a Material Output where none was.
    enabled_nodes = material.node_tree is None
    if enabled_nodes:
        material.use_nodes = True
    tree = material.node_tree
    had_output = any(n.bl_idname == "ShaderNodeOutputMaterial" for n in tree.nodes)
    output, surface = _surface_input(material)
    node = tree.nodes.get(NODE_NAME)
    if node is None or node.bl_idname != "ShaderNodeGroup":
        if PREVIOUS_LINK_PROPERTY not in material:
            previous = None
            if surface.is_linked:
                link = surface.links[0]
                previous = {"node": link.from_node.name, "socket": link.from_socket.identifier}
            material[PREVIOUS_LINK_PROPERTY] = json.dumps({"output": output.name, "link": previous,
                                                           "added_output": not had_output,
                                                           "enabled_nodes": enabled_nodes})
        node = tree.nodes.new("ShaderNodeGroup")
        node.name = NODE_NAME
        node.label = group.name
        node.location = (output.location.x - 250, output.location.y - 250)  # beside, not over, the user's
        node.width = 220
    node.node_tree = group
    tree.links.new(node.outputs[_OUTPUT], surface)
    return node


def previous_surface_node(material: bpy.types.Material) -> str | None:
    """The name of the node whose output fed the Surface before the lookup group took its place (None when
    nothing did, or the material was not assigned one): what :func:`revert_material` links again."""
    raw = material.get(PREVIOUS_LINK_PROPERTY)
    link = json.loads(raw).get("link") if raw is not None else None
    return link.get("node") if isinstance(link, dict) else None


def revert_material(material: bpy.types.Material) -> bool:
    """Undo :func:`assign_to_material`: remove the Group node and restore the remembered Surface link (and
    take away the Material Output or the node tree it added, when nothing of the artist's was there).

    Returns False (and changes nothing) when the material was not assigned a lookup group.
    """
    raw = material.get(PREVIOUS_LINK_PROPERTY)
    if raw is None or material.node_tree is None:
        return False
    record = json.loads(raw)
    tree = material.node_tree
    node = tree.nodes.get(NODE_NAME)
    if node is not None:
        tree.nodes.remove(node)
    output = tree.nodes.get(record.get("output") or "")
    if output is None or output.bl_idname != "ShaderNodeOutputMaterial":
        output, _ = _surface_input(material)
    previous = record.get("link")
    if previous:
        source = tree.nodes.get(previous["node"])
        socket = None if source is None else next(
            (s for s in source.outputs if s.identifier == previous["socket"]), None
        )
        if socket is not None:
            tree.links.new(socket, output.inputs["Surface"])
    if record.get("added_output") and not any(s.is_linked for s in output.inputs):
        tree.nodes.remove(output)  # added for the edit, and nothing of the artist's feeds it
    if record.get("enabled_nodes"):
        material.use_nodes = False
    del material[PREVIOUS_LINK_PROPERTY]
    return True


def lut_pixels(image: bpy.types.Image) -> np.ndarray:
    """The image's pixels as (height, width, 4) float32, bottom row first (for checks and tests)."""
    width, height = image.size
    out = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(out)
    return out.reshape(height, width, 4)
