"""MERL .binary reading and writing, on files generated here (no real MERL data needed)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from core.brdf import merl
from core.brdf.merl import RGB_SCALE, MerlFormatError, MerlTable, name_from_path, read_binary, write_binary

N = 90 * 90 * 180
SIZE = 12 + 3 * N * 8  # written out rather than taken from merl, so a wrong constant there fails here


def offset(channel: int, th: int, td: int, pd: int) -> int:
    """Byte offset of one sample, from the MERL layout spelled out independently of core."""
    return 12 + 8 * (channel * N + pd + 180 * (td + 90 * th))


@pytest.fixture(scope="module")
def stored() -> np.ndarray:
    """Raw stored numbers as a file holds them, planes (3, 90, 90, 180), with a few unmeasured cells."""
    rng = np.random.default_rng(7)
    planes = rng.uniform(0.0, 3000.0, size=(3, 90, 90, 180))
    planes[:, 89, 89, :] = -1.0  # a whole unmeasured row, every channel
    planes[1, 10, 20, 30] = -1.0  # only green unmeasured: the cell is still unusable
    planes[0, 5, 6, 7] = 0.0  # zero is a measurement, not a gap
    return planes


@pytest.fixture(scope="module")
def valid_bytes(stored) -> bytes:
    return struct.pack("<3i", 90, 90, 180) + stored.astype("<f8").tobytes()


@pytest.fixture
def valid_file(tmp_path, valid_bytes):
    path = tmp_path / "blue-acrylic.binary"
    path.write_bytes(valid_bytes)
    return path


def test_rgb_scale():
    assert RGB_SCALE.tolist() == [1 / 1500, 1.15 / 1500, 1.66 / 1500]


def test_read_layout_scaling_and_mask(valid_file, stored):
    table = read_binary(valid_file)
    assert isinstance(table, MerlTable)
    assert table.values.shape == (90, 90, 180, 3) and table.values.dtype == np.float64
    assert table.measured.shape == (90, 90, 180) and table.measured.dtype == bool
    assert table.values.flags.c_contiguous
    for c in range(3):
        assert table.values[3, 4, 5, c] == stored[c, 3, 4, 5] * RGB_SCALE[c]
    assert not table.measured[89, 89].any()
    assert not table.measured[10, 20, 30]
    assert table.measured[5, 6, 7] and table.values[5, 6, 7, 0] == 0.0
    assert table.measured.sum() == N - 180 - 1
    # Unmeasured cells hold 0 in every channel, never the negative marker nor the other channels' data.
    assert (table.values[~table.measured] == 0.0).all()
    assert (table.values >= 0).all()


def test_read_hand_made_file(tmp_path):
    """A file built byte by byte: 1500 stored in one cell per channel reads as that channel's factor."""
    data = bytearray(struct.pack("<3i", 90, 90, 180) + bytes(3 * N * 8))
    cells = [(0, 1, 2, 3), (1, 88, 0, 179), (2, 0, 89, 0)]
    for c, th, td, pd in cells:
        data[offset(c, th, td, pd) : offset(c, th, td, pd) + 8] = struct.pack("<d", 1500.0)
    path = tmp_path / "hand.binary"
    path.write_bytes(bytes(data))
    table = read_binary(path)
    expected = [1.0, 1.15, 1.66]
    for c, th, td, pd in cells:
        assert table.values[th, td, pd, c] == pytest.approx(expected[c], rel=1e-15)
        assert table.values[th, td, pd].sum() == pytest.approx(expected[c], rel=1e-15)
    assert np.count_nonzero(table.values) == 3
    assert table.measured.all()


def test_round_trip_bit_exact(tmp_path, valid_file):
    table = read_binary(valid_file)
    out = tmp_path / "out" / "copy.binary"
    write_binary(out, table.values, table.measured)
    again = read_binary(out)
    assert again.values.tobytes() == table.values.tobytes()
    assert np.array_equal(again.measured, table.measured)
    assert out.stat().st_size == SIZE


def test_round_trip_arbitrary_values_within_one_ulp(tmp_path):
    values = np.random.default_rng(3).uniform(0.0, 2.0, size=(90, 90, 180, 3))
    path = tmp_path / "m.binary"
    write_binary(path, values)
    back = read_binary(path)
    assert back.measured.all()
    assert np.all(np.abs(back.values - values) <= np.spacing(values))


