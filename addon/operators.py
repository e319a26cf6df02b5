# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators: choosing a control space and a starting material, reset/revert, presets, assets.

Operators only gather options, check them and call :mod:`.live` / :mod:`.session`; every failure
is a ``self.report({'ERROR'}, ...)`` and ``{'CANCELLED'}`` before anything was changed, never a
traceback (the prologue they share: :func:`.prologue.material_operator`). Operators that change data
have ``{'REGISTER', 'UNDO'}``. Slow work (building or downloading a space) runs as a :mod:`.session`
job; its result is applied to the material when the job ends, and that application is pushed as an
undo step of its own.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy.types import Operator

from ..core.edit import presets as core_presets
from . import live, nodes, session, start, thumbnail
from .prologue import MaterialOperator, material_operator
from .properties import active_material
from ..core.upstream.layout import DATASETS

#: Presets shipped with the extension (``presets/`` at its root).
SHIPPED_PRESETS = Path(__file__).resolve().parent.parent / "presets"


def user_presets_dir() -> Path:
    """The folder where the user's presets are saved; ``NotADirectoryError`` (an ``OSError``) when Blender
    could not make it (a file of that name in the way): it then answers "", the current folder."""
    folder = session.user_dir("presets")
    if str(folder) in ("", ".") or not folder.is_dir():
        raise NotADirectoryError(f"the extension's presets folder could not be made in {session.user_dir()} (a "
                                 "file named 'presets' is in the way?); remove or rename that file")
    return folder


def preset_files() -> list[tuple[str, Path]]:
    """``(group, path)`` of every preset: the shipped ones ("Shipped"), then the user's ("Yours").

    Only regular files: a folder or a FIFO named ``*.json`` in a presets folder is skipped, because
    opening a FIFO blocks until something writes to it, and the menu reads every file it lists.
    """
    out = []
    try:
        yours = user_presets_dir()
    except OSError:
        yours = None  # no folder of the user's: the menu lists the shipped ones (Save says why)
    for group, folder in (("Shipped", SHIPPED_PRESETS), ("Yours", yours)):
        if folder is not None and folder.is_dir():
            out.extend((group, p) for p in sorted(folder.glob("*.json")) if p.is_file())
    return out


#: Largest preset file the menu reads for its label (presets are a few KB).
_MAX_PRESET_BYTES = 1 << 20
_SPACE_WORDS = {"human": "human-rated", "predicted": "predicted", "any": "any space"}


@dataclass(frozen=True)
class PresetInfo:
    """What the presets menu needs from a preset file, without validating all of it."""

    name: str
    space: str  # "human", "predicted", "any", or "?" when unreadable
    source: str
    error: str | None = None
    start_space: str = ""  # the fingerprint of the space an own start was made in ("" for a library source)


_preset_info_cache: dict[tuple, PresetInfo] = {}


