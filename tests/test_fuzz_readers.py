"""Fuzz every reader of the core with damaged, foreign and hostile inputs.

Readers: ``PCSpace.load`` and ``ControlSpace.load`` (both through ``artifact.load_npz``), ``artifact.peek_kind``,
``merl.read_binary``, ``nbrdf.load``, ``presets.load``, ``ratings.read_ratings_csv``, ``ratings.compute_mos``
(survey files) and ``lut.read_lut``. Inputs: seeded truncations and bit flips of a valid file, wrong kind and
future version, NaN, infinity and values beyond float32, huge declared shapes, compression bombs, JSON of the
wrong structure (hypothesis) or 100,000 levels deep, FIFOs and folders.

The invariant, checked for every case by :func:`check`: the reader either returns a valid object or raises a
:class:`core.errors.CoreError` whose message is one non-empty line; never another exception, never a hang
(each read runs in a thread with a timeout; a FIFO must be refused before it is opened), and the files on disk
are unchanged afterwards. Artefacts are tiny and synthetic (no default space is built): the module runs in a
few seconds. The counts of outcomes are printed at the end of the module (``pytest -s`` shows them).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import struct
import threading
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.brdf import merl
from core.brdf import neural as nbrdf
from core.edit import presets
from core.perception import ratings
from core.artifact import load_npz, peek_kind, save_npz
from core.space.control import FORMAT_VERSION as CONTROL_FORMAT_VERSION
from core.space.control import ControlSpace, coordinates
from core.errors import CoreError
from core.perception.functionals import AttributeFunctionals
from core.brdf.grid import N_CELLS, SHAPE
from core.space.hull import Hull
from core.space.pca import PCSpace

#: Outcomes of every case: "valid" (a valid object came back), "clear" (a one-line CoreError), "other"
#: (any other exception: a failure), "hang" (no answer within the timeout: a failure).
OUTCOMES: Counter = Counter()
#: Seconds a single read may take before it counts as a hang; reads take milliseconds, the slowest (a
#: 35 MB MERL table) well under a second, so 20 s only trips on a real hang even on a loaded machine.
TIMEOUT_S = 20.0
FUZZ = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module", autouse=True)
def _report_counts():
    yield
    print(f"\nfuzz readers: {sum(OUTCOMES.values())} cases: {OUTCOMES['clear']} clear errors, "
          f"{OUTCOMES['valid']} valid results, {OUTCOMES['other']} other exceptions, {OUTCOMES['hang']} hangs")


def _snapshot(folder: Path) -> dict:
    """Name -> (kind, size, mtime, content hash) of everything in ``folder`` (recursively, FIFOs not opened)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        st_ = p.lstat()
        if p.is_file() and not p.is_symlink():
            # Contents hashed for small files; a big one (a 35 MB MERL table) by size, time and inode.
            digest = hashlib.sha256(p.read_bytes()).hexdigest() if st_.st_size < 1 << 20 else st_.st_ino
            out[str(p)] = ("file", st_.st_size, st_.st_mtime_ns, digest)
        else:
            out[str(p)] = (oct(st_.st_mode), st_.st_mtime_ns)
    return out


