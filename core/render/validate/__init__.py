"""Headless validation of the bake with Cycles: reference | bake | Principled baseline, CIEDE2000, a report.

For each material and HDRI three images of the same sphere, camera and resolution are compared:

- the **reference**: the tabulated BRDF itself (nearest MERL cell, :func:`.render.merl_brdf`) rendered in
  numpy by :func:`render_reference`, the scene of :mod:`.render` with an adaptive lighting quadrature;
- the **bake**: Cycles rendering the "PM Lookup BRDF" node group (``addon/nodes.py``) of :func:`.bake.fit`;
- the **baseline**: Cycles rendering one Principled BSDF with the parameters of :func:`.bake.fit_principled`.

Each Cycles image is compared with the reference by per-pixel CIEDE2000 (:func:`.imagediff.ciede2000`,
one exposure from the reference) over the sphere's mask eroded by 1 px (silhouette pixels are partly
covered in Cycles). A material's score is the mean over those pixels; the summary gives the median and
90th percentile of the scores of the bake and the baseline and their ratio (baseline / bake), and
checks them against :data:`THRESHOLDS`. Cycles is driven in a subprocess, by the runner
:class:`CyclesRenderer` is given (``python -m core validate`` gives it the bpy wheel's Python and
``tools/validate_blender.py``): this package never imports bpy and names no script of its own.

One module per job, each importing only those above it in this list:

- :mod:`.quadrature`: the reference, the sphere rendered by adaptive quadrature of the environment
  (:func:`render_reference`, :func:`render_references`, :func:`reference_height`; how and why, in its
  docstring);
- :mod:`.scores`: an image against its reference (:func:`compare`) and the summary of many scores
  (:func:`summarise`, :data:`THRESHOLDS`);
- :mod:`.cases`: the materials (:class:`MaterialCase`, :func:`merl_cases`, :func:`select_materials`) and
  the HDRIs by name (:func:`find_hdri`);
- :mod:`.renderers`: what renders the bake and the baseline: Cycles in a subprocess
  (:class:`CyclesRenderer`, :class:`RenderError`) or the numpy stand-in (:class:`NumpyRenderer`);
- :mod:`.report`: the JSON report (:func:`make_report`, :data:`KIND`), the contact sheets
  (:func:`write_contact_sheet`) and its text (:func:`format_summary`);
- :mod:`.sweep`: the pipeline, :func:`validate`, with its settings (:func:`check_settings`,
  :func:`check_output_folder`), the jobs file read back (:func:`read_jobs`), the references computed in
  parallel and the progress lines.

Units and frames: radiance is linear Rec.709 in the environment's units; directions are world (z-up)
as in :mod:`.render`; BRDFs are ``f(wi, wo) -> (N, 3)`` in 1/sr in the local shading frame (+z normal).
"""

from __future__ import annotations

from ..hdri import find_hdri
from .cases import MaterialCase, merl_cases, select_materials
from .quadrature import (
    BASE_HEIGHT,
    CONE,
    LOBE_FRACTION,
    MAX_REFERENCE_HEIGHT,
    reference_height,
    render_reference,
    render_references,
)
from .renderers import (
    DEFAULT_BASELINE_SAMPLES,
    DEFAULT_SAMPLES,
    PROGRESS_MARKER,
    RENDERER_LABELS,
    RESULT_MARKER,
    CyclesRenderer,
    NumpyRenderer,
    RenderError,
)
from .report import FORMAT_VERSION, KIND, format_summary, make_report, write_contact_sheet
from .scores import THRESHOLDS, compare, summarise
from .sweep import (
    DEFAULT_HDRIS,
    DEFAULT_RESOLUTION,
    JOBS_KIND,
    JOBS_VERSION,
    MAX_JOBS_BYTES,
    MAX_RESOLUTION,
    MAX_SAMPLES,
    check_output_folder,
    check_settings,
    read_jobs,
    validate,
)

__all__ = [
    "BASE_HEIGHT",
    "CONE",
    "DEFAULT_HDRIS",
    "DEFAULT_RESOLUTION",
    "DEFAULT_BASELINE_SAMPLES",
    "DEFAULT_SAMPLES",
    "FORMAT_VERSION",
    "JOBS_KIND",
    "JOBS_VERSION",
    "KIND",
    "LOBE_FRACTION",
    "MAX_JOBS_BYTES",
    "MAX_REFERENCE_HEIGHT",
    "MAX_RESOLUTION",
    "MAX_SAMPLES",
    "PROGRESS_MARKER",
    "RENDERER_LABELS",
    "RESULT_MARKER",
    "THRESHOLDS",
    "CyclesRenderer",
    "MaterialCase",
    "NumpyRenderer",
    "RenderError",
    "check_output_folder",
    "check_settings",
    "compare",
    "find_hdri",
    "format_summary",
    "make_report",
    "merl_cases",
    "read_jobs",
    "reference_height",
    "render_reference",
    "render_references",
    "select_materials",
    "summarise",
    "validate",
    "write_contact_sheet",
]