def test_written_byte_layout(tmp_path):
    values = np.zeros((90, 90, 180, 3))
    values[7, 8, 9] = [2 / 1500, 2 * 1.15 / 1500, 2 * 1.66 / 1500]  # stored 2.0 in every channel
    values[1, 2, 3] = [0.5, 0.25, 0.125]
    measured = np.ones((90, 90, 180), dtype=bool)
    measured[40, 50, 60] = False
    values[40, 50, 60] = np.nan  # ignored: the cell is unmeasured
    path = tmp_path / "layout.binary"
    write_binary(path, values, measured)
    data = path.read_bytes()
    assert len(data) == SIZE
    assert data[:12] == b"\x5a\x00\x00\x00\x5a\x00\x00\x00\xb4\x00\x00\x00"

    def sample(c, th, td, pd):
        return struct.unpack_from("<d", data, offset(c, th, td, pd))[0]

    for c, factor in enumerate([1.0, 1.15, 1.66]):
        assert sample(c, 7, 8, 9) == pytest.approx(2.0, rel=1e-14)
        assert sample(c, 1, 2, 3) == pytest.approx([0.5, 0.25, 0.125][c] * 1500 / factor, rel=1e-14)
        assert sample(c, 40, 50, 60) == -1.0
        assert sample(c, 7, 8, 10) == 0.0
    stored = np.frombuffer(data, dtype="<f8", offset=12)
    assert np.count_nonzero(stored) == 3 * 3


def test_name_from_path():
    assert name_from_path("/data/merl/gold-metallic-paint.binary") == "gold-metallic-paint"
    assert name_from_path("alum-bronze.binary") == "alum-bronze"


# --- corrupt files -------------------------------------------------------------------------------


def corrupt(tmp_path, data: bytes):
    path = tmp_path / "bad.binary"
    path.write_bytes(data)
    with pytest.raises(MerlFormatError) as info:
        read_binary(path)
    message = str(info.value)
    assert str(path) in message and info.value.path == path
    return message


def test_empty_file(tmp_path):
    message = corrupt(tmp_path, b"")
    assert "empty" in message and "(90, 90, 180)" in message


def test_shorter_than_header(tmp_path):
    assert "too short for the 12-byte header" in corrupt(tmp_path, b"\x5a\x00\x00\x00\x5a")


@pytest.mark.parametrize("dims", [(180, 90, 90), (90, 90, 360), (0, 0, 0), (-1, 90, 180)])
def test_wrong_header(tmp_path, valid_bytes, dims):
    message = corrupt(tmp_path, struct.pack("<3i", *dims) + valid_bytes[12:])
    assert f"header gives dimensions {dims}" in message and "expected (90, 90, 180)" in message


def test_big_endian_header_is_named(tmp_path, valid_bytes):
    assert "big-endian" in corrupt(tmp_path, struct.pack(">3i", 90, 90, 180) + valid_bytes[12:])


def test_truncated(tmp_path, valid_bytes):
    message = corrupt(tmp_path, valid_bytes[:-8])
    assert "truncated" in message and f"expected {SIZE} bytes, found {SIZE - 8}" in message and "8 missing" in message


def test_header_only(tmp_path):
    message = corrupt(tmp_path, struct.pack("<3i", 90, 90, 180))
    assert "truncated" in message and "found 12" in message


def test_trailing_bytes(tmp_path, valid_bytes):
    message = corrupt(tmp_path, valid_bytes + b"\x00" * 4)
    assert "trailing bytes" in message and f"found {SIZE + 4}" in message and "4 extra" in message


def test_wrong_size_float32_file(tmp_path, stored):
    """A table written as float32 has the right header but half the sample bytes."""
    message = corrupt(tmp_path, struct.pack("<3i", 90, 90, 180) + stored.astype("<f4").tobytes())
    assert "truncated" in message and f"found {12 + 3 * N * 4}" in message


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_samples(tmp_path, valid_bytes, bad):
    data = bytearray(valid_bytes)
    for where in [(1, 3, 4, 5), (2, 0, 0, 0), (1, 80, 0, 1)]:
        data[offset(*where) : offset(*where) + 8] = struct.pack("<d", bad)
    message = corrupt(tmp_path, bytes(data))
    assert "3 NaN or infinite samples" in message
    assert "first at channel G, theta_h 3, theta_d 4, phi_d 5" in message


