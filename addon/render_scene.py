# SPDX-License-Identifier: GPL-3.0-or-later
"""The Cycles scene that ``core/render/reference.py`` renders in numpy: a sphere (or tilted plane) under an HDRI.

Everything here is chosen so that a Cycles render and :func:`core.render.reference.render` agree pixel for
pixel up to Monte Carlo noise:

- World: Environment Texture (equirectangular, Linear interpolation, default vector = the ray
  direction) -> Background (strength 1) -> World Output; no lights. Cycles' world frame is z-up and
  its equirectangular mapping is the one documented in :mod:`core.render.hdri`.
- Camera: :class:`core.render.reference.Camera` -- at ``(0, -distance, 0)``, rotation ``(pi/2, 0, 0)``, so it
  looks along +y with +z up; horizontal sensor fit; orthographic ``ortho_scale`` or perspective
  ``angle``. Gaussian pixel filter of width 0.01 px: samples go through the pixel centre as in numpy.
- Object: a smooth-shaded UV sphere of radius 1 (256 x 128 segments: its interpolated normals and
  its silhouette are within ~1e-4 of the exact sphere's) or a square plane of side ``plane_size``
  with normal ``(0, -cos t, sin t)``.
- Integrator: Cycles on the CPU, fixed sample count, no adaptive sampling, no denoising, no
  clamping, no glossy filter, 1 bounce (camera -> object -> world is the whole light path for a
  convex object lit by the world alone).
- Colour: view transform "Standard", look "None", exposure 0, gamma 1, film exposure 1; the EXR
  holds the linear scene values (Linear Rec.709), which no view transform touches anyway.
- Film: opaque (``film_transparent = False``): pixels off the object show the world, as numpy's do.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import bpy
import numpy as np

from ..core.render import hdri
from ..core.render.reference import SHAPES, Camera

__all__ = [
    "OBJECT_NAME",
    "assign_material",
    "build_scene",
    "diffuse_material",
    "glossy_material",
    "read_exr_with_blender",
    "render_to_array",
    "scene_object",
    "set_exr_output",
    "sphere_mesh",
]

#: Name of the rendered object (sphere or plane) in the scene built by :func:`build_scene`.
OBJECT_NAME = "PM Object"

#: Segments (around) and rings of the UV sphere.
SPHERE_SEGMENTS = 256
SPHERE_RINGS = 128


def _node_tree(owner):
    """The node tree of a new world or material, emptied (Blender 5.0 always creates one; 4.5 on request)."""
    if owner.node_tree is None:
        owner.use_nodes = True
    tree = owner.node_tree
    tree.nodes.clear()
    return tree


def _world(hdri_path: str | os.PathLike, strength: float = 1.0) -> bpy.types.World:
    world = bpy.data.worlds.new("PM World")
    tree = _node_tree(world)
    env = tree.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(str(hdri_path), check_existing=True)
    # Raw values, no colour-space conversion: Cycles then sees exactly what core.render.hdri.read_exr reads,
    # whatever the scene's working space (the bundled HDRIs are Linear Rec.709, the default one).
    env.image.colorspace_settings.name = "Non-Color"
    env.projection = "EQUIRECTANGULAR"
    env.interpolation = "Linear"
    background = tree.nodes.new("ShaderNodeBackground")
    background.inputs["Strength"].default_value = strength
    output = tree.nodes.new("ShaderNodeOutputWorld")
    tree.links.new(env.outputs["Color"], background.inputs["Color"])
    tree.links.new(background.outputs["Background"], output.inputs["Surface"])
    return world


def _camera_object(camera: Camera) -> bpy.types.Object:
    data = bpy.data.cameras.new("PM Camera")
    data.sensor_fit = "HORIZONTAL"
    if camera.projection == "ORTHO":
        data.type = "ORTHO"
        data.ortho_scale = camera.ortho_scale
    else:
        data.type = "PERSP"
        data.lens_unit = "FOV"
        data.angle = camera.fov  # with a horizontal fit this is the horizontal field of view
    data.clip_start = 0.01
    data.clip_end = 1000.0
    obj = bpy.data.objects.new("PM Camera", data)
    obj.location = tuple(camera.location)
    obj.rotation_mode = "XYZ"
    obj.rotation_euler = (math.pi / 2.0, 0.0, 0.0)  # camera -Z (view) -> +y, camera +Y (up) -> +z
    return obj


def sphere_mesh(name: str = "PM Sphere", segments: int = SPHERE_SEGMENTS, rings: int = SPHERE_RINGS) -> bpy.types.Mesh:
    """A new smooth-shaded UV sphere mesh ``name`` of radius 1 at the origin, faces wound outwards.

    The add-on's one sphere: the reference scenes' and the asset thumbnails'. Built with numpy and
    ``from_pydata`` (``bmesh.ops.create_uvsphere`` takes seconds at this size; this, about 0.1 s).
    Its vertex normals equal its vertex positions (to 1e-4), so Cycles' interpolated normal at a hit
    is the radial direction of the hit point, and the facets lie within 1e-4 of the exact sphere.
    """
    theta = np.arange(1, rings) * (np.pi / rings)
    phi = np.arange(segments) * (2.0 * np.pi / segments)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), st * np.sin(phi), np.repeat(ct, segments, axis=1)], axis=-1)
    verts = np.concatenate([[[0.0, 0.0, 1.0]], ring.reshape(-1, 3), [[0.0, 0.0, -1.0]]])
    idx = 1 + np.arange((rings - 1) * segments).reshape(rings - 1, segments)
    nxt = np.roll(idx, -1, axis=1)  # the next vertex round each ring
    south = len(verts) - 1
    # Each face runs north-to-south then eastwards, which winds it counter-clockwise seen from outside.
    faces = np.stack([np.zeros(segments, int), idx[0], nxt[0]], -1).tolist()
    faces += np.stack([idx[:-1], idx[1:], nxt[1:], nxt[:-1]], -1).reshape(-1, 4).tolist()
    faces += np.stack([idx[-1], np.full(segments, south), nxt[-1]], -1).tolist()
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces)
    mesh.shade_smooth()
    mesh.update()
    return mesh


def _plane_mesh(tilt: float, size: float) -> bpy.types.Mesh:
    # The same axes as core.render.reference._plane_axes: normal (0, -cos t, sin t), in-plane x and (0, sin t, cos t).
    c, s, h = math.cos(tilt), math.sin(tilt), 0.5 * size
    ax, ay = np.array([1.0, 0.0, 0.0]), np.array([0.0, s, c])
    corners = [tuple(h * (i * ax + j * ay)) for i, j in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    mesh = bpy.data.meshes.new("PM Plane")
    # Counter-clockwise seen from the camera side, so the face normal is ax x ay = (0, -cos t, sin t).
    mesh.from_pydata(corners, [], [(0, 1, 2, 3)])
    mesh.update()
    return mesh


def build_scene(
    hdri_path: str | os.PathLike,
    resolution: int | tuple[int, int] = 96,
    samples: int = 32,
    shape: str = "sphere",
    *,
    camera: Camera | None = None,
    seed: int = 0,
    plane_tilt: float = 0.0,
    plane_size: float = 2.0,
    threads: int = 0,
    film_transparent: bool = False,
) -> bpy.types.Scene:
    """Reset Blender to an empty factory state and build the reference scene; return the scene.

    ``hdri_path``: equirectangular EXR for the world. ``resolution``: ``width`` or ``(width, height)``
    in pixels, used when ``camera`` (a :class:`core.render.reference.Camera`) is None; a camera brings its own.
    ``samples`` per pixel, noise ``seed``; ``shape`` is ``"sphere"`` or ``"plane"`` (with
    ``plane_tilt`` radians and side ``plane_size``). ``threads``: CPU threads, 0 for all.
    The object (named :data:`OBJECT_NAME`) has no material yet: see :func:`assign_material`.
    """
    if shape not in SHAPES:
        raise ValueError(f"shape must be one of {SHAPES}, got {shape!r}")
    if camera is None:
        width, height = (resolution, resolution) if isinstance(resolution, int) else resolution
        camera = Camera(width=width, height=height)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene

    scene.world = _world(hdri_path)
    cam = _camera_object(camera)
    scene.collection.objects.link(cam)
    scene.camera = cam
    mesh = sphere_mesh() if shape == "sphere" else _plane_mesh(plane_tilt, plane_size)
    scene.collection.objects.link(bpy.data.objects.new(OBJECT_NAME, mesh))

    render = scene.render
    render.engine = "CYCLES"
    render.resolution_x, render.resolution_y = camera.width, camera.height
    render.resolution_percentage = 100
    render.pixel_aspect_x = render.pixel_aspect_y = 1.0
    render.film_transparent = film_transparent
    # Keep the synced scene between renders: swapping materials or seeds then re-renders in a fraction
    # of the time (measured bit-identical to a fresh sync in Blender 5.0.1).
    render.use_persistent_data = True
    if threads:
        render.threads_mode = "FIXED"
        render.threads = int(threads)

    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = int(samples)
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    cycles.seed = int(seed)
    cycles.use_animated_seed = False
    # A Gaussian of Cycles' minimum width, 0.01 px, puts (nearly) every sample at the pixel centre,
    # where numpy samples. (A BOX filter ignores the width and jitters over the whole pixel.)
    cycles.pixel_filter_type = "GAUSSIAN"
    cycles.filter_width = 0.01
    # One scattering event is the whole light path: camera -> object -> world.
    cycles.max_bounces = 1
    cycles.diffuse_bounces = cycles.glossy_bounces = 1
    cycles.transmission_bounces = cycles.volume_bounces = cycles.transparent_max_bounces = 0
    cycles.sample_clamp_direct = cycles.sample_clamp_indirect = 0.0  # no clamping: unbiased
    cycles.blur_glossy = 0.0
    cycles.film_exposure = 1.0

    view = scene.view_settings
    view.view_transform = "Standard"
    view.look = "None"
    view.exposure = 0.0
    view.gamma = 1.0
    return scene


def scene_object(scene: bpy.types.Scene | None = None) -> bpy.types.Object:
    """The sphere or plane of a scene built by :func:`build_scene`."""
    scene = bpy.context.scene if scene is None else scene
    return scene.objects[OBJECT_NAME]


def assign_material(obj: bpy.types.Object, material: bpy.types.Material) -> None:
    """Make ``material`` the only material of ``obj``'s mesh (every face uses slot 0)."""
    obj.data.materials.clear()
    obj.data.materials.append(material)


