"""Pass 2 of the streamed fit from the centred blocks pass 1 kept (issue #15 item 1), not from the values."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def small_library():
    """12 analytic materials at every 50th basis cell (~21,000 cells)."""
    from core.brdf.library import evaluate_at_cells, procedural_library
    from core.space.pca import basis_cells

    cells = basis_cells()[::50]
    return cells, evaluate_at_cells(procedural_library(2016, n_per_family=2)[:12], cells)


def _components(cells, values, keep, scratch):
    from core.space.basis import StreamedValues, fit_streamed
    from core.space.pca import StreamedFit

    fit = StreamedFit(cells, len(values), chunk=3000)
    with StreamedValues(lambda rows, part: values[part, rows], len(values), scratch=scratch) as source:
        space = fit_streamed(source, fit, (), {}, keep=keep)
        for i, kept in source.again(fit.chunks):
            if keep is None:
                fit.add_components(kept, i)
            else:
                centred, sparse = kept
                np.testing.assert_array_equal(sparse, values[:, fit.chunks[i]][:, ::8])
                fit.add_centred(centred, i)
    return space.components_


@pytest.mark.parametrize("scratch", [True, False])
def test_components_from_kept_blocks_are_those_from_the_values(small_library, scratch):
    # The block pass 1 keeps is the one pass 2 would map again from the values: the same float32
    # operations, so the components are equal bit for bit, kept in the temporary file or, without one,
    # mapped again from values evaluated again.
    cells, values = small_library
    reference = _components(cells, values, None, True)
    kept = _components(cells, values, lambda v, centred: (centred, v[:, ::8]), scratch)
    assert np.any(reference != 0)
    np.testing.assert_array_equal(kept, reference)


def test_add_centred_refuses_a_block_of_another_shape(small_library):
    from core.space.pca import StreamedFit

    cells, values = small_library
    fit = StreamedFit(cells, len(values), chunk=3000)
    blocks = [fit.add(values[:, rows], i) for i, rows in enumerate(fit.chunks)]
    fit.solve()
    with pytest.raises(ValueError, match="float32 of shape"):
        fit.add_centred(blocks[0][:, :-3], 0)
    with pytest.raises(ValueError, match="float32 of shape"):
        fit.add_centred(blocks[0].astype(np.float64), 0)


def _direct_or_buffered(direct, folder, monkeypatch):
    """Make the next ChunkStore in ``folder`` use direct I/O (or skip where it has none), or the file cache."""
    import os

    from core.space import basis as basis_module

    if not direct:
        monkeypatch.setattr(basis_module, "_direct_file", lambda directory: None)
        return
    fd = basis_module._direct_file(folder)
    if fd is None:
        pytest.skip(f"no direct I/O on this system or in {folder}'s file system")
    os.close(fd)


@pytest.mark.parametrize("direct", [True, False])
def test_chunk_store_keeps_empty_entries_and_closes_twice(direct, tmp_path, monkeypatch):
    # An entry may hold no values (a chunk of no cells, no materials): it comes back empty, with its
    # shape, and the entries around it intact. Closing again does nothing (with direct I/O the first
    # close hands the descriptor to the writer thread, which then stops).
    from core.space.basis import ChunkStore

    _direct_or_buffered(direct, tmp_path, monkeypatch)
    rng = np.random.default_rng(5)
    entries = [rng.random((3, 11, 3), dtype=np.float32), np.zeros((0, 11, 3), dtype=np.float32),
               (np.zeros((4, 0), dtype=np.float32), rng.random((2, 5), dtype=np.float32)),
               rng.random((5, 3), dtype=np.float32)]
    store = ChunkStore(tmp_path)
    assert (store._fd is not None) == direct
    for entry in entries:
        store.append(entry)
    assert store.read(1).shape == (0, 11, 3)
    empty, after = store.read(2)
    assert empty.shape == (4, 0)
    np.testing.assert_array_equal(after, entries[2][1])
    np.testing.assert_array_equal(store.read(3), entries[3])
    np.testing.assert_array_equal(store.read(0), entries[0])
    store.close()
    store.close()


@pytest.mark.parametrize("direct", [True, False])
def test_chunk_store_gives_back_what_was_appended_while_writing_behind(direct, tmp_path, monkeypatch):
    # Entries are written on the store's thread while the caller goes on; each comes back as appended,
    # in any order of reading, single arrays and tuples alike, with direct I/O (sizes and addresses
    # off the 4 KiB alignment, an entry of exactly 4 KiB, a strided one) and through the file cache.
    from core.space.basis import DIRECT_ALIGNMENT, ChunkStore

    _direct_or_buffered(direct, tmp_path, monkeypatch)
    rng = np.random.default_rng(3)
    entries = [rng.random((7, 50 + i, 3), dtype=np.float32) if i % 2 else
               (rng.random((40, 9 + i), dtype=np.float32), rng.random((5, 2), dtype=np.float32)) for i in range(9)]
    entries += [rng.random(DIRECT_ALIGNMENT // 4, dtype=np.float32), rng.random((30, 8), dtype=np.float32)[:, ::2]]
    store = ChunkStore(tmp_path)
    assert (store._fd is not None) == direct
    try:
        for entry in entries:
            store.append(entry)
        for i in (8, 0, 10, 5, 3, 1, 9, 2, 7, 6, 4):
            back = store.read(i)
            if isinstance(entries[i], tuple):
                assert isinstance(back, tuple) and len(back) == 2
                for a, b in zip(back, entries[i]):
                    np.testing.assert_array_equal(a, b)
            else:
                np.testing.assert_array_equal(back, entries[i])
    finally:
        store.close()


@pytest.mark.parametrize("failing", [0, "last"])
def test_a_failed_write_behind_falls_back_to_evaluating_again(small_library, monkeypatch, failing):
    # A write fails on the store's thread (a full disk): the error surfaces at the next append, or, for
    # the last chunk, when pass 2 starts; the store is dropped and pass 2 evaluates again, with the
    # same components.
    from core.space import basis as basis_module
    from core.space.pca import StreamedFit

    cells, values = small_library
    reference = _components(cells, values, lambda v, centred: (centred, v[:, ::8]), True)
    n_chunks = len(StreamedFit(cells, len(values), chunk=3000).chunks)
    target = n_chunks - 1 if failing == "last" else failing
    written, write = [], basis_module.ChunkStore._write

    def flaky(self, arrays, offset):
        written.append(offset)
        if len(written) - 1 == target:
            raise OSError(28, "No space left on device")
        write(self, arrays, offset)

    monkeypatch.setattr(basis_module.ChunkStore, "_write", flaky)
    evaluated = []

    def evaluate(rows, part):
        evaluated.append(rows.start)
        return values[part, rows]

    from core.space.basis import StreamedValues, fit_streamed

    fit = StreamedFit(cells, len(values), chunk=3000)
    with StreamedValues(evaluate, len(values)) as source:
        space = fit_streamed(source, fit, (), {}, keep=lambda v, centred: (centred, v[:, ::8]))
        first = len(evaluated)
        for i, (centred, _) in source.again(fit.chunks):
            fit.add_centred(centred, i)
    assert len(evaluated) > first  # pass 2 evaluated again: nothing was read from the dropped store
    np.testing.assert_array_equal(space.components_, reference)


def test_centred_blocks_are_the_same_from_contiguous_and_strided_values(small_library):
    # Contiguous float32 values take the fast transposing copy, any other layout numpy's strided one;
    # both must give the same block bit for bit, negative values (the networks' small undershoots) too.
    from core.space.pca import StreamedFit

    cells, values = small_library
    values = values * np.where(np.arange(values.size).reshape(values.shape) % 7 == 0, -1, 1).astype(np.float32)
    fit = StreamedFit(cells, len(values), chunk=3000)
    for i, rows in enumerate(fit.chunks):
        fast = fit.add(np.ascontiguousarray(values[:, rows]), i)
        assert not values[:, rows].flags.c_contiguous
        np.testing.assert_array_equal(fast, fit.centred(values[:, rows], i))
        np.testing.assert_array_equal(fast, fit.centred(values[:, rows].astype(np.float64), i))


def test_transfers_go_on_until_everything_moved_and_fail_in_one_line_when_nothing_moves():
    # Linux moves at most ~2 GiB per pwrite/preadv: the store's transfers take as many calls as needed
    # (here 700 bytes a call), and one that moves nothing (a truncated file) is an OSError saying so.
    from core.space.basis import _transfer

    data = np.arange(4096, dtype=np.uint8)
    target = bytearray(4096 + 100)

    def move(fd, view, at):
        n = min(len(view), 700)
        target[at : at + n] = view[:n]
        return n

    assert _transfer(move, -1, data, 100, "write to") == 4096
    assert bytes(target[100:]) == data.tobytes()
    with pytest.raises(OSError, match="could not read from the temporary file of the streamed build: 0 of 4096"):
        _transfer(lambda fd, view, at: 0, -1, data, 0, "read from")