def preset_info(path: Path) -> PresetInfo:
    """Name, space kind and starting material of a preset file (cached by size and time); never raises."""
    path = Path(path)
    try:
        stat = path.stat()
        key = (str(path), stat.st_mtime_ns, stat.st_size)
        if key in _preset_info_cache:
            return _preset_info_cache[key]
        if not path.is_file():
            return PresetInfo(path.stem, "?", "", "not a file")
        if stat.st_size > _MAX_PRESET_BYTES:
            info = PresetInfo(path.stem, "?", "", f"larger than {_MAX_PRESET_BYTES >> 20} MB, not a preset")
        else:
            data = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(data, dict):
                raise ValueError("not a JSON object")
            name, space, source = data.get("name"), data.get("space", "any"), data.get("source")
            error = None if space in _SPACE_WORDS else f"unknown space kind {space!r}"
            start, start_space = data.get("start"), ""
            if start is not None:
                # Named here, not as "another space" or a missing library material (what it would look like).
                start_space = start.get("space_fingerprint") if isinstance(start, dict) else None
                if not isinstance(start_space, str) or not start_space:
                    start_space, error = "", error or "its 'start' is damaged (see presets/README.md)"
            if error is None:
                try:  # every field checked as loading it checks them, so the menu greys out what loading refuses
                    core_presets.parse(data, path.name)
                except core_presets.PresetError as exc:
                    error = str(exc)
            info = PresetInfo(name if isinstance(name, str) and name else path.stem,
                              space if space in _SPACE_WORDS else "?", source if isinstance(source, str) else "",
                              error, start_space)
    except (OSError, ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        return PresetInfo(path.stem, "?", "", f"not a readable preset ({type(exc).__name__})")
    _preset_info_cache[key] = info
    return info


def preset_fit(info: PresetInfo, loaded) -> str | None:
    """Why the preset cannot be applied in ``loaded``'s space, in a few words; None when it can.

    ``loaded`` None (no space in memory yet): only an unreadable preset is refused.
    """
    if info.error:
        return info.error
    if loaded is None:
        return None
    kind = loaded.space.score_kind
    if info.space not in ("any", kind):
        return f"for a {_SPACE_WORDS[info.space]} space"
    if info.start_space:
        return None if info.start_space == loaded.fingerprint else "made from an own start in another space"
    if info.source not in loaded.space.library_names:
        return f"needs {info.source!r}, not in this library"
    return None


def _undo_push(message: str) -> None:
    # A job's result is applied from a timer, outside any operator: push its undo step by hand.
    try:
        bpy.ops.ed.undo_push(message=message)
    except RuntimeError:
        pass


# ------------------------------------------------------------------------------------------------
# Control spaces

_waiters: dict[str, set[str]] = {}  # job key -> materials to bind when it ends


def _acquire_space(material, key: str, label: str, kind: str, work, steps: int | None = None) -> None:
    """Run ``work(job) -> LoadedSpace`` as a job; bind every material that asked for it to the result."""
    _waiters.setdefault(key, set()).add(material.name_full)

    def on_done(job):
        names = _waiters.pop(key, set())
        for name in names:
            target = bpy.data.materials.get(name)
            if target is None:
                continue
            if job.error:
                with live.writing():
                    target.perceptual.status = job.error
            else:
                _bind_result(target, job, kind)
        if names and not job.error:
            _undo_push(label)

    session.start(key, label, work, on_done, steps)


def _bind_result(target, job, kind: str) -> None:
    live.bind_space(target, job.result, kind, str(job.result.path) if kind == 'FILE' else "")


class APPEARANCE_OT_use_builtin_space(MaterialOperator, Operator):
    """Edit with the built-in control space: works offline; its attributes are predicted by a model, \
not rated by people. Built once on first use (under a minute), then cached"""

    bl_idname = "appearance.use_builtin_space"
    bl_label = "Built-in Space"
    bl_options = {'REGISTER', 'UNDO'}

    @material_operator(space=False)
    def execute(self, context, material, _loaded):
        path = session.builtin_space_path()
        loaded = session.cached(path)
        if loaded is not None:
            live.bind_space(material, loaded, 'BUILTIN')
            self.report({'INFO'}, f"Using {loaded.space.label}")
            return {'FINISHED'}

        def work(job):
            from ..core.space.build import load_or_build_default

            job.report("loading the built-in space" if path.is_file()
                       else "building the built-in space (under a minute, only once)")
            # workers=1: no process is forked from Blender's (its threads could hold locks the child needs).
            space = load_or_build_default(path.parent, log=job.log, workers=1, progress=job.progress)
            job.report("preparing the baker")
            return session.add(space, path)

        # 4 log lines: tabulating, scores, fitting, built (see core.space.build.build_default_space).
        _acquire_space(material, "builtin", "Built-in space", 'BUILTIN', work, steps=4)
        self.report({'INFO'}, "Preparing the built-in space in the background")
        return {'FINISHED'}


class APPEARANCE_OT_use_human_space(MaterialOperator, Operator):
    """Edit with the human-rated control space of Serrano et al. 2016: the one built here, else a \
human-rated file you loaded or listed in the preferences, else built from the public data (downloaded \
first, with Preferences > System > Network > Allow Online Access on, unless it is already on this computer)"""

    bl_idname = "appearance.use_human_space"
    bl_label = "Human-Rated Space"
    bl_options = {'REGISTER', 'UNDO'}

    @material_operator(space=False)
    def execute(self, context, material, _loaded):
        from ..core.upstream import store as data

        path = session.human_space_path()
        loaded = session.cached(path)
        if loaded is not None:
            live.bind_space(material, loaded, 'HUMAN')
            self.report({'INFO'}, f"Using {loaded.space.label}")
            return {'FINISHED'}
        if path.is_file():
            _acquire_space(material, "human", "Human-rated space", 'HUMAN', lambda job: session.load(path))
            self.report({'INFO'}, "Loading the human-rated space in the background")
            return {'FINISHED'}
        other = session.human_rated_file()  # e.g. built with `python -m core build-space`, loaded before
        if other is not None:
            loaded = session.cached(other)
            if loaded is not None:
                live.bind_space(material, loaded, 'FILE', str(other))
                self.report({'INFO'}, f"Using {loaded.space.label} from {other.name}")
                return {'FINISHED'}
            _acquire_space(material, "human-file:" + str(other), f"Loading {other.name}", 'FILE',
                           lambda job: session.load(other))
            self.report({'INFO'}, f"Loading the human-rated space from {other.name} in the background")
            return {'FINISHED'}
        root = _local_upstream()
        if root is None and not bpy.app.online_access:
            self.report({'ERROR'}, "The human-rated space needs the public data: turn on "
                        f"{session.ONLINE_ACCESS} to download it, set {data.ENV_VAR} to a folder that holds "
                        f"{' and '.join(DATASETS)}, or load a space built with `python -m core build-space`")
            return {'CANCELLED'}

        def work(job):
            from ..core.space.build import build_human_space

            found = root
            if found is None:
                def progress(done, total, label):
                    job.report(f"downloading {label} ({done >> 20} of {total >> 20} MB)" if total
                               else f"downloading {label}", done / total if total else None)

                found = data.resolve_data_dir(DATASETS, allow_download=True, cache_dir=session.user_dir("upstream"),
                                              progress=progress, cancel=job.cancel)
            # job.progress: the panel's progress bar, and it stops the build when cancelled.
            space = build_human_space(found, log=job.log, progress=job.progress, workers=1)
            job.report("saving the space")
            space.save(path)
            return session.add(space, path)

        # 5 log lines: evaluating, scores, fitting, extending, built (see core.space.build.build_human_space).
        _acquire_space(material, "human", "Human-rated space", 'HUMAN', work, steps=5)
        self.report({'INFO'}, "Getting the human-rated space in the background (press Cancel to stop)")
        return {'FINISHED'}


def _local_upstream() -> Path | None:
    """A data root that already holds the public data (no download), or None."""
    from ..core.upstream import store as data

    for cache_dir in (None, session.user_dir("upstream")):
        try:
            return data.resolve_data_dir(DATASETS, cache_dir=cache_dir)
        except (data.DataNotFoundError, OSError, ValueError):
            if os.environ.get(data.ENV_VAR):
                return None  # an explicit data folder is authoritative (see core.upstream.store)
    return None


class APPEARANCE_OT_load_space(MaterialOperator, Operator):
    """Edit with a control space from a file (.npz written by `python -m core build-space`); the file is \
added to the list of spaces in the add-on's preferences"""

    bl_idname = "appearance.load_space"
    bl_label = "Load Space from File"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File", subtype='FILE_PATH', options={'SKIP_SAVE'},
                             description="The control-space .npz file to edit with")
    filter_glob: StringProperty(default="*.npz", options={'HIDDEN'})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    @material_operator(session.SpaceError, space=False)
    def execute(self, context, material, _loaded):
        path = Path(bpy.path.abspath(self.filepath)) if self.filepath else None
        if path is None or not path.is_file():
            what = "is not a file" if path is not None and path.exists() else "not found"
            self.report({'ERROR'}, f"Control space file {what}: {self.filepath or '(none given)'}; expected "
                        f"{session.SPACE_FILE_EXPECTED}")
            return {'CANCELLED'}
        loaded = session.load(path)
        live.bind_space(material, loaded, 'FILE', self.filepath)
        session.remember(path)
        self.report({'INFO'}, f"Using {loaded.space.label}")
        return {'FINISHED'}