def _unblock(path: Path) -> None:
    """Give a reader stuck opening a FIFO its writer, so its thread ends after the test has failed."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
    except OSError:
        pass


def check(read, path: Path, watch: Path | None = None):
    """Run ``read(path)`` under the invariant; return its result or its CoreError, record the outcome."""
    watch = watch or path.parent
    before = _snapshot(watch)
    box: dict = {}

    def target():
        try:
            box["value"] = read(path)
        except BaseException as exc:  # noqa: BLE001 - classified below
            box["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(TIMEOUT_S)
    if thread.is_alive():
        OUTCOMES["hang"] += 1
        _unblock(path)
        thread.join(5)
        pytest.fail(f"{getattr(read, '__qualname__', read)} hung on {path}")
    assert _snapshot(watch) == before, f"reading {path} changed files on disk"
    exc = box.get("error")
    if exc is None:
        OUTCOMES["valid"] += 1
        return box["value"]
    message = str(exc)
    if isinstance(exc, CoreError) and message.strip() and "\n" not in message:
        OUTCOMES["clear"] += 1
        return exc
    OUTCOMES["other"] += 1
    raise AssertionError(f"{getattr(read, '__qualname__', read)}({path.name}) raised "
                         f"{type(exc).__name__}: {message[:500]}") from exc


def check_error(read, path: Path, *words: str, watch: Path | None = None) -> str:
    """:func:`check`, and the result must be a clear error containing every one of ``words``."""
    result = check(read, path, watch)
    assert isinstance(result, CoreError), f"expected an error for {path.name}, got {type(result).__name__}"
    for word in words:
        assert word in str(result), (word, str(result))
    return str(result)


# -- the valid artefacts every case starts from -------------------------------------------------------------


def _cos_weight_of(cells: np.ndarray) -> np.ndarray:
    """cos(theta_i) cos(theta_o) at flat MERL indices, as the grid computes it (without building the grid)."""
    from core.brdf.grid import cell_angles, half_diff_to_io

    th, td, pd = cell_angles()
    i_h, i_d, i_p = np.unravel_index(cells, SHAPE)
    wi, wo = half_diff_to_io(th[i_h], td[i_d], pd[i_p])
    return wi[:, 2] * wo[:, 2]


def tiny_space(seed: int = 0) -> ControlSpace:
    """A valid control space of 24 materials, 5 components over ~200 cells and 3 attributes, in ~0.2 s."""
    from core.perception.ratings import ATTRIBUTES

    rng = np.random.default_rng(seed)
    cells = np.unique(rng.integers(0, N_CELLS, 400))
    cells = cells[_cos_weight_of(cells) > 0.01][:200]
    k, m = 5, 24
    b = PCSpace(n_components=k)
    b.cells_ = cells.astype(np.int64)
    b.cos_weight_ = _cos_weight_of(cells).astype(np.float32)
    b.median_ = rng.uniform(0.01, 1, len(cells)).astype(np.float32)
    b.mean_ = rng.normal(size=len(cells)).astype(np.float32)
    b.components_ = rng.normal(size=(len(cells), k)).astype(np.float32)
    b.singular_values_ = np.sort(rng.uniform(1, 10, k))[::-1].copy()
    b.explained_variance_ratio_ = b.singular_values_ ** 2 / (b.singular_values_ ** 2).sum() * 0.9
    b.training_coefficients_ = rng.normal(size=(m, k, 3)) * 0.1 + 0.3
    b.training_names_ = tuple(f"m{i:02d}" for i in range(m))
    x = coordinates(b.to_lab(b.training_coefficients_))
    f = AttributeFunctionals(n_centers=4, betas=(0.5,), ridges=(0.03,), cv=3).fit(
        x, rng.uniform(0.1, 0.9, (m, 3)), ATTRIBUTES[:3])
    p = f.predict(x)
    f.set_range(p.min(axis=0), p.max(axis=0))
    return ControlSpace(b, Hull(x), f, b.training_names_, b.training_coefficients_,
                        {"name": "tiny fuzz space", "scores": "predicted"})


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory):
    """Valid files of every kind: {name: bytes}, plus the space they came from."""
    folder = tmp_path_factory.mktemp("valid")
    space = tiny_space()
    space.save(folder / "space.npz")
    space.basis.save(folder / "basis.npz")
    ControlSpace.load(folder / "space.npz")  # they are valid to begin with
    PCSpace.load(folder / "basis.npz")
    preset = presets.apply(space, presets.Preset("fuzz", "m03", presets.Recipe({"plastic": 0.7}, {}, 10.0, 1.1, 1.3),
                                                 "predicted"))[0]
    presets.save(folder / "preset.json", preset)
    assert presets.result_lab(space, presets.load(folder / "preset.json")) is not None
    return {"space": space, **{p.name: p.read_bytes() for p in folder.iterdir()}}


def _write(folder: Path, name: str, data: bytes) -> Path:
    path = folder / name
    path.write_bytes(data)
    return path


def _flip(data: bytes, rng, n_bits: int) -> bytes:
    out = bytearray(data)
    for pos in rng.integers(0, len(out) * 8, n_bits):
        out[pos // 8] ^= 1 << (pos % 8)
    return bytes(out)


def _npz_readers():
    return [PCSpace.load, ControlSpace.load]


# -- FIFOs, folders and foreign files: every reader ---------------------------------------------------------


def _survey_reader(path: Path):
    return ratings.compute_mos(path.parent)


def _lut_reader(path: Path):
    from core.bake.lut import read_lut

    return read_lut(path)


READERS = {
    "pc-space": PCSpace.load,
    "control-space": ControlSpace.load,
    "merl": merl.read_binary,
    "nbrdf": nbrdf.load,
    "preset": presets.load,
    "ratings-csv": ratings.read_ratings_csv,
    "lut": _lut_reader,
}


@pytest.mark.parametrize("reader", sorted(READERS))
def test_fifo_folder_missing_and_foreign_files_are_refused_in_one_line(tmp_path, reader):
    read = READERS[reader]
    fifo = tmp_path / "pipe.in"
    os.mkfifo(fifo)
    check_error(read, fifo, "not a regular file", "FIFO")
    link = tmp_path / "link.in"
    link.symlink_to(fifo)
    check_error(read, link, "not a regular file")
    folder = tmp_path / "folder.in"
    folder.mkdir()
    check_error(read, folder, "is a folder, not a file")
    missing = check_error(read, tmp_path / "missing.in", "no such file")
    assert "is a folder" not in missing
    for name, data in [("empty.in", b""), ("text.in", b"hello, world\n"), ("binary.in", bytes(range(256)) * 40),
                       ("nul.in", b"\0" * 5000), ("notutf8.in", b"\xff\xfe\xfa" * 100)]:
        message = check_error(read, _write(tmp_path, name, data))
        assert "pickle" not in message


def test_survey_folder_with_fifos_and_folders_is_refused_or_skipped(tmp_path):
    folder = tmp_path / "surveys"
    folder.mkdir()
    os.mkfifo(folder / "p000.json")  # not a regular file: not a survey
    (folder / "p001.json").mkdir()
    check_error(_survey_reader, folder / "x", "no survey files", watch=tmp_path)
    os.mkfifo(tmp_path / "names.txt")
    (folder / "p002.json").write_text("null")
    check_error(_survey_reader, folder / "x", "names.txt", "not a regular file", watch=tmp_path)
    check_error(lambda p: ratings.compute_mos(p), tmp_path / "names.txt", "not a folder", watch=tmp_path)


# -- .npz archives -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["space.npz", "basis.npz"])
def test_truncated_and_bit_flipped_archives(tmp_path, artefacts, name):
    data = artefacts[name]
    rng = np.random.default_rng(1)
    cuts = sorted(set(rng.integers(0, len(data), 25).tolist()) | {0, 1, 22, len(data) - 1, len(data) - 22})
    for n in cuts:
        path = _write(tmp_path, "cut.npz", data[:n])
        for read in _npz_readers():
            check(read, path)
        check(peek_kind, path)
    for _ in range(60):
        path = _write(tmp_path, "flip.npz", _flip(data, rng, int(rng.integers(1, 9))))
        for read in _npz_readers():
            check(read, path)
        assert check(peek_kind, path) in (None, "control-space", "pc-space")


def _parts(space: ControlSpace, which: str):
    """(kind, meta, arrays) of the space or its basis, as ``save`` writes them."""
    if which == "basis":
        meta, arrays = space.basis.to_parts()
        return "pc-space", meta, dict(arrays)
    path = io.BytesIO()
    arrays, meta = {}, None
    basis_meta, basis_arrays = space.basis.to_parts()
    arrays.update({f"basis.{k}": v for k, v in basis_arrays.items()})
    arrays.update({f"hull.{k}": v for k, v in space.hull.to_arrays().items()})
    arrays.update({f"functionals.{k}": np.asarray(v) for k, v in space.functionals.to_arrays().items()})
    arrays["library.coefficients"] = space.library_coefficients
    meta = {"basis": basis_meta, "library_names": list(space.library_names), "provenance": space.provenance,
            "vocabulary": space.vocabulary.to_json(), "fingerprint": space.fingerprint()}
    del path
    return "control-space", meta, arrays


def _load(which):
    return PCSpace.load if which == "basis" else ControlSpace.load


@pytest.mark.parametrize("which", ["basis", "space"])
def test_wrong_kind_version_and_array_contents(tmp_path, artefacts, which):
    space = artefacts["space"]
    kind, meta, arrays = _parts(space, which)
    read = _load(which)
    path = tmp_path / "x.npz"
    current = 1 if which == "basis" else CONTROL_FORMAT_VERSION  # a control space's file is format 3
    save_npz(path, kind, current, meta, arrays)
    assert isinstance(check(read, path), (PCSpace, ControlSpace))  # the rebuilt parts are valid as they are

    def case(*words, kind=kind, version=current, meta=meta, arrays=arrays):
        save_npz(path, kind, version, meta, arrays)
        return check_error(read, path, *words)

    case("not a", kind="other-kind")
    case("holds", kind=5)
    case(f"format version {current + 1}", version=current + 1)
    case("format version", version=True)
    prefix = "basis." if which == "space" else ""
    for i, (name, array) in enumerate(arrays.items()):
        if array.dtype.kind == "f" and array.size:
            bad = (np.nan, np.inf, -np.inf)[i % 3]
            changed = array.copy()
            changed.flat[changed.size // 2] = bad
            case("NaN or infinity", arrays={**arrays, name: changed})
            big = array.astype(np.float64, copy=True)
            big.flat[0] = 1e300
            case(arrays={**arrays, name: big})  # any clear error (a fingerprint, a range or a dtype)
        case(arrays={**arrays, name: array.reshape(-1)[:0] if array.ndim == 1 else array.reshape(-1)})
        case(arrays={k: v for k, v in arrays.items() if k != name})
        if array.dtype.kind != "U":
            case(arrays={**arrays, name: array.astype(str)})
    case("unexpected array", arrays={**arrays, "extra": np.zeros(3)})
    for key, value in (("eps", -1.0), ("eps", 0.0), ("eta", float("inf")), ("eps", "1e-3"), ("eta", None),
                       ("n_components", 0), ("n_components", True), ("n_components", 10 ** 30),
                       ("training_names", "abc"), ("training_names", [1, 2]), ("provenance", [])):
        basis_meta = dict(meta["basis"] if which == "space" else meta)
        basis_meta[key] = value
        case(meta={**meta, "basis": basis_meta} if which == "space" else basis_meta)
    eps_meta = dict(meta["basis"] if which == "space" else meta)
    eps_meta["eps"] = 2e-3  # a valid number, but not the one the fingerprint covers
    case("fingerprint", meta={**meta, "basis": eps_meta} if which == "space" else eps_meta)
    weights = arrays[prefix + "cos_weight"].copy()
    weights[3] *= 1.5
    case("cos_weight", arrays={**arrays, prefix + "cos_weight": weights})
    values = arrays[prefix + "singular_values"][::-1].copy()
    case("singular_values", arrays={**arrays, prefix + "singular_values": values})


JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12)


@FUZZ
@given(field=st.sampled_from(["meta", "basis", "library_names", "provenance", "fingerprint", "n_components", "eps",
                              "eta", "training_names", "kind", "format_version", "header"]), value=JSON)
def test_archive_headers_of_the_wrong_structure(tmp_path_factory, artefacts, field, value):
    tmp_path = tmp_path_factory.mktemp("hdr")
    kind, meta, arrays = _parts(artefacts["space"], "space")
    header = {"kind": kind, "format_version": 1, "meta": json.loads(json.dumps(meta))}
    if field in ("kind", "format_version", "meta"):
        header[field] = value
    elif field == "header":
        header = value
    elif field in ("basis", "library_names", "provenance", "fingerprint"):
        header["meta"][field] = value
    else:
        header["meta"]["basis"][field] = value
    path = tmp_path / "h.npz"
    _save_raw(path, arrays, json.dumps(header, allow_nan=True).encode())
    check(ControlSpace.load, path)
    check(peek_kind, path)


def _save_raw(path: Path, arrays: dict, header: bytes, compression=zipfile.ZIP_STORED) -> None:
    """An archive with the given arrays and raw header bytes (for headers save_npz would never write)."""
    with zipfile.ZipFile(path, "w", compression) as z:
        for name, a in {**arrays, "__header__": np.frombuffer(header, dtype=np.uint8)}.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(a), allow_pickle=True)
            z.writestr(name + ".npy", buf.getvalue())


def _npy_header(shape, dtype="<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_hostile_archives(tmp_path, artefacts):
    kind, meta, arrays = _parts(artefacts["space"], "basis")
    header = json.dumps({"kind": kind, "format_version": 1, "meta": meta}).encode()
    path = tmp_path / "h.npz"

    def raw(members: dict, compression=zipfile.ZIP_STORED):
        with zipfile.ZipFile(path, "w", compression) as z:
            for name, data in members.items():
                z.writestr(name, data)

    npy = {}
    for name, a in {**arrays, "__header__": np.frombuffer(header, dtype=np.uint8)}.items():
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.asarray(a))
        npy[name + ".npy"] = buf.getvalue()
    # A header declaring 5e12 elements (40 TB) over a few bytes: refused from the header, no allocation.
    raw({**npy, "components.npy": _npy_header((10 ** 12, 5)) + b"\0" * 64})
    check_error(PCSpace.load, path, "components", "declares shape")
    raw({**npy, "components.npy": _npy_header((5 * 10 ** 12,)) + b"\0" * 64})
    check_error(PCSpace.load, path, "components")
    raw({**npy, "components.npy": _npy_header((10 ** 6, 5)) + b"\0" * 64})
    check_error(PCSpace.load, path, "declares shape")
    raw({**npy, "__header__.npy": _npy_header((10 ** 15,), "|u1")})
    check_error(PCSpace.load, path, "header")
    assert check(peek_kind, path) is None
    # A pickled object array, a member that is not .npy, a member twice.
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    raw({**npy, "cells.npy": buf.getvalue()})
    check_error(PCSpace.load, path, "pickled")
    raw({**npy, "readme.txt": b"hello"})
    check_error(PCSpace.load, path, "not a .npy")
    raw({**npy, "../../evil.npy": npy["cells.npy"]})
    check_error(PCSpace.load, path, "unexpected array")
    with pytest.warns(UserWarning):  # zipfile warns about the duplicate name
        with zipfile.ZipFile(path, "w") as z:
            for name, data in {**npy, "cells.npy": npy["cells.npy"]}.items():
                z.writestr(name, data)
            z.writestr("cells.npy", npy["cells.npy"])
    check_error(PCSpace.load, path, "twice")
    raw({**npy, "__header__.npy": b"\x93NUMPY\x03\x00" + b"\0" * 20})
    check_error(PCSpace.load, path)
    raw({**npy, "__header__.npy": b"\x93NUMPY\x01\x00\xff\x00{'descr': evil()}"})
    check_error(PCSpace.load, path, "damaged .npy header")
    raw({f"a{i}.npy": b"" for i in range(2000)})
    check_error(PCSpace.load, path, "members")


def test_compression_bombs_are_refused_without_inflating(tmp_path, artefacts):
    import tracemalloc

    kind, meta, arrays = _parts(artefacts["space"], "basis")
    header = json.dumps({"kind": kind, "format_version": 1, "meta": meta}).encode()
    path = tmp_path / "bomb.npz"
    # A real bomb: 40 MiB of zeros deflated to ~40 kB, in an extra member and in a schema member.
    for member in ("extra", "components"):
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
            for name, a in {**arrays, "__header__": np.frombuffer(header, dtype=np.uint8)}.items():
                if name != member:
                    buf = io.BytesIO()
                    np.lib.format.write_array(buf, np.asarray(a))
                    z.writestr(name + ".npy", buf.getvalue(), zipfile.ZIP_STORED)
            n = 40 << 20  # over the ratio-free 16 MiB; a multiple of 20, so both shapes account for it exactly
            shape = (n // 4,) if member == "extra" else (n // 20, 5)
            with z.open(member + ".npy", "w", force_zip64=True) as w:
                w.write(_npy_header(shape, "<f4"))
                zeros = bytes(1 << 20)
                for _ in range(n >> 20):
                    w.write(zeros)
        assert path.stat().st_size < 1 << 20
        tracemalloc.start()
        try:
            check_error(PCSpace.load, path, member)  # refused by name (an unexpected member) or as a bomb
            check_error(lambda p: load_npz(p, "pc-space", 1, {}, extra=True), path, "compression bomb")
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        # Refused from the zip directory: the reads allocated far less than the 40 MiB it would inflate to.
        assert peak < 8 << 20, peak
    # A member whose zip entry declares 3 GiB: refused from the declared sizes alone.
    buf = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("components.npy")
    patched = 0
    for offset in range(len(buf) - 8):  # the sizes in the local header, zip64 extra and central directory
        for fmt in ("<Q", "<I"):
            if struct.unpack_from(fmt, buf, offset)[0] == info.file_size:
                struct.pack_into(fmt, buf, offset, 3 << 30)
                patched += 1
    assert patched >= 2
    path.write_bytes(bytes(buf))
    message = check_error(PCSpace.load, path)
    assert "GiB" in message or "damaged" in message or "zip" in message


def test_deep_and_huge_headers(tmp_path, artefacts):
    kind, meta, arrays = _parts(artefacts["space"], "space")
    path = tmp_path / "deep.npz"
    for text in ("[" * 100_000 + "]" * 100_000, '{"a":' * 100_000 + "1" + "}" * 100_000,
                 json.dumps({"kind": kind, "format_version": 1, "meta": {"basis": [[[[]]]] * 10}}),
                 '{"kind": "control-space", "format_version": 1, "meta": ' + "[" * 50_000 + "]" * 50_000 + "}",
                 "1" * 100_000, '"' + "x" * 100_000 + '"', "\ud800", "NaN"):
        _save_raw(path, arrays, text.encode("utf-8", "surrogatepass"))
        check_error(ControlSpace.load, path)
        check(peek_kind, path)


# -- MERL tables -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def merl_bytes():
    """A valid MERL file's bytes: every cell measured, stored value 1."""
    return np.array(SHAPE, dtype="<i4").tobytes() + np.ones(3 * N_CELLS, dtype="<f8").tobytes()