def test_nonexistent_path(tmp_path):
    path = tmp_path / "missing.binary"
    with pytest.raises(FileNotFoundError) as info:
        read_binary(path)
    assert str(path) in str(info.value)


# --- write refusals and atomicity ----------------------------------------------------------------


@pytest.mark.parametrize(
    "values, measured, words",
    [
        (np.zeros((90, 90, 180)), None, ["values", "(90, 90, 180, 3)", "(90, 90, 180)"]),
        (np.zeros((3, 90, 90, 180)), None, ["values", "(90, 90, 180, 3)"]),
        (np.zeros((90, 90, 180, 3), dtype=complex), None, ["values", "complex"]),
        ([[0.0]], None, ["values", "(90, 90, 180, 3)"]),
        (np.zeros((90, 90, 180, 3)), np.ones((90, 90, 90), bool), ["measured", "(90, 90, 180)"]),
        (np.zeros((90, 90, 180, 3)), np.ones((90, 90, 180)), ["measured", "bool", "float64"]),
    ],
)
def test_write_refuses_wrong_arguments(tmp_path, values, measured, words):
    path = tmp_path / "x.binary"
    with pytest.raises(ValueError) as info:
        write_binary(path, values, measured)
    for word in words:
        assert word in str(info.value)
    assert not path.exists()


@pytest.mark.parametrize("bad, word", [(np.nan, "NaN or infinite"), (np.inf, "NaN or infinite"), (-0.1, "negative")])
def test_write_refuses_bad_measured_values(tmp_path, bad, word):
    values = np.zeros((90, 90, 180, 3))
    values[2, 3, 4, 1] = bad
    values[50, 3, 4, 2] = bad
    with pytest.raises(ValueError) as info:
        write_binary(tmp_path / "x.binary", values)
    message = str(info.value)
    assert f"2 {word}" in message and "theta_h 2, theta_d 3, phi_d 4" in message
    # The same numbers are fine once the cells are marked unmeasured.
    measured = np.ones((90, 90, 180), dtype=bool)
    measured[2, 3, 4] = measured[50, 3, 4] = False
    write_binary(tmp_path / "x.binary", values, measured)
    assert not read_binary(tmp_path / "x.binary").measured[[2, 50], 3, 4].any()


def test_write_refuses_values_that_overflow_when_scaled(tmp_path):
    values = np.zeros((90, 90, 180, 3))
    values[0, 0, 0, 0] = 1e306
    with pytest.raises(ValueError, match="too large"):
        write_binary(tmp_path / "x.binary", values)


def test_negative_zero_stays_measured(tmp_path):
    values = np.zeros((90, 90, 180, 3))
    values[1, 1, 1] = -0.0
    write_binary(tmp_path / "z.binary", values)
    assert read_binary(tmp_path / "z.binary").measured.all()


def test_table_checks_its_arrays():
    with pytest.raises(ValueError, match="measured"):
        MerlTable(np.zeros((90, 90, 180, 3)), np.ones((90, 90, 180), dtype=np.uint8))


def test_refused_write_leaves_existing_file_intact(tmp_path, valid_file, valid_bytes):
    with pytest.raises(ValueError):
        write_binary(valid_file, np.full((90, 90, 180, 3), np.nan))
    assert valid_file.read_bytes() == valid_bytes
    assert sorted(p.name for p in tmp_path.iterdir()) == [valid_file.name]


def test_failed_write_midway_leaves_existing_file_intact(tmp_path, valid_file, valid_bytes, monkeypatch):
    """A disk that fills up after the header: the old file survives and no temporary file is left."""
    real_open = open

    class FillsUp:
        def __init__(self, f):
            self.f, self.writes = f, 0

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            self.writes += 1
            if self.writes > 1:
                raise OSError(28, "No space left on device")
            return self.f.write(data)

    monkeypatch.setattr(merl, "open", lambda *a, **k: FillsUp(real_open(*a, **k)), raising=False)
    with pytest.raises(OSError, match="No space left"):
        write_binary(valid_file, np.zeros((90, 90, 180, 3)))
    assert valid_file.read_bytes() == valid_bytes
    assert sorted(p.name for p in tmp_path.iterdir()) == [valid_file.name]


def test_core_merl_never_imports_bpy():
    source = open(merl.__file__).read()
    assert "bpy" not in source
    assert "from core" not in source and "import core" not in source