def _bsdf_material(name: str, node_type: str) -> tuple[bpy.types.Material, bpy.types.Node]:
    mat = bpy.data.materials.new(name)
    tree = _node_tree(mat)
    bsdf = tree.nodes.new(node_type)
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(bsdf.outputs["BSDF"], output.inputs["Surface"])
    return mat, bsdf


def _rgba(color) -> tuple[float, float, float, float]:
    c = np.broadcast_to(np.asarray(color, dtype=np.float64), (3,))
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def glossy_material(roughness: float, color=(1.0, 1.0, 1.0), distribution: str = "GGX") -> bpy.types.Material:
    """A Glossy BSDF material: Cycles' microfacet reflection with ``alpha = roughness**2``.

    ``distribution`` "GGX" is single-scattering GGX with height-correlated Smith masking and the
    colour as a constant (angle-independent) reflectance -- exactly
    ``core.brdf.analytic.Microfacet("ggx", roughness**2, Constant(color))``. Blender 5.0's default is
    "MULTI_GGX" (energy-compensated), which adds the multiple-scattering energy lost at high roughness.
    Roughness 0 is a perfect mirror (:func:`core.render.reference.render_mirror`).
    """
    mat, bsdf = _bsdf_material(f"PM Glossy {distribution} {roughness:g}", "ShaderNodeBsdfGlossy")
    bsdf.distribution = distribution
    bsdf.inputs["Color"].default_value = _rgba(color)
    bsdf.inputs["Roughness"].default_value = float(roughness)
    bsdf.inputs["Anisotropy"].default_value = 0.0
    return mat