def test_merl_tables(tmp_path, merl_bytes):
    rng = np.random.default_rng(2)
    path = tmp_path / "m.binary"
    header = merl.HEADER_BYTES

    def cases():  # generated one at a time: each full-size case is 35 MB
        for n in (0, 4, 11, 12, 13, 1000, len(merl_bytes) - 1):
            yield merl_bytes[:n]
        yield merl_bytes + b"\0"
        for dims, order in ((SHAPE, ">i4"), ((90, 90, 360), "<i4"), ((2 ** 31 - 1,) * 3, "<i4")):
            yield np.array(dims, dtype=order).tobytes() + merl_bytes[header:]
        for value in (np.nan, -np.inf, 1e300, 1e40):
            table = np.frombuffer(merl_bytes[header:], dtype="<f8").copy()
            table[rng.integers(0, table.size)] = value
            yield merl_bytes[:header] + table.tobytes()
        for i in range(3):
            yield _flip(merl_bytes, rng, 3) if i % 2 else _flip(merl_bytes[:64], rng, 4) + merl_bytes[64:]

    errors = 0
    for data in cases():
        path.write_bytes(data)
        result = check(merl.read_binary, path)
        errors += isinstance(result, CoreError)
        if isinstance(result, merl.MerlTable):
            assert np.all(np.isfinite(result.values))
            assert np.abs(result.values).max() < np.finfo(np.float32).max
    assert errors >= 15  # every case above but the bit flips is damaged
    table = np.frombuffer(merl_bytes[header:], dtype="<f8").copy()
    table[5] = -1e300  # a huge negative number still only marks the cell unmeasured
    path.write_bytes(merl_bytes[:header] + table.tobytes())
    assert not check(merl.read_binary, path).measured.reshape(-1)[5]