class APPEARANCE_OT_cancel_job(Operator):
    """Stop the running download or build"""

    bl_idname = "appearance.cancel_job"
    bl_label = "Cancel"
    bl_options = {'REGISTER'}

    key: StringProperty(name="Job", default="", options={'SKIP_SAVE'},
                        description="Which job to stop (empty: every running job)")

    def execute(self, context):
        if not session.cancel(self.key or None):
            self.report({'WARNING'}, "Nothing is running")
            return {'CANCELLED'}
        return {'FINISHED'}


# ------------------------------------------------------------------------------------------------
# Starting material, reset, revert

_library_items_cache: dict[str, list] = {}  # Blender needs the enum item strings kept alive


def _library_items(self, context):
    material = active_material(context) if context is not None else None
    loaded = session.cached(session.space_file(material.perceptual)) if material is not None else None
    if loaded is None:
        return [("NONE", "(no control space loaded)", "")]
    items = _library_items_cache.get(loaded.fingerprint)
    if items is None:
        items = [(name, name, f"Start from {name}") for name in loaded.space.library_names]
        _library_items_cache[loaded.fingerprint] = items
    return items


class APPEARANCE_OT_choose_source(MaterialOperator, Operator):
    """Start the edit from a material of the control space's library (type to search)"""

    bl_idname = "appearance.choose_source"
    bl_label = "Starting Material"
    bl_options = {'REGISTER', 'UNDO'}
    bl_property = "source"

    source: EnumProperty(name="Material", items=_library_items,
                         description="The library material to start the edit from")

    def invoke(self, context, event):
        context.window_manager.invoke_search_popup(self)
        return {'RUNNING_MODAL'}

    @material_operator()
    def execute(self, context, material, loaded):
        if self.source not in loaded.space.library_names:
            self.report({'ERROR'}, f"No material {self.source!r} in the library of {loaded.space.label}")
            return {'CANCELLED'}
        live.start_from_library(material, loaded, self.source)
        return {'FINISHED'}


