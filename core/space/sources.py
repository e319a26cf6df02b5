"""What a user points the tools at: a saved space file, or a measured / neural BRDF file to project.

Shared by the command line and the add-on, so both accept the same files and refuse the same ones in
the same words (every error is a :class:`~core.errors.CoreError`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..artifact import ArtifactError, kind_words, peek_kind, rebuild_hint, require_regular_file
from ..errors import CoreError, UsageError


def load_space(path):
    """A PC basis (:class:`~core.space.pca.PCSpace`) or a whole control space, whichever ``path`` holds.

    Raises :class:`~core.artifact.ArtifactError` naming the file and the problem (missing, a folder or
    FIFO, not a file this project wrote, damaged).
    """
    from .control import KIND as SPACE_KIND
    from .control import ControlSpace
    from .pca import KIND as PC_KIND
    from .pca import PCSpace

    # Before any open: a FIFO would block the read forever, and a folder is not "no such file".
    require_regular_file(path, "a basis (build-basis) or a control space (build-space, build-default), a .npz file",
                         ArtifactError)
    kind = peek_kind(path)
    if kind == SPACE_KIND:
        return ControlSpace.load(path)
    try:
        return PCSpace.load(path)
    except ArtifactError as exc:
        if kind is not None:  # a readable header of another kind: the basis loader's message is right
            raise
        suffix = Path(path).suffix.lower()
        if suffix != ".npz":  # not meant as one: say what it is instead of asking to rebuild it
            raise ArtifactError(f"{path}: {f'a {suffix} file' if suffix else 'a file without a suffix'}, not a basis "
                                "or a control space; give a .npz file from build-basis, build-space or "
                                "build-default") from None
        # Damaged or foreign: either kind would do here, so the message's hint asks for either.
        basis, either = kind_words(PC_KIND), f"{kind_words(PC_KIND)} or {kind_words(SPACE_KIND)}"
        hint = rebuild_hint(PC_KIND)
        raise ArtifactError(str(exc).replace(hint, hint.replace(basis, either))) from None


def project_file(basis, path: Path) -> np.ndarray:
    """Coefficients (K, 3) in ``basis`` (a :class:`~core.space.pca.PCSpace`) of a MERL ``.binary`` or neural ``.h5`` file.

    A MERL file's unmeasured cells are left out of the fit. Raises a :class:`~core.errors.CoreError` for
    an unsupported, missing or unreadable file, and for one that reflects no light at the basis' cells
    (every known sample 0: its projection would be a material no library holds, far outside the hull).
    """
    from ..brdf import merl
    from ..brdf import neural as nbrdf
    from ..brdf.grid import merl_grid

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".binary", ".h5"):
        what = "a folder" if path.is_dir() else f"unsupported file type {suffix!r}" if suffix else "no file type"
        raise UsageError(f"{path}: {what}; expected a MERL .binary or a neural .h5 file")
    try:
        if suffix == ".binary":
            table = merl.read_binary(path)
            known = table.measured.reshape(-1)[basis.cells_]
            values = basis.cell_values(table.values)
        else:
            g = merl_grid()
            values = nbrdf.load(path).evaluate_half_diff(g.half[basis.cells_], g.diff[basis.cells_])
            known = np.ones(len(values), dtype=bool)
        if not np.any(values[known] > 0.0):
            what = "no cell the basis uses is measured" if not known.any() else "every sample is 0"
            raise UsageError(f"{path}: reflects no light ({what}); a material to start from needs some reflectance")
        return basis.project(values, known=known)
    except CoreError:
        raise
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: {exc}" if str(path) not in str(exc) else str(exc)) from exc
