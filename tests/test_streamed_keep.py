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