class APPEARANCE_OT_reset(MaterialOperator, Operator):
    """Go back to the starting material: undo every attribute and colour change"""

    bl_idname = "appearance.reset"
    bl_label = "Reset"
    bl_options = {'REGISTER', 'UNDO'}

    @material_operator(KeyError)  # a source missing from the library
    def execute(self, context, material, loaded):
        if not material.perceptual.source:
            self.report({'ERROR'}, "No start chosen yet: start from this material, a library material or a file")
            return {'CANCELLED'}
        if not start.restart(material, loaded):  # a start from the material or a file, else the library
            live.start_from_library(material, loaded, material.perceptual.source)
        return {'FINISHED'}


class APPEARANCE_OT_release_slider(MaterialOperator, Operator):
    """Release this slider: it follows the sliders still set again, instead of holding its value"""

    bl_idname = "appearance.release_slider"
    bl_label = "Release Slider"
    bl_options = {'REGISTER', 'UNDO', 'INTERNAL'}

    attribute: StringProperty(name="Attribute", options={'HIDDEN', 'SKIP_SAVE'},
                              description="Key of the attribute whose slider to release")

    # An attribute the space lacks, a damaged stored state, an edit made in another build of the space.
    @material_operator(ValueError, session.SpaceError)
    def execute(self, context, material, loaded):
        if not live.release(material, loaded, self.attribute):
            self.report({'WARNING'}, f"The {self.attribute} slider is not set: nothing to release")
            return {'CANCELLED'}
        return {'FINISHED'}


class APPEARANCE_OT_revert(MaterialOperator, Operator):
    """Restore the material's original shading (its own nodes were kept); the edit can be applied again"""

    bl_idname = "appearance.revert"
    bl_label = "Revert"
    bl_options = {'REGISTER', 'UNDO'}

    @material_operator(space=False)
    def execute(self, context, material, _loaded):
        original = nodes.previous_surface_node(material)
        if not live.revert(material):
            self.report({'WARNING'}, "This material shows its original shading already")
            return {'CANCELLED'}
        if original is not None and material.node_tree.nodes.get(original) is None:
            self.report({'WARNING'}, f"The edit is removed, but the node that fed the Surface before it, "
                        f"{original!r}, was deleted since: connect a shader to the Material Output's Surface")
            return {'FINISHED'}
        self.report({'INFO'}, "Original shading restored")
        return {'FINISHED'}


class APPEARANCE_OT_apply(MaterialOperator, Operator):
    """Show the edited look on the material again (after Revert)"""

    bl_idname = "appearance.apply"
    bl_label = "Apply"
    bl_options = {'REGISTER', 'UNDO'}

    @material_operator(ValueError, prefix="Could not apply the edit: ")  # e.g. a state the bake cannot fit
    def execute(self, context, material, loaded):
        live.apply_look(material, loaded)
        return {'FINISHED'}


# ------------------------------------------------------------------------------------------------
# Presets and assets


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-") or "preset"


class APPEARANCE_OT_save_preset(MaterialOperator, Operator):
    """Save the edit (starting material, attribute targets, colour, and the result) as a preset"""

    bl_idname = "appearance.save_preset"
    bl_label = "Save Preset"
    bl_options = {'REGISTER'}  # writes a file, changes no Blender data

    name: StringProperty(name="Name", default="My preset",
                         description="Name shown in the presets menu (also names the file)")
    description: StringProperty(name="Description", default="",
                                description="A sentence saying what the preset does (optional)")

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    @material_operator(KeyError, OSError, ValueError, session.SpaceError, prefix="Could not save the preset: ")
    def execute(self, context, material, loaded):
        if not self.name.strip():
            self.report({'ERROR'}, "A preset needs a name")
            return {'CANCELLED'}
        preset = live.preset_from_state(material, loaded, self.name.strip(), self.description)
        path = user_presets_dir() / f"{_slug(self.name)}.json"
        replaced = path.is_file()
        core_presets.save(path, preset)
        self.report({'WARNING'} if replaced else {'INFO'},
                    f"Saved preset to {path}" + (", replacing the preset saved there before" if replaced else ""))
        return {'FINISHED'}


