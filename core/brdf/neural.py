"""Neural reconstructions of the MERL BRDFs (Sztrajman et al. 2021), evaluated with numpy.

Each material is a tiny MLP, Dense(6->21, ReLU) -> Dense(21->21, ReLU) -> Dense(21->3), followed by
exp(x) - 1. Its input is the half vector (phi_h = 0) and the difference vector in the half-vector frame,
both unit vectors; its output is linear RGB reflectance in 1/sr with MERL's channel scaling already
applied. Weights come from the Keras ``.h5`` files with h5py; no deep-learning framework is needed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..artifact import ArtifactError, MissingFileError, one_line, open_regular_file
from .grid import SHAPE, merl_grid

_LAYERS = ("dense_1", "dense_2", "dense_3")
_SHAPES = ((6, 21), (21, 21), (21, 3))


class NbrdfFormatError(ArtifactError):
    """An ``.h5`` file is not a neural MERL reconstruction of the expected architecture."""


@dataclass(frozen=True)
class NeuralBRDF:
    """Weights of one neural MERL reconstruction: ``kernels[i]`` is (in, out), ``biases[i]`` is (out,)."""

    name: str
    kernels: tuple[np.ndarray, np.ndarray, np.ndarray]
    biases: tuple[np.ndarray, np.ndarray, np.ndarray]

    def evaluate_half_diff(self, half: np.ndarray, diff: np.ndarray, chunk: int = 1 << 18) -> np.ndarray:
        """BRDF (N, 3) in 1/sr at unit half vectors ``half`` (N, 3) and difference vectors ``diff`` (N, 3).

        Evaluated in float32 (the networks' own precision) in chunks to bound memory.
        """
        n = len(half)
        out = np.empty((n, 3), dtype=np.float32)
        (k1, k2, k3), (b1, b2, b3) = self.kernels, self.biases
        for start in range(0, n, chunk):
            stop = min(start + chunk, n)
            # The first layer is split over the two input halves to avoid concatenating (N, 6).
            x = half[start:stop].astype(np.float32, copy=False) @ k1[:3]
            x += diff[start:stop].astype(np.float32, copy=False) @ k1[3:]
            x += b1
            np.maximum(x, 0.0, out=x)
            x = x @ k2
            x += b2
            np.maximum(x, 0.0, out=x)
            y = x @ k3
            y += b3
            np.expm1(y, out=out[start:stop])
        return out

    def tabulate(self) -> np.ndarray:
        """The BRDF at every MERL cell (grid.cell_angles), shape (90, 90, 180, 3), float32, 1/sr.

        Cells whose incident or outgoing direction lies below the horizon hold whatever the network
        extrapolates there; mask them with ``grid.merl_grid().cos_product > 0`` where it matters.
        """
        g = merl_grid()
        return self.evaluate_half_diff(g.half, g.diff).reshape(*SHAPE, 3)


def load(path: str | Path) -> NeuralBRDF:
    """Read the weights of one neural reconstruction from its Keras ``.h5`` file.

    Each dataset's shape and dtype are checked before it is read, and every weight must be finite and
    within float32 range (the networks' precision). Raises :class:`NbrdfFormatError` naming the file and
    the missing, misshapen or damaged dataset; a missing file is also a ``FileNotFoundError``.
    """
    import h5py  # Imported here: h5py is only needed when reading upstream files.

    path = Path(path)
    what = "a neural BRDF (.h5) file"
    kernels, biases = [], []
    try:
        # h5py reads through the Python file object: the open is non-blocking and regular-file checked.
        with open_regular_file(path, what, NbrdfFormatError) as raw, h5py.File(raw, "r") as f:
            for layer, shape in zip(_LAYERS, _SHAPES):
                for key, expected, store in (("kernel:0", shape, kernels), ("bias:0", shape[1:], biases)):
                    store.append(_dataset(f, f"{layer}/{layer}/{key}", expected, path))
    except ArtifactError:  # ours, the missing-file one included (it is also an OSError)
        raise
    except (OSError, KeyError, RuntimeError, ValueError, TypeError) as exc:
        # h5py raises all of these on damaged files (a bad superblock, a broken B-tree, a truncated chunk).
        raise NbrdfFormatError(f"{path}: not a readable HDF5 file ({one_line(exc)[:200]}); {_REFETCH}") from None
    except MemoryError:
        raise NbrdfFormatError(f"{path}: does not fit in memory; {_REFETCH}") from None
    return NeuralBRDF(path.stem, tuple(kernels), tuple(biases))


_REFETCH = "download the neural BRDFs again (see README, 'python -m core fetch-data')"


def _dataset(f, name: str, expected: tuple, path: Path) -> np.ndarray:
    """The float32 weights of dataset ``name``, its shape and dtype checked before its bytes are read."""
    import h5py

    node = f.get(name)
    if node is None:
        raise NbrdfFormatError(f"{path}: dataset {name!r} is missing; not a MERL nbrdf file")
    if not isinstance(node, h5py.Dataset):
        raise NbrdfFormatError(f"{path}: {name!r} is a {type(node).__name__}, not a dataset; not a MERL nbrdf file")
    if node.shape != expected:
        raise NbrdfFormatError(f"{path}: {name!r} has shape {node.shape}, expected {expected}")
    if node.dtype.kind != "f":
        raise NbrdfFormatError(f"{path}: {name!r} has dtype {node.dtype}, expected floating-point weights")
    array = np.asarray(node[()], dtype=np.float64)
    # Values beyond float32 would become infinity in the float32 networks; NaN and infinity are never weights.
    if not np.all(np.isfinite(array)) or np.any(np.abs(array) > np.finfo(np.float32).max):
        raise NbrdfFormatError(f"{path}: {name!r} contains NaN, infinity or values beyond float32 range; {_REFETCH}")
    return array.astype(np.float32)


def list_materials(folder: str | Path) -> list[Path]:
    """The ``.h5`` files of a ``merl_nbrdf`` folder, sorted by name (the order every basis build uses)."""
    files = sorted(Path(folder).glob("*.h5"))
    if not files:
        raise MissingFileError(f"{folder}: contains no neural BRDF (.h5) files; download them with "
                               "'python -m core fetch-data' (see README)")
    return files
