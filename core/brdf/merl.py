"""Reading and writing MERL ``.binary`` BRDF tables (Matusik et al. 2003).

File layout (all little-endian): a 12-byte header of three int32 ``(90, 90, 180)`` (theta_h, theta_d,
phi_d counts), then ``3 * 1458000`` float64: every red sample, then every green, then every blue. Inside
one channel the flat index is ``phi_d + 180 * (theta_d + 90 * theta_h)``. Stored numbers are scaled:
multiplying by :data:`RGB_SCALE` gives reflectance in 1/sr. Negative stored numbers mark samples that
were not measured.

In memory a table is a :class:`MerlTable`: ``values`` of shape ``(90, 90, 180, 3)`` (theta_h index,
theta_d index, phi_d index, linear RGB) in 1/sr, and a boolean ``measured`` of shape ``(90, 90, 180)``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..artifact import atomic_path, open_regular_file
from ..errors import CoreError
from .grid import N_CELLS, SHAPE

#: Stored number times this factor (per R, G, B channel) is reflectance in 1/sr.
RGB_SCALE = np.array([1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0])

HEADER_BYTES = 3 * 4
FILE_BYTES = HEADER_BYTES + 3 * N_CELLS * 8
TABLE_SHAPE = (*SHAPE, 3)
_CHANNELS = "RGB"
_VALID = (
    f"a MERL .binary file is a header of three little-endian int32 {SHAPE} followed by 3 x {N_CELLS} "
    f"little-endian float64 (all R, then all G, then all B), {FILE_BYTES} bytes in all"
)


class MerlFormatError(CoreError, ValueError):
    """A file is not a valid MERL ``.binary`` table; ``path`` names it and ``problem`` says why."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self):  # rebuilt from its own arguments: raised in a forked worker, it comes back whole
        return type(self), (self.path, self.problem)


@dataclass(frozen=True)
class MerlTable:
    """A MERL table in memory.

    ``values``: float64 ``(90, 90, 180, 3)``, indexed (theta_h, theta_d, phi_d, RGB), reflectance in 1/sr;
    0 in every channel of an unmeasured cell, so it is never mistaken for data without looking at the mask.
    ``measured``: bool ``(90, 90, 180)``, False where the file marked any channel of the cell as unmeasured.
    """

    values: np.ndarray
    measured: np.ndarray

    def __post_init__(self):
        _check_arguments(self.values, self.measured)


def name_from_path(path: str | os.PathLike) -> str:
    """Material name of a MERL file: its file stem (``.../alum-bronze.binary`` -> ``alum-bronze``)."""
    return Path(path).stem


def _location(flat: int, shape: tuple[int, ...], channel_axis: int) -> str:
    index = np.unravel_index(flat, shape)
    channel = _CHANNELS[index[channel_axis]]
    th, td, pd = (int(i) for k, i in enumerate(index) if k != channel_axis)
    return f"channel {channel}, theta_h {th}, theta_d {td}, phi_d {pd}"