# -- neural BRDF .h5 files ---------------------------------------------------------------------------------


def _write_h5(path: Path, change=None) -> None:
    import h5py

    rng = np.random.default_rng(3)
    with h5py.File(path, "w") as f:
        for layer, shape in zip(("dense_1", "dense_2", "dense_3"), ((6, 21), (21, 21), (21, 3))):
            for key, s in (("kernel:0", shape), ("bias:0", shape[1:])):
                name = f"{layer}/{layer}/{key}"
                if change and change[0] == name:
                    change[1](f, name, s)
                else:
                    f[name] = rng.normal(size=s).astype(np.float32) * 0.1


def test_neural_brdf_files(tmp_path):
    path = tmp_path / "n.h5"
    _write_h5(path)
    assert isinstance(check(nbrdf.load, path), nbrdf.NeuralBRDF)
    data = path.read_bytes()
    name = "dense_2/dense_2/kernel:0"

    def huge(f, n, s):
        f.create_dataset(n, shape=(10 ** 9, 21), dtype="f4", chunks=(1024, 21))

    def value(v, dtype="f8"):
        def put(f, n, s):
            a = np.zeros(s, dtype=dtype)
            a.flat[3] = v
            f[n] = a
        return put

    changes = [lambda f, n, s: None, huge, lambda f, n, s: f.create_group(n),
               lambda f, n, s: f.__setitem__(n, np.zeros(s, dtype="i4")),
               lambda f, n, s: f.__setitem__(n, np.zeros((21, 20), dtype="f4")),
               lambda f, n, s: f.__setitem__(n, "text"),
               value(np.nan), value(np.inf), value(-np.inf), value(1e39), value(-1e300)]
    for change in changes:
        _write_h5(path, (name, change))
        check_error(nbrdf.load, path, name)
    rng = np.random.default_rng(4)
    cuts = sorted(set(rng.integers(0, len(data), 20).tolist()) | {0, 8, 100, len(data) - 1})
    for n in cuts:
        check(nbrdf.load, _write(tmp_path, "cut.h5", data[:n]))
    for i in range(40):
        result = check(nbrdf.load, _write(tmp_path, "flip.h5", _flip(data, rng, int(rng.integers(1, 6)))))
        if isinstance(result, nbrdf.NeuralBRDF):
            assert all(np.all(np.isfinite(k)) for k in result.kernels + result.biases)


