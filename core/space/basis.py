"""Building the principal-component space from data sources, and checking it against the paper.

The reference basis is learned from the 100 neural MERL reconstructions (``merl_nbrdf``), evaluated at
the basis cells of the MERL grid. Its agreement with the paper is measured on the MERL materials that
have published coordinates: the affine R^2 of our L against theirs, per component.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..brdf import neural as nbrdf
from ..brdf.grid import merl_grid
from .pca import MAX_ANGLE_DEG, PCSpace, StreamedFit, basis_cells
from ..upstream.published import affine_fit, best_axis_signs, load_published_L, merl_name

Progress = Callable[[int, int, str], None]


def evaluate_nbrdf_folder(folder: str | Path, cells: np.ndarray, progress: Progress | None = None):
    """Evaluate every neural reconstruction of ``folder`` at the MERL cells ``cells``.

    Returns ``(names, values)`` with values (n, len(cells), 3) float32 in 1/sr, materials sorted by name.
    ``progress(done, total, name)`` is called after each material.
    """
    files = nbrdf.list_materials(folder)
    g = merl_grid()
    half, diff = g.half[cells], g.diff[cells]
    values = np.empty((len(files), len(cells), 3), dtype=np.float32)
    for i, path in enumerate(files):
        values[i] = nbrdf.load(path).evaluate_half_diff(half, diff)
        if progress:
            progress(i + 1, len(files), path.stem)
    return [p.stem for p in files], values


#: Alignment of direct I/O: buffers, offsets and lengths in multiples of it (a page; every Linux block size divides it).
DIRECT_ALIGNMENT = 4096


def _aligned_bytes(nbytes: int) -> np.ndarray:
    """A uint8 array of ``nbytes`` whose data starts on a :data:`DIRECT_ALIGNMENT` boundary."""
    raw = np.empty(nbytes + DIRECT_ALIGNMENT, dtype=np.uint8)
    start = -raw.ctypes.data % DIRECT_ALIGNMENT
    return raw[start : start + nbytes]


def _bytes_of(array: np.ndarray) -> np.ndarray:
    """The bytes of the C-contiguous ``array`` as a flat uint8 view (``memoryview.cast`` refuses empty arrays)."""
    return array.reshape(-1).view(np.uint8)


def _padded(nbytes: int) -> int:
    return -(-nbytes // DIRECT_ALIGNMENT) * DIRECT_ALIGNMENT


def _direct_file(directory: str | Path | None) -> int | None:
    """An unnamed temporary file opened for direct I/O (Linux: ``O_TMPFILE | O_DIRECT``), or None where the
    system or the file system has none (then the store writes through the file cache)."""
    if not (hasattr(os, "O_TMPFILE") and hasattr(os, "O_DIRECT")):
        return None
    try:
        fd = os.open(str(directory or tempfile.gettempdir()), os.O_RDWR | os.O_TMPFILE | os.O_DIRECT, 0o600)
    except OSError:
        return None
    try:  # some file systems take the flag and refuse the transfers: try one block
        probe = _aligned_bytes(DIRECT_ALIGNMENT)
        if os.pwrite(fd, probe, 0) != DIRECT_ALIGNMENT or os.preadv(fd, [probe], 0) != DIRECT_ALIGNMENT:
            raise OSError("short transfer")
    except OSError:
        os.close(fd)
        return None
    return fd


def _transfer(move, fd: int, data: np.ndarray, offset: int, what: str) -> int:
    """``move(fd, view, offset)`` (os.pwrite, or a preadv) until all of ``data`` moved; its size.

    Linux moves at most 0x7ffff000 bytes (a multiple of the alignment) per call, so larger entries take
    several calls; a call that moves nothing (the end of the file, or a full disk) is an ``OSError``.
    """
    view, done = memoryview(data), 0
    while done < len(view):
        moved = move(fd, view[done:], offset + done)
        if moved <= 0:
            raise OSError(f"could not {what} the temporary file of the streamed build: {done} of {len(view)} bytes "
                          f"at offset {offset}")
        done += moved
    return done


class ChunkStore:
    """float32 chunks kept between passes in an unnamed temporary file, not in memory.

    Where the system allows it (Linux), the file is written and read with direct I/O, around the
    file cache: a buffered write of the 1.3 GB a build keeps cost 2.7 s of CPU in the kernel on the
    reference machine, a direct one 0.04 s (its 0.8 s of transfer run beside the computation), plus
    0.3 s for copying chunks that do not start on a 4 KiB boundary (most: numpy's large arrays start
    16 bytes into a page) into an aligned buffer; on a disk, the kept chunks then take no memory (on a
    tmpfs, which takes direct I/O from Linux 6.6, they take its RAM either way). Elsewhere the chunks
    go through the file cache, which counts against no process's resident memory either. The file has no name on disk and vanishes
    when closed or when the process dies. An entry is one array or a tuple of them; :meth:`read`
    gives it back as it was appended.

    Each entry is written on a thread of its own while the caller goes on (file writes release the
    GIL), at most one entry behind :meth:`append`: an array appended must not be changed afterwards.
    A failed write raises its ``OSError`` from the next :meth:`append`, :meth:`flush` or :meth:`read`.
    """

    def __init__(self, directory: str | Path | None = None):
        self._fd = _direct_file(directory)
        self._file = tempfile.TemporaryFile(dir=directory) if self._fd is None else None
        self._lock = threading.Lock()  # one seek-and-transfer at a time on the shared file position
        self._size = 0
        self._entries: list[tuple[bool, list[tuple[int, tuple[int, ...]]]]] = []
        self._writer = ThreadPoolExecutor(max_workers=1)
        self._pending: Future | None = None
        self._staging: np.ndarray | None = None  # the writer's aligned buffer for direct writes
        self._closed = False

    def append(self, entry: np.ndarray | tuple[np.ndarray, ...]) -> None:
        single = not isinstance(entry, tuple)
        arrays = [np.ascontiguousarray(array, dtype=np.float32) for array in ((entry,) if single else entry)]
        spans = []
        for array in arrays:
            spans.append((self._size, array.shape))
            self._size += array.nbytes if self._fd is None else _padded(array.nbytes)
        self.flush()  # the previous entry: at most one waits in memory, and its error surfaces here
        self._pending = self._writer.submit(self._write, arrays, [offset for offset, _ in spans])
        self._entries.append((single, spans))

    def _write(self, arrays: list[np.ndarray], offsets: list[int]) -> None:
        if self._fd is None:
            with self._lock:
                self._file.seek(offsets[0])
                for array in arrays:
                    self._file.write(_bytes_of(array))
                self._file.flush()
            return
        for array, offset in zip(arrays, offsets):
            data = _bytes_of(array)
            size = _padded(len(data))
            if size != len(data) or array.ctypes.data % DIRECT_ALIGNMENT:
                if self._staging is None or len(self._staging) < size:
                    self._staging = _aligned_bytes(size)
                self._staging[: len(data)] = data
                data = self._staging[:size]
            _transfer(os.pwrite, self._fd, data, offset, "write to")

    def flush(self) -> None:
        """Wait until every appended entry is in the file; raises the ``OSError`` of a failed write."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def read(self, index: int) -> np.ndarray | tuple[np.ndarray, ...]:
        self.flush()
        single, spans = self._entries[index]
        arrays = []
        for offset, shape in spans:
            nbytes = int(np.prod(shape, dtype=np.int64)) * 4
            if self._fd is None:
                buffer = np.empty(nbytes, dtype=np.uint8)
                with self._lock:
                    self._file.seek(offset)
                    if self._file.readinto(memoryview(buffer)) != nbytes:
                        raise OSError("the temporary file of the streamed build was truncated")
            else:  # a truncated file ends the transfer early: an OSError
                buffer = _aligned_bytes(_padded(nbytes))
                _transfer(lambda fd, view, at: os.preadv(fd, [view], at), self._fd, buffer, offset, "read from")
            arrays.append(buffer[:nbytes].view(np.float32).reshape(shape))
        return arrays[0] if single else tuple(arrays)

    def close(self) -> None:
        """Wait for the last write and drop the file; closing a closed store does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self.flush()
        except OSError:  # closing anyway: nothing will be read back
            pass
        if self._fd is None:
            self._writer.shutdown()
            self._file.close()
            return
        fd, self._fd = self._fd, -1  # never a valid descriptor again
        # The file system takes about a second to free the 1.3 GB of blocks a direct-I/O build wrote
        # (the file cache's were never written): closed on the writer's thread while the build goes
        # on, which the interpreter joins before it exits.
        self._writer.submit(os.close, fd)
        self._writer.shutdown(wait=False)


def one_blas_thread():
    """A context in which BLAS runs on one thread: the streamed builds keep both cores busy with two
    threads of their own, and BLAS threads on top would only contend (and spin) for the same cores."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # a scikit-learn dependency, but the builds work (more slowly) without it
        return contextlib.nullcontext()
    return threadpool_limits(1, user_api="blas")