def read_binary(path: str | os.PathLike) -> MerlTable:
    """Read a MERL ``.binary`` file into a :class:`MerlTable` (values in 1/sr, unmeasured cells masked).

    Raises ``FileNotFoundError`` (a :class:`.artifact.MissingFileError`) if ``path`` does not exist, and
    :class:`MerlFormatError` naming the file and the problem for a folder or FIFO, a wrong header, a
    file size that does not match the header's dimensions, NaN/infinite samples, or samples beyond
    float32 range (they would turn into infinity in every float32 computation downstream). The size is
    checked before any sample is read.
    """
    path = Path(path)

    def error(message: str) -> MerlFormatError:
        return MerlFormatError(path, message.split(": ", 1)[1] if message.startswith(f"{path}: ") else message)

    with open_regular_file(path, "a MERL .binary file", error) as f:
        size = os.fstat(f.fileno()).st_size
        if size == 0:
            raise MerlFormatError(path, f"empty file (0 bytes); {_VALID}")
        if size < HEADER_BYTES:
            raise MerlFormatError(path, f"{size} bytes, too short for the {HEADER_BYTES}-byte header; {_VALID}")
        header = np.frombuffer(_read_exactly(f, HEADER_BYTES, path), dtype="<i4")
        dims = tuple(int(d) for d in header)
        if dims != SHAPE:
            # A byte-swapped header is the one mistake worth naming: the samples would be garbage too.
            swapped = tuple(int(d) for d in header.byteswap())
            hint = " (it looks big-endian)" if swapped == SHAPE else ""
            raise MerlFormatError(path, f"header gives dimensions {dims}{hint}, expected {SHAPE}; {_VALID}")
        if size != FILE_BYTES:
            kind = "truncated" if size < FILE_BYTES else "trailing bytes"
            raise MerlFormatError(
                path,
                f"{kind}: expected {FILE_BYTES} bytes, found {size} ({abs(size - FILE_BYTES)} "
                f"{'missing' if size < FILE_BYTES else 'extra'}); {_VALID}",
            )
        try:
            raw = np.frombuffer(_read_exactly(f, 3 * N_CELLS * 8, path), dtype="<f8")
        except MemoryError:
            raise MerlFormatError(path, f"the {FILE_BYTES}-byte table does not fit in memory") from None
    planes = raw.reshape(3, *SHAPE)
    bad = ~np.isfinite(planes)
    if bad.any():
        first = _location(int(np.flatnonzero(bad)[0]), planes.shape, channel_axis=0)
        raise MerlFormatError(path, f"{int(bad.sum())} NaN or infinite samples, the first at {first}")
    huge = planes * RGB_SCALE[:, None, None, None] > _FLOAT32_MAX  # negative numbers only mark "unmeasured"
    if huge.any():
        first = _location(int(np.flatnonzero(huge)[0]), planes.shape, channel_axis=0)
        raise MerlFormatError(path, f"{int(huge.sum())} samples beyond float32 range, the first at {first}")
    measured = ~(planes < 0).any(axis=0)
    # Multiply in C order so the result is (theta_h, theta_d, phi_d, RGB) contiguous, not channel planes.
    values = np.multiply(np.moveaxis(planes, 0, -1), RGB_SCALE, order="C")
    values[~measured] = 0.0
    return MerlTable(values, measured)


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _read_exactly(f, n: int, path: Path) -> bytes:
    """``n`` bytes from ``f``; a file that shrank since its size was checked is reported as truncated."""
    data = f.read(n)
    if len(data) != n:
        raise MerlFormatError(path, f"truncated while reading: got {len(data)} of {n} bytes")
    return data


def _check_arguments(values: np.ndarray, measured: np.ndarray) -> None:
    for name, array, shape, kinds in (
        ("values", values, TABLE_SHAPE, "fiu"),
        ("measured", measured, SHAPE, "b"),
    ):
        if not isinstance(array, np.ndarray) or array.shape != shape or array.dtype.kind not in kinds:
            got = f"shape {array.shape}, dtype {array.dtype}" if isinstance(array, np.ndarray) else type(array).__name__
            want = "bool" if kinds == "b" else "real"
            raise ValueError(f"{name} must be a {want} array of shape {shape}, got {got}")


def write_binary(path: str | os.PathLike, values: np.ndarray, measured: np.ndarray | None = None) -> None:
    """Write a MERL ``.binary`` file atomically (a failed write leaves any previous file intact).

    ``values``: real array ``(90, 90, 180, 3)`` (theta_h, theta_d, phi_d, RGB) of reflectance in 1/sr.
    ``measured``: optional bool ``(90, 90, 180)``, default all True; unmeasured cells are written as
    stored -1 in every channel and their ``values`` are ignored. Measured cells must be finite and
    non-negative (a negative number would read back as unmeasured). Tables returned by
    :func:`read_binary` round-trip bit-exactly. Raises ``ValueError`` naming the offending argument.
    """
    values = np.asarray(values)
    measured = np.ones(SHAPE, dtype=bool) if measured is None else np.asarray(measured)
    _check_arguments(values, measured)
    values = values.astype(np.float64, copy=False)
    cells = values[measured]
    for problem, bad in (("NaN or infinite", ~np.isfinite(cells)), ("negative", cells < 0)):
        if bad.any():
            flat = np.flatnonzero(measured)[np.flatnonzero(bad.any(axis=1))[0]]
            th, td, pd = np.unravel_index(flat, SHAPE)
            raise ValueError(
                f"values has {int(bad.sum())} {problem} entries in measured cells, the first at theta_h {th}, "
                f"theta_d {td}, phi_d {pd}; pass measured=False there to mark them unmeasured"
            )
    with np.errstate(over="ignore"):  # overflow is reported just below, with a message that says why
        stored = values / RGB_SCALE
    if not np.isfinite(stored[measured]).all():
        raise ValueError("values has entries too large to store after MERL scaling (x 1500 / channel factor)")
    stored[~measured] = -1.0
    planes = np.ascontiguousarray(np.moveaxis(stored, -1, 0), dtype="<f8")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(np.array(SHAPE, dtype="<i4").tobytes())
        f.write(planes.tobytes())
