# SPDX-License-Identifier: GPL-3.0-or-later
"""Fig. 1 of Serrano et al. 2016 inside Blender: a fabric made increasingly metallic, baked and rendered.

:func:`run` is what ``tools/demo_blender.py`` (the project's headless main job) calls once the
extension is installed. It

1. opens a control space (:func:`open_space`): the human-rated one when the public upstream data is
   available, else the embedded default, whose attributes are *predicted* (built once, cached);
2. moves one attribute of a library material (``metallic`` of ``red-fabric``; ``red-fabric2`` on the
   human-rated space) from its start value to a target in equal slider steps on one
   :class:`core.edit.state.EditState`, as the add-on moves a dragged slider: each step an inverse
   solve from the start material (:func:`plan_edits`);
3. bakes every step's BRDF into the "PM Lookup BRDF" node group (:mod:`.nodes`) and renders it with
   Cycles on a sphere under a bundled HDRI (:mod:`.render_scene`);
4. writes a contact sheet, the path in the L1-L2 slice over the attribute's heat map, the renders
   and a versioned JSON report into the output folder.

Everything but step 3 is plain numpy/matplotlib; only :func:`render_steps` touches ``bpy``.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np

# Imported here, not inside functions: render_scene.build_scene resets Blender to factory settings,
# which disables add-ons, so every module the demo needs is loaded before it runs.
from ..core import __version__ as core_version
from ..core.upstream import store as core_data
from ..core.render import hdri as core_hdri
from ..core.artifact import ArtifactError, write_text_atomic
from ..core.errors import UsageError
from ..core.figures import figure, save_png
from ..core.bake.lobes import CoefficientBaker
from ..core.space.control import ControlSpace, coordinates
from ..core.edit.state import EditState
from ..core.render.imagediff import exposure_scale, linear_to_srgb
from ..core.space.build import build_human_space, code_digest, load_or_build_default
from . import nodes, render_scene

KIND = "perceptual-materials/fig1-demo"
FORMAT_VERSION = 1
#: The paper's Fig. 1 edits MERL's red-fabric2; the built-in library's counterpart is red-fabric.
MATERIALS = {"human": "red-fabric2", "predicted": "red-fabric"}
DEFAULT_HDRI = "courtyard.exr"  # no sun: moderate dynamic range, so 32 samples are already clean
FILES = ("report.json", "contact_sheet.png", "path.png")

Log = Callable[[str], None]


def _log(message: str) -> None:
    print(f"[demo] {message}", flush=True)


# --------------------------------------------------------------------------------------------------
# The control space


def _human_cache_path(cache_dir: Path) -> Path:
    """Cache file of the human-rated space: named by the core's code and the upstream data manifest, so
    that a changed build (say, of its functionals) is never read from an old cache."""
    return cache_dir / f"human-space-{core_version}-{code_digest(core_data.MANIFEST_PATH.read_bytes())}.npz"


def open_space(space: str | os.PathLike | None, cache_dir: Path, log: Log = _log) -> tuple[ControlSpace, dict]:
    """The control space to edit in, and a JSON-able note of where it came from.

    ``space``: a ``.npz`` control-space file; ``"default"`` (the embedded space, predicted attributes);
    ``"human"`` (built from the upstream data, which must be present); or None: human when the
    upstream data is found (``$MATERIAL_APPEARANCE_DATA`` or the user cache), else default. Built
    spaces are cached in ``cache_dir``.
    """
    cache_dir = Path(cache_dir)
    if space not in (None, "default", "human"):
        log(f"loading control space {space}")
        return ControlSpace.load(space), {"source": "file", "path": str(Path(space).resolve())}
    if space is None:
        try:
            root = core_data.resolve_data_dir(core_data.DATASETS)
        except core_data.DataNotFoundError as exc:
            if os.environ.get(core_data.ENV_VAR):
                raise  # a misconfigured variable is an error, never silently replaced by the default
            log(f"no upstream data ({str(exc).splitlines()[0]}); using the embedded default space")
            space = "default"
        else:
            space = "human"
    if space == "default":
        log(f"opening the embedded default space (built once into {cache_dir}, under a minute)")
        # workers=1: no process is forked from Blender's (its threads could hold locks the child needs).
        return load_or_build_default(cache_dir, log=lambda m: log("  " + m), workers=1), {"source": "default"}
    root = core_data.resolve_data_dir(core_data.DATASETS)
    path = _human_cache_path(cache_dir)
    if path.is_file():
        try:
            log(f"loading the human-rated space from {path}")
            return ControlSpace.load(path), {"source": "human", "data": str(root), "cache": str(path)}
        except ArtifactError as exc:
            log(f"rebuilding the human-rated space: {exc}")
    log(f"building the human-rated space from {root} (about half a minute, once)")
    built = build_human_space(root, log=lambda m: log("  " + m), workers=1)  # no fork in Blender
    built.save(path)
    return built, {"source": "human", "data": str(root), "cache": str(path)}


# --------------------------------------------------------------------------------------------------
# The edit path


@dataclass
class Step:
    """One slider position: its target, the edited material and what the solve reported."""

    index: int
    target: float
    lab: np.ndarray  # (K, 3) per-component CIELab of the material at this step
    attributes: dict[str, float]  # all attributes (sliders' [0, 1] scale) at this step
    reached: bool
    at_boundary: bool
    timings: dict[str, float] = field(default_factory=dict)
    bake_error: float = float("nan")
    image: np.ndarray | None = None  # linear RGB render (H, W, 3)

    @property
    def x(self) -> np.ndarray:
        """Control-space coordinates (5,)."""
        return coordinates(self.lab)


def plan_edits(space: ControlSpace, material: str, attribute: str, target: float, steps: int) -> list[Step]:
    """``steps`` slider positions from the material's start value of ``attribute`` to ``target``.

    Step 0 is the unedited material; the steps move one slider of one edit (:class:`EditState`), which
    solves every step from the start, as the add-on solves a dragged slider, so each slider value has
    one state.
    """
    if attribute not in space.attributes:
        raise UsageError(f"--attribute {attribute!r}: not an attribute of this space; it has "
                         f"{', '.join(space.attributes)}")
    if isinstance(steps, bool) or not isinstance(steps, int) or not 2 <= steps <= 100:
        raise UsageError(f"--steps {steps!r}: must be an integer between 2 and 100 (the start and the target "
                         "included)")
    if not (isinstance(target, (int, float)) and 0.0 <= target <= 1.0):
        raise UsageError(f"--target {target!r}: must be a number between 0 and 1 (the sliders' scale)")
    try:
        state = EditState.from_library(space, material)
    except KeyError as exc:
        raise UsageError(f"--material: {exc.args[0]}") from None
    start = state.start_attributes()
    plan = [Step(0, start[attribute], state.start, start, True, False)]
    for k, value in enumerate(np.linspace(start[attribute], target, steps)[1:], 1):
        began = time.perf_counter()
        outcome = state.set_attribute(attribute, float(value))
        step = Step(k, float(value), outcome.lab, outcome.after, bool(outcome.reached), bool(outcome.at_boundary))
        step.timings["edit_s"] = time.perf_counter() - began
        plan.append(step)
    return plan


# --------------------------------------------------------------------------------------------------
# Baking and rendering (bpy)


def render_steps(space: ControlSpace, plan: list[Step], hdri_path: Path, resolution: int, samples: int,
                 log: Log = _log) -> dict:
    """Bake each step into its own lookup node group and material, render it; fill ``step.image``.

    One group and material per step, rather than one updated in place as the live sliders do, so
    every render syncs fresh datablocks (the scene keeps Cycles' persistent data between renders).
    Returns the render settings.
    """
    began = time.perf_counter()
    baker = CoefficientBaker(space.basis)
    log(f"bake basis ready in {time.perf_counter() - began:.1f} s ({baker.basis.n_cells} cells)")
    scene = render_scene.build_scene(hdri_path, resolution=resolution, samples=samples)
    sphere = render_scene.scene_object(scene)
    for step in plan:
        began = time.perf_counter()
        bake = baker(space.basis.from_lab(step.lab), provenance={"demo_step": step.index})
        finite = bake.relative_error[np.isfinite(bake.relative_error)]
        step.bake_error = float(finite.mean()) if finite.size else float("nan")
        name = f"PM Fig1 step {step.index}"
        group = nodes.ensure_lut_node_group(bake, name=name)
        material = bpy.data.materials.get(name) or bpy.data.materials.new(name)
        nodes.assign_to_material(material, group)
        render_scene.assign_material(sphere, material)
        step.timings["bake_s"] = time.perf_counter() - began
        began = time.perf_counter()
        step.image = render_scene.render_to_array(scene)
        step.timings["render_s"] = time.perf_counter() - began
        log(f"step {step.index}: {step.timings['bake_s']:.2f} s bake, {step.timings['render_s']:.1f} s render")
    return {"engine": scene.render.engine, "device": scene.cycles.device, "resolution": [resolution, resolution],
            "samples": samples, "hdri": hdri_path.name, "blender": bpy.app.version_string}


# --------------------------------------------------------------------------------------------------
# Figures (matplotlib's object API on an Agg canvas: no display, no pyplot state)


def _figure(width: float, height: float):
    return figure(width, height, dpi=110)


def _display(plan: list[Step]) -> list[np.ndarray]:
    """sRGB (H, W, 3) of every render at ONE exposure (the start's), so brightness compares across steps."""
    scale = exposure_scale(plan[0].image)
    return [linear_to_srgb(step.image * scale) for step in plan]


def _status(step: Step) -> str:
    """Two short lines under a render: what the slider asked for and how the solve ended."""
    if step.index == 0:
        return "start\n(library material)"
    return (f"target {step.target:.2f}, {'reached' if step.reached else 'NOT reached'}\n"
            + ("on the hull boundary" if step.at_boundary else "inside the hull"))


def title(material: str, attribute: str, plan: list[Step]) -> str:
    """What the edit did, in words: "red-fabric made more metallic-like" (or "less", when it lowered it)."""
    more = plan[-1].target >= plan[0].target
    return f"{material} made {'more' if more else 'less'} {attribute}-like"


def plot_contact_sheet(plan: list[Step], attribute: str, space: ControlSpace, material: str, path: Path) -> None:
    """Renders in a row, above a table of all attribute values per step (the edited one first), each
    row named by the space's vocabulary."""
    n = len(plan)
    names = [attribute] + [a for a in plan[0].attributes if a != attribute]
    label = space.label
    table = np.array([[step.attributes[a] for step in plan] for a in names])
    fig = _figure(max(2.1 * n, 6.0), 2.4 + 0.24 * len(names) + 0.9)
    grid = fig.add_gridspec(2, n, height_ratios=[2.4, 0.24 * len(names)])
    for j, (step, image) in enumerate(zip(plan, _display(plan), strict=True)):
        ax = fig.add_subplot(grid[0, j])
        ax.imshow(image, interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"step {step.index}: {attribute} {step.attributes[attribute]:.2f}\n{_status(step)}", fontsize=8)
    ax = fig.add_subplot(grid[1, :])
    ax.imshow(table, cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
    for (i, j), value in np.ndenumerate(table):
        ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=7,
                color="black" if value > 0.55 else "white", fontweight="bold" if i == 0 else "normal")
    ax.set_xticks(range(n), [f"step {s.index}" for s in plan], fontsize=8)
    ax.set_yticks(range(len(names)), [space.vocabulary[a].label for a in names], fontsize=8)
    ax.set_title("all attributes per step (sliders' 0-1 scale)", fontsize=8)
    fig.suptitle(f"{title(material, attribute, plan)} (after Serrano et al. 2016, Fig. 1)\n{label}", fontsize=9)
    save_png(fig, path)


def plot_path(space: ControlSpace, plan: list[Step], attribute: str, path: Path, size: int = 160) -> None:
    """The steps in the (L1, L2) plane over the attribute's heat map, and the attribute along the path.

    The heat map is the slice at the path's mean L3..L5, veiled outside the hull's shadow on the plane
    (dashed: where no L3..L5 gives a real material, so no step can lie there); the white line is the
    hull's section of that one slice. Each step has L3..L5 of its own, so a step inside the hull in 5-D
    may lie outside the slice's section, never outside the shadow.
    """
    from matplotlib import patheffects
    from matplotlib.path import Path as Polygon
    from scipy.spatial import ConvexHull

    k = space.attributes.index(attribute)
    xs = np.array([s.x for s in plan])
    lib = space.library_coordinates
    lo = np.minimum(lib[:, :2].min(axis=0), xs[:, :2].min(axis=0))
    hi = np.maximum(lib[:, :2].max(axis=0), xs[:, :2].max(axis=0))
    lo, hi = lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo)
    u, v = np.linspace(lo[0], hi[0], size), np.linspace(lo[1], hi[1], size)
    grid = np.empty((size, size, 5))
    grid[..., 2:] = xs[:, 2:].mean(axis=0)
    grid[..., 0], grid[..., 1] = np.meshgrid(u, v)
    values = space.attribute_values(grid)[..., k]
    inside = space.hull.contains(grid.reshape(-1, 5)).reshape(size, size)
    shadow = ConvexHull(lib[:, :2]).vertices
    shaded = Polygon(lib[shadow, :2]).contains_points(grid[..., :2].reshape(-1, 2), radius=1e-9).reshape(size, size)

    fig = _figure(10.5, 4.6)
    left, right = fig.subplots(1, 2, width_ratios=[1.25, 1])
    extent = (lo[0], hi[0], lo[1], hi[1])
    im = left.imshow(values, origin="lower", extent=extent, aspect="auto", cmap="magma", vmin=0, vmax=1)
    left.imshow(np.where(shaded, np.nan, 1.0), origin="lower", extent=extent, aspect="auto",
                cmap="Greys", vmin=0, vmax=1.6, alpha=0.55)  # grey veil outside the hull's shadow
    if inside.any() and not inside.all():
        left.contour(u, v, inside.astype(float), levels=[0.5], colors="white", linewidths=0.8)
    left.plot(*lib[np.append(shadow, shadow[0]), :2].T, "--", color="0.85", lw=0.8, label="hull's shadow")
    left.scatter(lib[:, 0], lib[:, 1], s=6, color="0.8", edgecolors="none", label="library materials")
    left.plot(xs[:, 0], xs[:, 1], "-", color="cyan", lw=1.5)
    # Filled with each step's own value: the steps leave the slice, so the map under them differs.
    left.scatter(xs[:, 0], xs[:, 1], s=60, c=[s.attributes[attribute] for s in plan], cmap="magma", vmin=0, vmax=1,
                 edgecolors="cyan", linewidths=1.5, zorder=3, label=f"steps (fill: their {attribute})")
    outline = [patheffects.withStroke(linewidth=2.5, foreground="black")]  # readable on light and dark
    for s in plan:
        left.annotate(str(s.index), s.x[:2], textcoords="offset points", xytext=(5, 5), color="cyan",
                      fontsize=9, fontweight="bold", path_effects=outline)
    fig.colorbar(im, ax=left, label=f"{attribute} (0-1) at the path's mean L3..L5")
    left.set_xlabel("L1 / 100 (first control-space coordinate)")
    left.set_ylabel("L2 / 100")
    left.set_title("path in the L1-L2 plane (veiled: no real material at any L3..L5;\n"
                   "white: the hull's section at the path's mean L3..L5)", fontsize=9)
    left.legend(loc="lower right", fontsize=7, framealpha=0.7)

    steps = [s.index for s in plan]
    right.plot(steps, [s.target for s in plan], "o--", color="0.4", label=f"{attribute} target")
    right.plot(steps, [s.attributes[attribute] for s in plan], "o-", lw=2, label=f"{attribute} reached")
    # A few attributes the paper discusses alongside metallic, to show what else the edit changes.
    for name in [a for a in ("glossy", "fabric", "rough", "bright") if a in space.attributes and a != attribute]:
        right.plot(steps, [s.attributes[name] for s in plan], ".-", lw=1, label=name)
    right.set_xticks(steps)
    right.set_ylim(-0.03, 1.03)
    right.set_xlabel("step")
    right.set_ylabel("attribute value (0-1)")
    right.set_title(f"{attribute} reached at each step, and other attributes", fontsize=9)
    right.grid(alpha=0.3)
    right.legend(fontsize=7, loc="best")
    fig.suptitle(space.label, fontsize=9)
    save_png(fig, path)


def save_renders(plan: list[Step], folder: Path) -> list[str]:
    """Each render as ``renders/step_<k>.png`` (sRGB, the contact sheet's exposure); the relative paths."""
    from matplotlib.image import imsave

    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for step, image in zip(plan, _display(plan), strict=True):
        name = f"step_{step.index}.png"
        imsave(folder / name, np.clip(image, 0, 1))
        names.append(f"{folder.name}/{name}")
    return names


# --------------------------------------------------------------------------------------------------
# The run


def run(
    out_dir: str | os.PathLike,
    *,
    space: str | os.PathLike | None = None,
    cache_dir: str | os.PathLike | None = None,
    material: str | None = None,
    attribute: str = "metallic",
    target: float = 0.9,
    steps: int = 5,
    resolution: int = 128,
    samples: int = 32,
    hdri: str | None = None,
    log: Log = _log,
) -> dict:
    """Reproduce Fig. 1 into ``out_dir``; return the report (also written as ``report.json``).

    ``space``/``cache_dir``: see :func:`open_space` (cache default ``<out_dir>/../cache``).
    ``material``: library name (default by space kind, :data:`MATERIALS`). The other arguments size
    the edit (``steps`` slider positions from the start value to ``target``) and the renders.
    """
    started = time.perf_counter()
    out = Path(out_dir)
    cache = Path(cache_dir) if cache_dir is not None else out.parent / "cache"
    hdri_path = core_hdri.find_hdri(hdri or DEFAULT_HDRI)  # names first: a bad one leaves nothing behind
    timings: dict[str, float] = {}

    began = time.perf_counter()
    control, origin = open_space(space, cache, log)
    timings["space_s"] = time.perf_counter() - began
    material = material or MATERIALS[control.score_kind]
    log(f"space: {control.label}")

    began = time.perf_counter()
    plan = plan_edits(control, material, attribute, target, steps)
    timings["edits_s"] = time.perf_counter() - began
    log(f"{material}: {attribute} {plan[0].attributes[attribute]:.3f} -> "
        + ", ".join(f"{s.attributes[attribute]:.3f}" for s in plan[1:]) + f" (targets up to {target})")

    out.mkdir(parents=True, exist_ok=True)
    began = time.perf_counter()
    render = render_steps(control, plan, hdri_path, resolution, samples, log)
    timings["bake_and_render_s"] = time.perf_counter() - began

    began = time.perf_counter()
    log("plotting")
    plot_contact_sheet(plan, attribute, control, material, out / FILES[1])
    plot_path(control, plan, attribute, out / FILES[2])
    renders = save_renders(plan, out / "renders")
    timings["plots_s"] = time.perf_counter() - began
    timings["total_s"] = time.perf_counter() - started

    report = {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "figure": "after Serrano et al. 2016, Fig. 1 (a fabric made increasingly metallic-like)",
        "title": title(material, attribute, plan),
        "space": {"label": control.label, "scores": control.score_kind, "fingerprint": control.fingerprint(),
                  **origin},
        "material": material,
        "attribute": attribute,
        "target": target,
        "attributes": list(control.attributes),
        "steps": [
            {"index": s.index, "target": round(s.target, 6), "reached": s.reached, "at_boundary": s.at_boundary,
             "attributes": {a: round(v, 6) for a, v in s.attributes.items()},
             "x": [round(float(c), 6) for c in s.x],
             "lab": np.round(s.lab, 6).tolist(),
             "bake_relative_error": round(s.bake_error, 6),
             "timings_s": {k: round(v, 4) for k, v in s.timings.items()},
             "render": renders[s.index]}
            for s in plan
        ],
        "render": render,
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "files": [*FILES, *renders],
        "software": {"core": core_version, "blender": bpy.app.version_string, "numpy": np.__version__,
                     "python": platform.python_version()},
    }
    write_text_atomic(out / FILES[0], json.dumps(report, indent=1) + "\n")
    log(f"done in {timings['total_s']:.1f} s")
    return report