def diffuse_material(color=(0.8, 0.8, 0.8)) -> bpy.types.Material:
    """A Diffuse BSDF material with roughness 0: Lambertian ``color / pi`` (``core.brdf.analytic.Lambertian``)."""
    mat, bsdf = _bsdf_material("PM Diffuse", "ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = _rgba(color)
    bsdf.inputs["Roughness"].default_value = 0.0  # > 0 would be Oren-Nayar
    return mat


def read_exr_with_blender(path: str | os.PathLike) -> np.ndarray:
    """Read an RGB(A) EXR through Blender's own image loader: float32 ``(H, W, 3)``, top row first.

    The fallback of :func:`render_to_array` where the OpenEXR package is not installed (Blender does
    not bundle it). Tagged Non-Color so the values come back exactly as stored.
    """
    image = bpy.data.images.load(str(path), check_existing=False)
    try:
        image.colorspace_settings.name = "Non-Color"
        width, height = image.size
        pixels = np.empty(width * height * image.channels, dtype=np.float32)
        image.pixels.foreach_get(pixels)
    finally:
        bpy.data.images.remove(image)
    # Blender's pixel rows run bottom to top.
    return np.ascontiguousarray(pixels.reshape(height, width, -1)[::-1, :, :3])


def set_exr_output(scene: bpy.types.Scene, alpha: bool = False) -> None:
    """Make ``scene`` render to 32-bit float OpenEXR, ZIP compression (lossless), RGB or with ``alpha`` RGBA.

    The one place that says how the add-on's renders are written (linear, as rendered: the view
    transform never touches EXR data), so every reader gets full-float pixels.
    """
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):  # Blender 5.0 groups file formats by media type
        settings.media_type = "IMAGE"
    settings.file_format = "OPEN_EXR"
    settings.color_depth = "32"
    settings.color_mode = "RGBA" if alpha else "RGB"
    settings.exr_codec = "ZIP"


def render_to_array(scene: bpy.types.Scene | None = None) -> np.ndarray:
    """Render ``scene`` with Cycles and return its linear RGB as float32 ``(H, W, 3)``, top row first.

    The render is written to a 32-bit float EXR in a temporary folder and read back with
    :func:`core.render.hdri.read_exr` (or :func:`read_exr_with_blender` without OpenEXR): in background
    mode the Render Result has no readable pixels.
    """
    scene = bpy.context.scene if scene is None else scene
    set_exr_output(scene)
    previous = scene.render.filepath
    with tempfile.TemporaryDirectory(prefix="pm-render-") as tmp:
        path = Path(tmp) / "render.exr"
        scene.render.filepath = str(path)
        scene.render.use_file_extension = False
        try:
            bpy.ops.render.render(write_still=True, scene=scene.name)
        finally:
            scene.render.filepath = previous
        try:
            return hdri.read_exr(path)
        except ImportError:
            return read_exr_with_blender(path)