# -- presets -----------------------------------------------------------------------------------------------


def test_presets_truncated_flipped_deep_and_huge(tmp_path, artefacts):
    data = artefacts["preset.json"]
    rng = np.random.default_rng(5)
    for n in range(0, len(data), max(1, len(data) // 40)):
        check(presets.load, _write(tmp_path, "p.json", data[:n]))
    for _ in range(40):
        check(presets.load, _write(tmp_path, "p.json", _flip(data, rng, int(rng.integers(1, 4)))))
    for text in ("[" * 100_000 + "]" * 100_000, '{"a":' * 100_000 + "1" + "}" * 100_000, "9" * 100_000,
                 " " * (2 << 20), '{"name": "' + "x" * (2 << 20) + '"}'):
        check_error(presets.load, _write(tmp_path, "p.json", text.encode()))


PRESET_FIELDS = ["kind", "format_version", "name", "source", "space", "description", "recipe", "recipe.targets",
                 "recipe.hold", "recipe.hue_shift_deg", "recipe.saturation", "recipe.lightness", "result",
                 "result.lab", "result.base_lab", "result.attributes", "result.space_fingerprint", "result.reached",
                 "result.coordinates", "recipe.targets.plastic", "recipe.hold.plastic", "result.lab.0",
                 "result.lab.0.0", "result.base_lab.2.1"]


def _set(data, dotted: str, value):
    *parents, last = dotted.split(".")
    node = data
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node.setdefault(key, {})
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


@FUZZ
@given(field=st.sampled_from(PRESET_FIELDS), value=JSON)
def test_presets_of_the_wrong_structure(tmp_path_factory, artefacts, field, value):
    """Any field replaced by any JSON value: a clear error, or a preset whose stored result is still checked."""
    tmp_path = tmp_path_factory.mktemp("preset")
    data = json.loads(artefacts["preset.json"])
    _set(data, field, value)
    path = _write(tmp_path, "p.json", json.dumps(data, allow_nan=True).encode())
    result = check(lambda p: presets.load(p, attributes=artefacts["space"].attributes), path)
    if isinstance(result, presets.Preset):
        # The stored result is reused only when it is consistent with its space and recipe.
        check(lambda p: presets.result_lab(artefacts["space"], result), path)


@pytest.mark.parametrize("change", ["lab", "base_lab", "hue"])
def test_stored_results_are_range_checked_even_when_the_fingerprint_matches(tmp_path, artefacts, change):
    data = json.loads(artefacts["preset.json"])
    space = artefacts["space"]
    assert data["result"]["space_fingerprint"] == space.fingerprint()
    if change == "hue":
        data["recipe"]["hue_shift_deg"] = 90.0
    else:
        data["result"][change][1][0] += 500.0
    path = _write(tmp_path, "p.json", json.dumps(data).encode())
    preset = presets.load(path)
    check_error(lambda p: presets.result_lab(space, preset), path, "preset 'fuzz'", "delete 'result'")


# -- ratings CSV and surveys -------------------------------------------------------------------------------


CSV_LINES = st.lists(st.text(alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=30)
                     | st.sampled_from(["stimulus,attribute,score", "stimulus,glossy,matte", "a,glossy,0.5",
                                        "a,0.5,2", '"a\nb",glossy,0.1', "# provenance: {", "# perceptual-materials v9",
                                        "a,glossy,nan", "a,glossy,1e400", '"unclosed', "\0,\0", "a,,"]),
                     max_size=8)


@FUZZ
@given(lines=CSV_LINES)
def test_ratings_csv_of_any_text(tmp_path_factory, lines):
    tmp_path = tmp_path_factory.mktemp("csv")
    result = check(ratings.read_ratings_csv, _write(tmp_path, "r.csv", "\n".join(lines).encode("utf-8")))
    if isinstance(result, ratings.RatingsTable):
        assert np.all((np.isnan(result.scores)) | ((result.scores >= 0) & (result.scores <= 1)))


def test_ratings_csv_hostile(tmp_path):
    for text in ("stimulus,glossy\n" + "a" * 200_000 + ",0.5\n", "stimulus,glossy\n\"" + "a" * 200_000,
                 "# provenance: " + "[" * 100_000 + "]" * 100_000 + "\nstimulus,glossy\na,0.5\n",
                 "# provenance: " + '{"a":' * 3000 + "1" + "}" * 3000 + "\nstimulus,glossy\na,0.5\n",
                 "stimulus,glossy\na,0.5\n" * 10 + "a\0b,0.2\n"):
        check_error(ratings.read_ratings_csv, _write(tmp_path, "r.csv", text.encode()))
    rng = np.random.default_rng(6)
    good = b"# perceptual-materials ratings v1\nstimulus,attribute,score\na,glossy,0.5\nb,matte,0.25\n"
    for _ in range(40):
        check(ratings.read_ratings_csv, _write(tmp_path, "r.csv", _flip(good, rng, int(rng.integers(1, 4)))))


def _survey(ratings_value=3) -> dict:
    answers = {a: str(ratings_value) for a in ratings.ATTRIBUTES}
    entries = {str(k): {"image": f"{k:03d}.png", "answers": dict(answers)} for k in range(1, 12)}
    entries["12"] = {"token": "t"}
    entries["13"] = {"listID": 1}
    return entries


@FUZZ
@given(entry=st.sampled_from(["1", "5", "11", "12", None, "1.answers", "1.image", "3.answers.glossy",
                              "2.answers.metallic"]), value=JSON)
def test_surveys_of_the_wrong_structure(tmp_path_factory, entry, value):
    folder = tmp_path_factory.mktemp("surveys")
    data = _survey()
    if entry is None:
        data = value
    else:
        _set(data, entry, value)
    (folder / "p000.json").write_text(json.dumps(data, allow_nan=True))
    check(_survey_reader, folder / "p000.json")


def test_surveys_deep_huge_and_damaged(tmp_path):
    path = tmp_path / "p000.json"
    good = json.dumps(_survey()).encode()
    for data in (b"[" * 100_000 + b"]" * 100_000, b'{"1":' * 100_000 + b"1" + b"}" * 100_000,
                 b" " * (2 << 20), b"\xff\xfe", good[: len(good) // 2]):
        path.write_bytes(data)
        check_error(_survey_reader, path, "p000.json")
    rng = np.random.default_rng(7)
    for _ in range(30):
        path.write_bytes(_flip(good, rng, int(rng.integers(1, 4))))
        check(_survey_reader, path)


# -- lookup textures ---------------------------------------------------------------------------------------


def test_lookup_textures(tmp_path):
    pytest.importorskip("OpenEXR")
    from core.bake.lobes import Bake
    from core.bake.lut import read_lut, write_lut

    bake = Bake([0.1, 0.3], [0.25, 0.75], np.full((2, 3, 3), 0.2), [0.0, 0.0], {"source": "fuzz"})
    path = tmp_path / "l.exr"
    write_lut(path, bake)
    assert check(read_lut, path) is not None
    data = path.read_bytes()
    rng = np.random.default_rng(8)
    for n in sorted(set(rng.integers(0, len(data), 20).tolist()) | {0, 4, len(data) - 1}):
        check(read_lut, _write(tmp_path, "cut.exr", data[:n]))
    for _ in range(40):
        result = check(read_lut, _write(tmp_path, "flip.exr", _flip(data, rng, int(rng.integers(1, 5)))))
        if isinstance(result, Bake):
            assert np.all(np.isfinite(result.weights)) and np.all(result.weights >= 0)