class APPEARANCE_OT_load_preset(MaterialOperator, Operator):
    """Apply a preset to the material (its stored result when made in this space, else its recipe)"""

    bl_idname = "appearance.load_preset"
    bl_label = "Load Preset"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File", subtype='FILE_PATH', options={'SKIP_SAVE'},
                             description="The preset .json file to apply")
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    def invoke(self, context, event):
        if self.filepath:
            return self.execute(context)
        try:
            self.filepath = str(user_presets_dir()) + os.sep
        except OSError:
            self.filepath = str(SHIPPED_PRESETS) + os.sep
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    @material_operator()
    def execute(self, context, material, loaded):
        path = bpy.path.abspath(self.filepath)
        if Path(path).exists() and not Path(path).is_file():  # a FIFO would block the read forever
            self.report({'ERROR'}, f"Preset {path} is not a file (a folder or a pipe); pick a .json preset")
            return {'CANCELLED'}
        try:
            preset = core_presets.load(path, attributes=loaded.space.attributes)
            live.apply_preset(material, loaded, preset)
        except FileNotFoundError:
            self.report({'ERROR'}, f"Preset not found: {path}")
            return {'CANCELLED'}
        except KeyError as exc:  # the source is not in this space's library
            self.report({'ERROR'}, f"Preset {Path(path).name}: {str(exc).strip(chr(34) + chr(39))}")
            return {'CANCELLED'}
        except (core_presets.PresetError, OSError, ValueError) as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Applied preset {preset.name!r}")
        return {'FINISHED'}


class APPEARANCE_OT_save_asset(MaterialOperator, Operator):
    """Mark the material as an asset, with a thumbnail, so it appears in the Asset Browser"""

    bl_idname = "appearance.save_asset"
    bl_label = "Save as Asset"
    bl_options = {'REGISTER', 'UNDO'}

    thumbnail: EnumProperty(
        name="Thumbnail",
        items=(('BLENDER', "Blender Preview", "Blender's own material preview (needs a GPU)"),
               ('CYCLES', "Cycles Render", "Render the material on a sphere under an HDRI with Cycles")),
        default='BLENDER', description="How the asset's thumbnail is made")
    hdri_path: StringProperty(name="HDRI", subtype='FILE_PATH', default="",
                              description="Equirectangular HDRI for the Cycles thumbnail (empty: a bundled one)")

    @material_operator(thumbnail.ThumbnailError, space=False)
    def execute(self, context, material, _loaded):
        pixels = None
        if self.thumbnail == 'CYCLES':  # rendered before anything is marked: a bad HDRI changes nothing
            pixels = thumbnail.render(material, self.hdri_path or None)
        material.asset_mark()
        if pixels is not None:
            thumbnail.set_preview(material, pixels)
        elif not bpy.app.background:  # the preview render needs a GPU context
            material.asset_generate_preview()
        props = material.perceptual
        asset = material.asset_data
        if props.space_kind != 'NONE':
            asset.description = f"Perceptual edit of {props.source} in {props.space_label}"
            for tag in ("perceptual", props.source):
                if tag and tag not in asset.tags:
                    asset.tags.new(tag)
        self.report({'INFO'}, f"{material.name} is now an asset")
        return {'FINISHED'}


def preset_label(path: Path) -> str:
    """The menu label of a preset file: its ``name`` and the kind of space it is for (never raises)."""
    info = preset_info(path)
    return info.name if info.space == "?" else f"{info.name} ({_SPACE_WORDS[info.space]})"


classes = (
    APPEARANCE_OT_use_builtin_space,
    APPEARANCE_OT_use_human_space,
    APPEARANCE_OT_load_space,
    APPEARANCE_OT_cancel_job,
    APPEARANCE_OT_choose_source,
    APPEARANCE_OT_reset,
    APPEARANCE_OT_release_slider,
    APPEARANCE_OT_revert,
    APPEARANCE_OT_apply,
    APPEARANCE_OT_save_preset,
    APPEARANCE_OT_load_preset,
    APPEARANCE_OT_save_asset,
)