def _prefetched(items, produce):
    """``(i, produce(item))`` for each of ``items``, the next one produced in a second thread meanwhile.

    numpy releases the GIL in its loops and matrix products, so while the caller works on one
    chunk the next is evaluated on the other core. Results come in order, whatever the timing.
    """
    items = list(items)
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(produce, items[0]) if items else None
        for i in range(len(items)):
            result = pending.result()
            if i + 1 < len(items):
                pending = pool.submit(produce, items[i + 1])
            yield i, result


class StreamedValues:
    """BRDF values of ``n`` materials produced chunk by chunk of cells, for several passes over the chunks.

    ``evaluate_part(rows, part)`` returns the values (len(part), m, 3) float32 of the materials
    ``part`` (a slice of range(n)) at the cells ``rows`` (a slice of the cells); with ``split`` the
    materials of a chunk are evaluated in two halves on two threads, for evaluations that release
    the GIL most of the time (the networks' matrix products; the analytic lobes' many small numpy
    operations ran slower in two threads than in one). ``first_pass(chunks)`` evaluates each chunk in
    turn (the next one while the caller works on the current) and yields ``(index, values)``;
    ``again(chunks)`` yields the same arrays later, read back from a :class:`ChunkStore` (or
    evaluated again when ``scratch`` is False or no temporary file can be written). Use as a
    context manager, or call :meth:`close`.

    ``first_pass(chunks, work, redo)`` keeps other arrays than the values: ``work(index, values)``
    runs on each chunk before it is yielded and returns the tuple of float32 arrays that ``again``
    yields for it instead; ``redo(index, values)`` returns the same tuple from the values evaluated
    again (used when nothing could be kept).
    """

    def __init__(self, evaluate_part: Callable[[slice, slice], np.ndarray], n: int, scratch: bool = True,
                 split: bool = True):
        self.evaluate_part = evaluate_part
        self.n = int(n)
        self._scratch = scratch
        self._store: ChunkStore | None = None
        self._redo: Callable[[int, np.ndarray], tuple] | None = None
        self._pool = ThreadPoolExecutor(max_workers=2) if split else None

    def evaluate(self, rows: slice) -> np.ndarray:
        """Values (n, m, 3) float32 of every material at the cells ``rows``."""
        if self._pool is None:
            return np.asarray(self.evaluate_part(rows, slice(0, self.n)), dtype=np.float32)
        out = np.empty((self.n, rows.stop - rows.start, 3), dtype=np.float32)
        half = (self.n + 1) // 2

        def part(sl):
            out[sl] = self.evaluate_part(rows, sl)

        for _ in self._pool.map(part, (slice(0, half), slice(half, self.n))):
            pass
        return out

    def first_pass(self, chunks, work=None, redo=None):
        if (work is None) != (redo is None):
            raise ValueError("first_pass needs both work and redo, or neither")
        self._drop_store()
        self._redo = redo
        if self._scratch:
            try:
                self._store = ChunkStore()
            except OSError:  # no writable temporary folder: evaluate again in later passes
                self._store = None
        for i, values in _prefetched(chunks, self.evaluate):
            self._keep(values if work is None else tuple(work(i, values)))
            yield i, values

    def _keep(self, entry) -> None:
        if self._store is not None:
            try:
                self._store.append(entry)
            except OSError:  # e.g. the disk is full: drop the store, evaluate again later
                self._drop_store()

    def again(self, chunks):
        if self._store is not None:
            try:
                self._store.flush()  # the last chunk's write, still on the store's thread
            except OSError:  # e.g. the disk filled up: evaluate again instead
                self._drop_store()
        store, redo = self._store, self._redo
        if store is not None:
            yield from _prefetched(range(len(chunks)), store.read)
        elif redo is None:
            yield from _prefetched(chunks, self.evaluate)
        else:
            for i, values in _prefetched(chunks, self.evaluate):
                yield i, tuple(redo(i, values))

    def close(self) -> None:
        self._drop_store()
        if self._pool is not None:
            self._pool.shutdown()

    def _drop_store(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class NbrdfCells(StreamedValues):
    """The neural reconstructions of a ``merl_nbrdf`` folder, evaluated chunk by chunk at the MERL ``cells``.

    Values are float32 in 1/sr, materials sorted by name (``names``); see :class:`StreamedValues`.
    """

    def __init__(self, folder: str | Path, cells: np.ndarray, scratch: bool = True):
        files = nbrdf.list_materials(folder)
        self.names = [p.stem for p in files]
        self.networks = [nbrdf.load(p) for p in files]
        g = merl_grid()
        # evaluate_half_diff casts its inputs to float32 anyway: keep them so (half the memory).
        self.half = g.half[cells].astype(np.float32)
        self.diff = g.diff[cells].astype(np.float32)
        super().__init__(self._evaluate_part, len(self.networks), scratch)

    def _evaluate_part(self, rows: slice, part: slice) -> np.ndarray:
        half, diff = self.half[rows], self.diff[rows]
        networks = self.networks[part]
        out = np.empty((len(networks), len(half), 3), dtype=np.float32)
        for i, network in enumerate(networks):
            out[i] = network.evaluate_half_diff(half, diff)
        return out


def fit_streamed(source: StreamedValues, fit: StreamedFit, names, provenance, progress=None, share=(0.0, 1.0),
                 keep=None):
    """Pass 1 of ``fit`` over ``source`` and :meth:`StreamedFit.solve`; ``progress(fraction, message)`` per chunk.

    Returns the basis with its components still to fill (pass 2 is the caller's, which may do more
    work per chunk, e.g. the library extension). ``source.again`` then yields each chunk's values,
    or, with ``keep``, the tuple ``keep(values, centred)`` of float32 arrays (``centred``, the
    chunk's block for :meth:`StreamedFit.add_centred`, spares pass 2 the mapping of the values).
    """
    lo, hi = share

    def work(i, values):
        return keep(values, fit.add(values, i))

    def redo(i, values):
        return keep(values, fit.centred(values, i))

    passes = source.first_pass(fit.chunks) if keep is None else source.first_pass(fit.chunks, work, redo)
    for i, values in passes:
        if keep is None:
            fit.add(values, i)
        if progress:
            progress(lo + (hi - lo) * (i + 1) / len(fit.chunks),
                     f"evaluated {fit.n} BRDFs at {fit.chunks[i].stop} of {len(fit.cells)} cells")
    return fit.solve(names=names, provenance=provenance)


def build_from_nbrdf(
    folder: str | Path,
    n_components: int = 5,
    max_angle_deg: float = MAX_ANGLE_DEG,
    progress: Progress | None = None,
) -> PCSpace:
    """Learn the PC space from the neural MERL reconstructions in ``folder`` (a ``merl_nbrdf`` directory).

    Streamed (:class:`core.space.pca.StreamedFit`): the networks are evaluated chunk by chunk of cells and
    never held at all cells at once. ``progress(done, total, label)`` is called after each chunk of
    each of the two passes (``total`` counts both).
    """
    start = time.perf_counter()
    cells = basis_cells(max_angle_deg=max_angle_deg)
    source = NbrdfCells(folder, cells)
    fit = StreamedFit(cells, len(source.names), n_components=n_components)
    total = 2 * len(fit.chunks)

    def step(fraction, message):
        if progress:
            progress(round(fraction * total), total, message)

    with one_blas_thread():
        try:
            space = fit_streamed(source, fit, source.names, {}, step, share=(0.0, 0.5),
                                 keep=lambda values, centred: (centred,))
            for i, (centred,) in source.again(fit.chunks):
                fit.add_centred(centred, i)
                step(0.5 + 0.5 * (i + 1) / len(fit.chunks), "components")
        finally:
            source.close()
    space.provenance_ = {
        "source": "merl_nbrdf (Sztrajman et al. 2021, neural reconstructions of the MERL BRDFs)",
        "n_materials": len(source.names),
        "max_angle_deg": max_angle_deg,
        "seconds": round(time.perf_counter() - start, 1),
    }
    return space


@dataclass(frozen=True)
class Agreement:
    """Affine agreement of our L coordinates with the published ones over shared MERL materials."""

    materials: tuple[str, ...]
    r2: np.ndarray  # (5,) affine R^2 per component
    slope: np.ndarray  # (5,)
    intercept: np.ndarray  # (5,)
    best_signs: np.ndarray  # (5,) axis signs that would maximise R^2 (all +1 when the basis is oriented)
    ours: np.ndarray  # (n, 5) our L
    theirs: np.ndarray  # (n, 5) published L


def agreement(space: PCSpace, serrano_dir: str | Path) -> Agreement:
    """Compare the L coordinates of the space's training materials with those published by the authors."""
    published = load_published_L(serrano_dir)
    by_merl = {merl_name(k): v for k, v in published.items() if merl_name(k)}
    shared = [i for i, n in enumerate(space.training_names_) if n in by_merl]
    if len(shared) < 10:
        raise ValueError(f"only {len(shared)} training materials have published coordinates; need MERL names")
    coefficients = space.training_coefficients_[shared, :5]
    theirs = np.array([by_merl[space.training_names_[i]] for i in shared])
    ours = space.to_lab(coefficients)[..., 0]
    slope, intercept, r2 = affine_fit(ours, theirs)
    signs, _ = best_axis_signs(coefficients, theirs)
    names = tuple(space.training_names_[i] for i in shared)
    return Agreement(names, r2, slope, intercept, signs, ours, theirs)
