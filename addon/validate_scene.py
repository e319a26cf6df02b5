# SPDX-License-Identifier: GPL-3.0-or-later
"""Cycles renders for ``python -m core validate``: the baked node group and the Principled baseline.

The core (``core/render/validate/``, no bpy) writes a job list (JSON, kind
``perceptual-materials-validation-jobs``) and runs ``tools/validate_blender.py`` on it, which calls
:func:`render_jobs` here. Each job names an HDRI, a material -- a lookup texture written by
``core.bake.lut.write_lut`` (``"lut"``) or Principled parameters from ``core.bake.lobes.fit_principled``
(``"params"``) -- a seed, an output EXR path and, optionally, its own ``samples`` per pixel (else the
list's ``samples``). The scene is :func:`.render_scene.build_scene`'s (sphere under the HDRI, the same
camera as the numpy reference, Cycles CPU, 1 bounce, Gaussian 0.01 px filter, view "Standard", opaque
film), built once per HDRI; materials are swapped on the persistent scene.

Principled BSDF (Blender 5.0 sockets): ``Base Color``, ``Metallic``, ``Roughness`` and ``Specular IOR
Level`` from the fit; everything the fitted model (``core.bake.lobes.principled_brdf``) lacks is switched off:
distribution "GGX" (single scatter; 5.0's default "Multiscatter GGX" adds energy at high roughness),
``Subsurface Weight``, ``Coat Weight``, ``Sheen Weight``, ``Transmission Weight``, ``Emission Strength``,
``Thin Film Thickness``, ``Anisotropic`` and ``Diffuse Roughness`` (Oren-Nayar) 0, ``IOR`` 1.5 (the
level's 0.5 = F0 0.04), ``Specular Tint`` white, ``Alpha`` 1.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import bpy

from ..core.bake.lut import read_lut
from ..core.render.reference import Camera
from . import nodes
from . import render_scene as rs

__all__ = ["JOBS_KIND", "bake_material", "principled_material", "render_exr", "render_jobs"]

JOBS_KIND = "perceptual-materials-validation-jobs"
JOBS_VERSION = 1

#: Principled inputs held at these values (those the fitted model has no counterpart for).
PRINCIPLED_OFF = {
    "IOR": 1.5,
    "Alpha": 1.0,
    "Diffuse Roughness": 0.0,
    "Subsurface Weight": 0.0,
    "Specular Tint": (1.0, 1.0, 1.0, 1.0),
    "Anisotropic": 0.0,
    "Transmission Weight": 0.0,
    "Coat Weight": 0.0,
    "Sheen Weight": 0.0,
    "Emission Strength": 0.0,
    "Thin Film Thickness": 0.0,
}


def principled_material(params: dict, name: str = "PM Principled") -> bpy.types.Material:
    """A material whose surface is one Principled BSDF with ``params`` (``core.bake.lobes.fit_principled``'s dict).

    ``base_color`` (linear RGB in [0, 1]), ``metallic``, ``roughness`` (alpha = roughness^2) and
    ``specular_ior_level`` go to the sockets of the same names; distribution "GGX"; subsurface, coat,
    sheen, transmission, emission, thin film and anisotropy off (:data:`PRINCIPLED_OFF`).
    """
    material = bpy.data.materials.new(name)
    if material.node_tree is None:  # Blender 4.x: no node tree until asked for
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    bsdf = tree.nodes.new("ShaderNodeBsdfPrincipled")
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    output.location = (300, 0)
    tree.links.new(bsdf.outputs["BSDF"], output.inputs["Surface"])
    bsdf.distribution = "GGX"
    for socket, value in PRINCIPLED_OFF.items():
        bsdf.inputs[socket].default_value = value
    base = [float(c) for c in params["base_color"]]
    bsdf.inputs["Base Color"].default_value = (base[0], base[1], base[2], 1.0)
    bsdf.inputs["Metallic"].default_value = float(params["metallic"])
    bsdf.inputs["Roughness"].default_value = float(params["roughness"])
    bsdf.inputs["Specular IOR Level"].default_value = float(params["specular_ior_level"])
    return material


def bake_material(lut_path: str | os.PathLike, name: str) -> bpy.types.Material:
    """A material rendering the lookup texture at ``lut_path`` with its own node group ``"PM Lookup <name>"``."""
    bake = read_lut(lut_path)
    group = nodes.ensure_lut_node_group(bake, name=f"PM Lookup {name}")
    material = bpy.data.materials.new(f"PM Baked {name}")
    nodes.assign_to_material(material, group)
    return material


def render_exr(scene: bpy.types.Scene, path: str | os.PathLike) -> None:
    """Render ``scene`` with Cycles to a 32-bit float RGB OpenEXR (ZIP) at ``path`` (linear, as rendered)."""
    rs.set_exr_output(scene)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".part.exr")  # so a killed render never leaves a truncated file
    scene.render.filepath = str(tmp)
    scene.render.use_file_extension = False
    bpy.ops.render.render(write_still=True, scene=scene.name)
    os.replace(tmp, path)


def render_jobs(manifest: dict, progress=None) -> dict:
    """Render every job of a validation job list (see the module docstring); return timings.

    ``manifest``: ``kind``/``format_version`` (checked), ``camera`` (``core.render.reference.Camera`` fields),
    ``hdris`` {name: EXR path}, ``samples``, ``threads`` and ``jobs`` [{``id``, ``hdri``, ``material``,
    ``kind`` ("bake" or "principled"), ``lut`` or ``params``, ``seed``, ``out``, optional ``samples``}].
    ``progress(message)`` is called after each render. Returns ``{"timings": {...}, "n_renders": int,
    "blender": version}``.
    """
    if not isinstance(manifest, dict):
        raise ValueError(f"not a {JOBS_KIND} job list: a JSON {type(manifest).__name__}, not an object")
    if manifest.get("kind") != JOBS_KIND or manifest.get("format_version") != JOBS_VERSION:
        raise ValueError(f"not a {JOBS_KIND} v{JOBS_VERSION} job list: {manifest.get('kind')!r} "
                         f"v{manifest.get('format_version')!r}")
    jobs = manifest.get("jobs")
    if not (isinstance(manifest.get("camera"), dict) and isinstance(manifest.get("hdris"), dict)
            and isinstance(jobs, list) and all(isinstance(j, dict) for j in jobs)):
        raise ValueError("the job list lacks a camera object, an hdris object or a jobs list of objects")
    missing = sorted({k for j in jobs for k in ("id", "hdri", "material", "kind", "seed", "out") if k not in j})
    if missing:
        raise ValueError(f"jobs without the field(s) {', '.join(missing)}")
    camera = Camera(**manifest["camera"])
    timings = {"bake": [], "principled": [], "scene": []}
    jobs = manifest["jobs"]
    done = 0
    for hdri_name, hdri_path in manifest["hdris"].items():
        mine = [j for j in jobs if j["hdri"] == hdri_name]
        if not mine:
            continue
        start = time.perf_counter()
        scene = rs.build_scene(hdri_path, samples=int(manifest["samples"]), camera=camera,
                               threads=int(manifest.get("threads", 0)))
        obj = rs.scene_object(scene)
        timings["scene"].append(time.perf_counter() - start)
        materials = {}  # one material per (kind, material) in this scene (build_scene reset the file)
        for job in mine:
            key = (job["kind"], job["material"])
            if key not in materials:
                if job["kind"] == "bake":
                    materials[key] = bake_material(job["lut"], job["material"])
                elif job["kind"] == "principled":
                    materials[key] = principled_material(job["params"], f"PM Principled {job['material']}")
                else:
                    raise ValueError(f"job {job['id']}: unknown kind {job['kind']!r}")
            rs.assign_material(obj, materials[key])
            scene.cycles.seed = int(job["seed"])
            scene.cycles.samples = int(job.get("samples", manifest["samples"]))
            start = time.perf_counter()
            render_exr(scene, job["out"])
            seconds = time.perf_counter() - start
            timings[job["kind"]].append(seconds)
            done += 1
            if progress:
                progress(f"[{done}/{len(jobs)}] {job['id']}: {seconds:.1f} s")
    summary = {k: {"n": len(v), "total": round(sum(v), 2), "mean": round(sum(v) / len(v), 3) if v else None}
               for k, v in timings.items()}
    return {"timings": summary, "n_renders": done, "blender": bpy.app.version_string}
