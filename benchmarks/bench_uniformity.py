"""Do attribute sliders move in even steps? Every library material and attribute, and the paper's Fig. 10.

    python benchmarks/bench_uniformity.py SPACE.npz [--steps 8] [--sample 24] [--resolution 32] [--chained]
                                                     [--limit N] [--every N] [--json OUT.json]

1. Coordinate steps. For every material of the space's library and every attribute, the slider goes
   from the material's own value to 0.9 and, separately, to 0.1 in ``--steps`` equal slider steps,
   each state solved as the add-on solves it (from the start material, no holds;
   :func:`core.edit.state.slider_path`; ``--chained`` solves each step from the previous one instead, as
   the add-on did before). Per path: the largest coordinate step (L / 100 units, Euclidean in 5-D)
   over the median one. Paths shorter than 0.05 on the slider scale are skipped (their steps are
   solver noise) and counted. Also the Fig. 1 demo path (red-fabric, red-fabric2 on a human-rated
   space: metallic from its value to 0.9 in 4 steps).
2. Fig. 10. On ``--sample`` paths drawn at random (seeded), every state is rendered with the numpy
   reference renderer (:func:`core.render.reference.render`: a sphere under the bundled courtyard HDRI at
   ``--resolution`` pixels, nearest-cell lookup of the 5-PC reconstruction), and so is linear
   interpolation of the PC coefficients between the same two end points in as many steps. Step size =
   mean CIEDE2000 (:func:`core.render.imagediff.ciede2000`, one exposure per path: the start's) over the
   eroded sphere between consecutive renders; evenness = coefficient of variation (std / mean) of the
   step sizes. Reported: both CVs and the fraction of paths where the attribute path is more even.
   The demo path's 4 steps are rendered and measured the same way, and the paper's own example of
   Fig. 10 (fabric-like to metallic-like: the demo material's metallic to 0.9 in ``--steps`` steps) is
   compared with linear interpolation as the sampled paths are.
3. Gradients: |grad| of each normalised functional at each library material, the library median
   and the fraction of materials below a tenth of it (plateaus).

Goals (issue 13): largest / median <= 2 on >= 90% of paths and on the demo path; the attribute path
more even than linear interpolation on >= 80% of sampled paths (the paper's claim).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.render import hdri
from core.render import imagediff  # noqa: E402
from core.space.control import ControlSpace, coordinates  # noqa: E402
from core.edit.state import slider_path  # noqa: E402
from core.render.reference import Camera, merl_brdf, render  # noqa: E402

ENDS = (0.9, 0.1)
MIN_PATH = 0.05  # slider units: shorter paths are skipped (steps of < 0.00625 are solver noise)
DEMO = {"human": "red-fabric2", "predicted": "red-fabric"}  # addon/demo.py's MATERIALS
LIGHTING_HEIGHT = 32  # environment rows of the lighting quadrature (render.py: enough for GGX a >= 0.2)


def step_ratio(xs: np.ndarray) -> tuple[float, np.ndarray]:
    """Largest over median coordinate step of a path of coordinates (n + 1, 5), and the steps (n,)."""
    steps = np.linalg.norm(np.diff(xs, axis=0), axis=1)
    median = float(np.median(steps))
    return (float(steps.max()) / median if median > 0 else float("inf")), steps


def path_states(space: ControlSpace, index: int, attribute: str, end: float, n: int, chained: bool):
    """(start value, Lab states (n + 1, K, 3) including the start, the n solves' outcomes) of one slider path."""
    lab = space.basis.to_lab(space.library_coefficients[index])
    k = space.attributes.index(attribute)
    # A library material outside the hull can read slightly outside [0, 1]; the add-on's slider clips it.
    v0 = float(np.clip(space.attribute_values(coordinates(lab))[k], 0.0, 1.0))
    values = np.linspace(v0, end, n + 1)[1:]
    outcomes = slider_path(space, lab, attribute, values, chained=chained)
    labs = np.stack([lab] + [o.lab for o in outcomes])
    return v0, labs, outcomes


def coordinate_steps(space: ControlSpace, n: int, chained: bool, limit: int | None, log, every: int = 1) -> list[dict]:
    """Part 1: every (material, attribute, end) path's step ratio (every ``every``-th material, the first ``limit``)."""
    paths = []
    indices = list(range(0, len(space.library_names), max(1, int(every))))[: limit or None]
    began = time.perf_counter()
    for j, i in enumerate(indices):
        name = space.library_names[i]
        for attribute in space.attributes:
            for end in ENDS:
                v0, labs, outcomes = path_states(space, i, attribute, end, n, chained)
                entry = {"material": name, "index": i, "attribute": attribute, "end": end, "start": v0,
                         "reached": bool(outcomes[-1].reached),
                         "on_boundary": [bool(o.at_boundary) for o in outcomes]}  # per state
                if abs(end - v0) < MIN_PATH:
                    entry["skipped"] = True
                else:
                    ratio, steps = step_ratio(coordinates(labs))
                    entry.update(ratio=ratio, steps=steps.round(6).tolist())
                paths.append(entry)
        if (j + 1) % 25 == 0:
            log(f"  {j + 1}/{len(indices)} materials, {time.perf_counter() - began:.0f} s")
    return paths


def _render(space: ControlSpace, lab: np.ndarray, env: np.ndarray, camera: Camera) -> np.ndarray:
    table, _ = space.basis.reconstruct(space.basis.from_lab(lab))
    return render(merl_brdf(table), env, camera, lighting_height=LIGHTING_HEIGHT, background=False).image


def perceptual_steps(space: ControlSpace, images: list[np.ndarray], mask: np.ndarray, exposure: float) -> np.ndarray:
    """Mean CIEDE2000 (n,) over ``mask`` between consecutive linear renders (n + 1)."""
    return np.array([np.nanmean(imagediff.ciede2000(a, b, mask, exposure=exposure)[mask])
                     for a, b in zip(images[:-1], images[1:])])


def cv(steps: np.ndarray) -> float:
    """Coefficient of variation std / mean of step sizes (0: perfectly even)."""
    mean = float(np.mean(steps))
    return float(np.std(steps) / mean) if mean > 0 else float("inf")


def courtyard(log) -> np.ndarray | None:
    """The bundled courtyard HDRI (H, W, 3), or None (said in the log) without the bpy wheel."""
    found = [p for p in hdri.bundled_hdris() if p.stem == "courtyard"]
    if not found:
        log("  no bundled courtyard HDRI (the bpy wheel is not installed): renders skipped")
        return None
    return hdri.read_exr(found[0])


def fig10(space: ControlSpace, paths: list[dict], n: int, sample: int, env: np.ndarray, resolution: int, seed: int,
          chained: bool, log) -> list[dict]:
    """Part 2: attribute path vs linear PC interpolation between the same end points, in CIEDE2000 steps."""
    camera = Camera(width=resolution, height=resolution)
    candidates = [p for p in paths if not p.get("skipped")]
    rng = np.random.default_rng(seed)
    chosen = [candidates[j] for j in rng.choice(len(candidates), size=min(sample, len(candidates)), replace=False)]
    out = []
    began = time.perf_counter()
    for j, p in enumerate(chosen):
        out.append(against_linear(space, p, n, env, camera, chained))
        log(f"  {j + 1}/{len(chosen)} {p['material']} {p['attribute']} -> {p['end']}: CV attribute "
            f"{out[-1]['attribute_cv']:.3f}, linear {out[-1]['linear_cv']:.3f} ({time.perf_counter() - began:.0f} s)")
    return out


def against_linear(space: ControlSpace, path: dict, n: int, env: np.ndarray, camera: Camera, chained: bool) -> dict:
    """One path's CIEDE2000 steps (``n`` steps) and their CV, by the slider and by linear PC interpolation."""
    _, labs, _ = path_states(space, path["index"], path["attribute"], path["end"], n, chained)
    attribute_images = [_render(space, lab, env, camera) for lab in labs]
    first = space.basis.from_lab(labs[0])
    last = space.basis.from_lab(labs[-1])
    linear_images = [attribute_images[0]]
    for t in np.linspace(0.0, 1.0, n + 1)[1:-1]:
        linear_images.append(_render(space, space.basis.to_lab((1 - t) * first + t * last), env, camera))
    linear_images.append(attribute_images[-1])
    mask = imagediff.erode(render_mask(camera), 1)
    exposure = imagediff.exposure_scale(attribute_images[0], mask)
    a_steps = perceptual_steps(space, attribute_images, mask, exposure)
    l_steps = perceptual_steps(space, linear_images, mask, exposure)
    return {"material": path["material"], "attribute": path["attribute"], "end": path["end"],
            "attribute_de": a_steps.round(4).tolist(), "linear_de": l_steps.round(4).tolist(),
            "attribute_cv": cv(a_steps), "linear_cv": cv(l_steps)}


def demo_against_linear(space: ControlSpace, n: int, env: np.ndarray, resolution: int, chained: bool) -> dict | None:
    """The demo path (its material's metallic to 0.9, fabric-like to metallic-like as in the paper's Fig. 10)
    in ``n`` steps, against linear PC interpolation (:func:`against_linear`); None without the material."""
    name = DEMO[space.score_kind]
    if name not in space.library_names:
        return None
    path = {"material": name, "index": space.library_index(name), "attribute": "metallic", "end": 0.9}
    return against_linear(space, path, n, env, Camera(width=resolution, height=resolution), chained)


def render_mask(camera: Camera) -> np.ndarray:
    """The sphere's pixel mask (H, W) for ``camera``."""
    from core.render.reference import trace

    return trace(camera, "sphere")[0]


def gradients(space: ControlSpace) -> dict:
    """Part 3: per attribute, the library median of |grad| of the normalised functional and the plateau fraction."""
    x = space.library_coordinates
    g = np.linalg.norm(space.functionals.gradient_normalised(x), axis=-1)  # (n, n_attr)
    median = np.median(g, axis=0)
    return {a: {"median": float(median[k]), "plateau_fraction": float(np.mean(g[:, k] < 0.1 * median[k])),
                "min": float(g[:, k].min())} for k, a in enumerate(space.attributes)}


def demo_path(space: ControlSpace, chained: bool) -> dict | None:
    """The Fig. 1 demo's path: metallic of the demo material from its value to 0.9 in 4 equal steps."""
    name = DEMO[space.score_kind]
    if name not in space.library_names:
        return None
    v0, labs, outcomes = path_states(space, space.library_index(name), "metallic", 0.9, 4, chained)
    ratio, steps = step_ratio(coordinates(labs))
    return {"material": name, "start": v0, "ratio": ratio, "steps": steps.round(4).tolist(),
            "reached": bool(outcomes[-1].reached)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("space", help="control space .npz")
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--sample", type=int, default=24, help="paths rendered for the Fig. 10 comparison (0: none)")
    parser.add_argument("--resolution", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit", type=int, default=None, help="only the first N library materials")
    parser.add_argument("--every", type=int, default=1, help="only every N-th library material (1: all)")
    parser.add_argument("--chained", action="store_true", help="solve each step from the previous state")
    parser.add_argument("--json", type=Path, default=None, help="write every figure to this file")
    args = parser.parse_args(argv)

    def log(message):
        print(message, flush=True)

    space = ControlSpace.load(args.space)
    mode = "chained (each step from the previous state)" if args.chained else "from the start material"
    log(f"{space.label}: {len(space.library_names)} materials, {args.steps} steps per path, solved {mode}")
    started = time.process_time()

    ratings = space.provenance.get("ratings", {})
    log(f"functionals trained on {ratings.get('training', ratings.get('stimuli', '?'))}; CV MSE mean "
        f"{space.functionals.cv_mse_.mean():.4f} (in units of: {ratings.get('functional_scale', 'the score')})")
    scale = space.provenance.get("slider_scale")
    log(f"slider scale measured from {scale['starts']} library materials" if scale and space.functionals.slider_scale_
        else "linear sliders (the space has no slider scale)")
    grads = gradients(space)
    log("\n|grad| of the normalised functionals at the library materials (median; fraction under 0.1 x median):")
    log("  " + ", ".join(f"{a} {g['median']:.3f}/{g['plateau_fraction']:.2f}" for a, g in grads.items()))

    env = courtyard(log) if args.sample > 0 else None  # the renders' lighting (None: renders skipped)
    demo = demo_path(space, args.chained)
    if demo:
        log(f"\nFig. 1 demo path ({demo['material']}, metallic {demo['start']:.3f} -> 0.9 in 4 steps): "
            f"steps {demo['steps']}, largest / median {demo['ratio']:.2f}, reached {demo['reached']}")
        compared = demo_against_linear(space, 4, env, args.resolution, args.chained) if env is not None else None
        if compared:
            demo["ciede2000"] = compared["attribute_de"]
            de = np.array(demo["ciede2000"])
            log(f"  its CIEDE2000 steps ({args.resolution} px renders): {demo['ciede2000']}, largest / median "
                f"{de.max() / np.median(de):.2f}, CV {cv(de):.3f}")

    log("\ncoordinate steps:")
    paths = coordinate_steps(space, args.steps, args.chained, args.limit, log, args.every)
    ratios = np.array([p["ratio"] for p in paths if not p.get("skipped")])
    skipped = sum(1 for p in paths if p.get("skipped"))
    reached = np.mean([p["reached"] for p in paths if not p.get("skipped")])
    q = np.percentile(ratios, [50, 90, 99])
    log(f"  {len(ratios)} paths ({skipped} shorter than {MIN_PATH} skipped); targets reached at the end on "
        f"{100 * reached:.1f}%")
    log(f"  largest / median step: median {q[0]:.2f}, p90 {q[1]:.2f}, p99 {q[2]:.2f}, max {ratios.max():.2f}")
    log(f"  paths with largest / median <= 2: {100 * np.mean(ratios <= 2):.1f}% (goal >= 90%)")
    hit = np.array([p["reached"] for p in paths if not p.get("skipped")])
    if hit.any():
        log(f"  of the paths that reach their end value: {100 * np.mean(ratios[hit] <= 2):.1f}% "
            f"({hit.sum()} paths; the others stall at the hull, where steps shrink to nothing)")
    uneven = [p for p in paths if not p.get("skipped") and p["ratio"] > 2]
    if uneven:
        stalled = sum(not p["reached"] for p in uneven)
        where = [int(np.argmax(p["steps"])) for p in uneven if p["reached"]]
        onto = sum(p["on_boundary"][int(np.argmax(p["steps"]))] for p in uneven if p["reached"])
        log(f"  of the {len(uneven)} uneven paths: {stalled} stall at the hull; of the others the largest step is "
            f"the first on {where.count(0)}, the last on {where.count(args.steps - 1)}, another on "
            f"{len(where) - where.count(0) - where.count(args.steps - 1)}, and it ends on the hull's boundary "
            f"on {onto} of {len(where)}")
    per_attribute = {}
    for a in space.attributes:
        r = np.array([p["ratio"] for p in paths if p["attribute"] == a and not p.get("skipped")])
        per_attribute[a] = float(np.mean(r <= 2)) if len(r) else float("nan")
    log("  per attribute, fraction <= 2: " + ", ".join(f"{a} {v:.2f}" for a, v in per_attribute.items()))

    comparison = []
    if env is not None:
        log(f"\nFig. 10: {args.sample} sampled paths rendered at {args.resolution} px (numpy reference), "
            "CIEDE2000 between consecutive steps")
        example = demo_against_linear(space, args.steps, env, args.resolution, args.chained)
        if example:
            log(f"  the paper's example, fabric-like to metallic-like ({example['material']}, metallic -> 0.9 in "
                f"{args.steps} steps): CV attribute {example['attribute_cv']:.3f}, linear {example['linear_cv']:.3f}; "
                f"steps {example['attribute_de']} and {example['linear_de']}")
            if demo:
                demo["paper_example"] = example
        comparison = fig10(space, paths, args.steps, args.sample, env, args.resolution, args.seed, args.chained, log)
        if comparison:
            a_cv = np.array([c["attribute_cv"] for c in comparison])
            l_cv = np.array([c["linear_cv"] for c in comparison])
            log(f"  CV of step sizes, median: attribute path {np.median(a_cv):.3f}, linear PC interpolation "
                f"{np.median(l_cv):.3f}")
            log(f"  attribute path more even on {100 * np.mean(a_cv < l_cv):.1f}% of {len(comparison)} paths "
                "(goal >= 80%)")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    log(f"\nCPU time {time.process_time() - started:.0f} s, peak RSS {rss:.0f} MB")
    if args.json:
        from core.artifact import write_text_atomic

        write_text_atomic(args.json, json.dumps({"space": space.label, "chained": args.chained, "steps": args.steps,
                                                 "gradients": grads, "demo": demo, "paths": paths,
                                                 "fig10": comparison}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
