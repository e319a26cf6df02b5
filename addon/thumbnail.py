# SPDX-License-Identifier: GPL-3.0-or-later
"""A Cycles-rendered asset thumbnail: the material on a sphere under an HDRI, in a throwaway scene.

Blender's own ``asset_generate_preview`` renders with the GPU, which background sessions lack, and
uses a generic studio light; this renders the same sphere the add-on's reference renders use, lit by
an equirectangular HDRI (one of Blender's bundled CC0 studio lights by default). Everything it
creates (scene, world, camera, sphere, images) is removed again, so the user's file is unchanged
except for the material's preview (the session's "Render Result" image shows the thumbnail render
afterwards; it is not saved).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import bpy
import numpy as np

from . import render_scene

#: Default HDRI: a bundled studio light (``<bpy>/datafiles/studiolights/world/``).
DEFAULT_HDRI = "forest.exr"


class ThumbnailError(Exception):
    """The thumbnail could not be rendered (e.g. an unreadable HDRI); nothing was changed."""


def default_hdri() -> Path | None:
    """The bundled HDRI used when none is given, or None if this Blender has none."""
    folder = bpy.utils.system_resource('DATAFILES', path=os.path.join("studiolights", "world"))
    path = Path(folder) / DEFAULT_HDRI if folder else None
    return path if path is not None and path.is_file() else None


def load_hdri(path) -> bpy.types.Image:
    """Load an HDRI image, raising :class:`ThumbnailError` when it is missing or unreadable."""
    path = Path(bpy.path.abspath(str(path)))
    if not path.is_file():
        raise ThumbnailError(f"HDRI not found: {path}")
    try:
        image = bpy.data.images.load(str(path), check_existing=True)
    except RuntimeError as exc:
        raise ThumbnailError(f"cannot read the HDRI {path}: {exc}") from None
    if image.size[0] == 0:  # Blender creates an empty image for a file it cannot decode
        if image.users == 0:
            bpy.data.images.remove(image)
        raise ThumbnailError(f"cannot read the HDRI {path}: not an image Blender can open")
    return image


def render(material: bpy.types.Material, hdri_path=None, size: int = 128, samples: int = 16) -> np.ndarray:
    """Render ``material`` on a sphere under ``hdri_path``; RGBA (size, size, 4) float32, bottom row first.

    Raises :class:`ThumbnailError` (before creating anything) when the HDRI cannot be read.
    """
    hdri_path = hdri_path or default_hdri()
    if hdri_path is None:
        raise ThumbnailError("no HDRI given and no bundled studio light found")
    had_image = {im.name for im in bpy.data.images}
    env_image = load_hdri(hdri_path)
    made = []  # (collection, datablock), removed in reverse
    try:
        scene = bpy.data.scenes.new("PM Thumbnail")
        made.append((bpy.data.scenes, scene))
        world = bpy.data.worlds.new("PM Thumbnail World")
        made.append((bpy.data.worlds, world))
        if world.node_tree is None:  # Blender 4.x creates it on request
            world.use_nodes = True
        tree = world.node_tree
        tree.nodes.clear()
        env = tree.nodes.new("ShaderNodeTexEnvironment")
        env.image = env_image
        background = tree.nodes.new("ShaderNodeBackground")
        out = tree.nodes.new("ShaderNodeOutputWorld")
        tree.links.new(env.outputs["Color"], background.inputs["Color"])
        tree.links.new(background.outputs["Background"], out.inputs["Surface"])
        scene.world = world

        camera = bpy.data.cameras.new("PM Thumbnail Camera")
        made.append((bpy.data.cameras, camera))
        camera.type = 'ORTHO'
        camera.ortho_scale = 2.2
        cam_obj = bpy.data.objects.new("PM Thumbnail Camera", camera)
        made.insert(0, (bpy.data.objects, cam_obj))
        cam_obj.location = (0.0, -5.0, 0.0)
        cam_obj.rotation_euler = (math.pi / 2.0, 0.0, 0.0)
        mesh = render_scene.sphere_mesh("PM Thumbnail Sphere")
        made.append((bpy.data.meshes, mesh))
        mesh.materials.append(material)
        sphere = bpy.data.objects.new("PM Thumbnail Sphere", mesh)
        made.insert(0, (bpy.data.objects, sphere))
        scene.collection.objects.link(cam_obj)
        scene.collection.objects.link(sphere)
        scene.camera = cam_obj

        r = scene.render
        r.engine = 'CYCLES'
        r.resolution_x = r.resolution_y = int(size)
        r.resolution_percentage = 100
        r.film_transparent = True
        scene.cycles.device = 'CPU'
        scene.cycles.samples = int(samples)
        scene.cycles.use_denoising = False
        render_scene.set_exr_output(scene, alpha=True)  # transparent film: the alpha is the preview's
        with tempfile.TemporaryDirectory(prefix="pm-thumb-") as tmp:
            r.filepath = os.path.join(tmp, "thumb.exr")
            r.use_file_extension = False
            bpy.ops.render.render(write_still=True, scene=scene.name)
            result = bpy.data.images.load(r.filepath, check_existing=False)
            try:
                pixels = np.empty(result.size[0] * result.size[1] * 4, dtype=np.float32)
                result.pixels.foreach_get(pixels)
            finally:
                bpy.data.images.remove(result)
        # Linear radiance to display values (sRGB-like gamma), as a thumbnail is shown without colour management.
        rgba = pixels.reshape(size, size, 4)
        rgba[..., :3] = np.clip(rgba[..., :3], 0.0, 1.0) ** (1.0 / 2.2)
        return rgba
    finally:
        for collection, block in made:  # objects first (they use the rest), then the scene and data
            collection.remove(block)
        if env_image.name not in had_image and env_image.users == 0:
            bpy.data.images.remove(env_image)


def set_preview(material: bpy.types.Material, rgba: np.ndarray) -> None:
    """Make ``rgba`` (h, w, 4), bottom row first, the material's preview image (used as asset thumbnail)."""
    preview = material.preview_ensure()
    height, width = rgba.shape[:2]
    preview.image_size = (width, height)
    preview.image_pixels_float.foreach_set(np.ascontiguousarray(rgba, dtype=np.float32).ravel())


def comparison_rgba(original: np.ndarray, start: np.ndarray, mask: np.ndarray, gap: int = 2) -> np.ndarray:
    """Side-by-side before / after thumbnail: RGBA (h, 2 w + gap, 4) float32, bottom row first (as previews want).

    ``original`` and ``start`` are linear renders (h, w, 3), top row first (:mod:`core.render.reference`), of the
    material and of its start in the space; ``mask`` (h, w) marks the sphere (transparent elsewhere). Both
    are exposed alike (the brighter's 99th-percentile luminance to 1) and sRGB-encoded, so a difference in
    brightness shows.
    """
    luma = np.array([0.2126, 0.7152, 0.0722])
    mask = np.asarray(mask, dtype=bool)
    level = max(float(np.percentile(np.asarray(img)[mask] @ luma, 99.0)) if mask.any() else 0.0
                for img in (original, start))
    k = 1.0 / level if level > 0 else 1.0
    h, w = mask.shape
    out = np.zeros((h, 2 * w + gap, 4), dtype=np.float32)
    for column, img in ((0, original), (w + gap, start)):
        x = np.clip(np.asarray(img, dtype=np.float64) * k, 0.0, 1.0)
        srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1.0 / 2.4) - 0.055)
        out[:, column:column + w, :3] = srgb
        out[:, column:column + w, 3] = mask
    return np.ascontiguousarray(out[::-1])
