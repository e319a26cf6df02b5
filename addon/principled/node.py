# SPDX-License-Identifier: GPL-3.0-or-later
"""The Principled BSDF node the sliders drive: finding it (or adding one), reading and writing its inputs."""

from __future__ import annotations

#: Sockets of the Principled BSDF read on enable (Blender 4+ / 5.0 names) and the params they give.
SPECULAR_SOCKETS = ("Specular IOR Level", "Specular")  # Blender 4+, then Blender 3
_PRINCIPLED = "ShaderNodeBsdfPrincipled"


def find_principled(material):
    """The Principled BSDF feeding the active output's Surface, else the first one, else None."""
    tree = material.node_tree
    if tree is None:
        return None
    nodes = list(tree.nodes)
    outputs = [n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial"]
    outputs.sort(key=lambda n: not n.is_active_output)
    for out in outputs:
        surface = out.inputs["Surface"]
        if surface.is_linked and surface.links[0].from_node.bl_idname == _PRINCIPLED:
            return surface.links[0].from_node
    return next((n for n in nodes if n.bl_idname == _PRINCIPLED), None)


def ensure_principled(material):
    """``(node, added)``: the Principled node, added and wired to an unlinked output when missing.

    Raises ``ValueError`` when the output's Surface is driven by some other shader (never replaced).
    """
    node = find_principled(material)
    if node is not None:
        return node, False
    if material.node_tree is None:
        material.use_nodes = True  # Blender < 5: a material may have no node tree yet
    tree = material.node_tree
    out = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.is_active_output),
               None) or next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"), None)
    if out is not None and out.inputs["Surface"].is_linked:
        shader = out.inputs["Surface"].links[0].from_node
        raise ValueError(f"'{material.name}' renders with '{shader.name}', not a Principled BSDF: "
                         "connect a Principled BSDF to the Material Output first")
    if out is None:
        out = tree.nodes.new("ShaderNodeOutputMaterial")
    node = tree.nodes.new(_PRINCIPLED)
    node.location = (out.location[0] - 300.0, out.location[1])
    tree.links.new(node.outputs["BSDF"], out.inputs["Surface"])
    return node, True


def _socket(node, *names):
    return next((node.inputs[n] for n in names if n in node.inputs), None)


def read_params(node) -> dict:
    """Principled parameters of ``node``'s unlinked input values (linked inputs: their default value)."""
    colour = node.inputs["Base Color"].default_value
    spec = _socket(node, *SPECULAR_SOCKETS)
    return {"base_color": [float(colour[0]), float(colour[1]), float(colour[2])],
            "metallic": float(node.inputs["Metallic"].default_value),
            "roughness": float(node.inputs["Roughness"].default_value),
            "specular": float(spec.default_value) if spec is not None else 0.5}


def write_node(node, space, params) -> None:
    """Write :meth:`PrincipledSpace.node_inputs` of ``params`` into ``node``'s sockets."""
    for name, value in space.node_inputs(params).items():
        socket = _socket(node, name, *(SPECULAR_SOCKETS if name == SPECULAR_SOCKETS[0] else ()))
        if socket is not None:
            socket.default_value = value


def driven(material, props):
    """The node ``props`` names (when it is still a Principled BSDF), else :func:`find_principled`."""
    tree = material.node_tree
    node = tree.nodes.get(props.node_name) if tree is not None and props.node_name else None
    return node if node is not None and node.bl_idname == _PRINCIPLED else find_principled(material)
