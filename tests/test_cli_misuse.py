"""The command line under misuse: each row is a bad ``python -m core`` call that must end in one clear line.

Every row runs in a process of its own, offline (no data root, an empty cache, proxies pointing at a
closed port), with a timeout. The invariant each row checks:

- a non-zero exit: 1 with exactly one ``error:`` line (the last line on stderr), or argparse's usage
  error with exit 2;
- no ``Traceback`` on stdout or stderr;
- no hang (the timeout);
- nothing already on disk changed: the hash of every file below the test's folder and of the shared
  artefacts is the same before and after (and no file or folder appeared).

Starting ``python -m core`` costs seconds of imports (scikit-learn) on a loaded machine, so most rows run
``core.cli.main`` in a child forked from this process, which has imported it once: its own process,
working folder, environment and file descriptors, killed at the timeout. The rows in ``REAL_PROCESS``,
one of each kind, also run as a real ``python -m core`` so the interpreter's exit path is covered, and
so do the closed-pipe tests.

The artefacts are small and synthetic (``conftest.make_synthetic_space``), saved once per session, so
no row builds a real space; the output checks fire before any build starts, which is what makes the
build rows fast. ``CASES`` counts the rows.
"""

from __future__ import annotations

import hashlib
import os
import signal
import stat
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import pytest

from conftest import make_synthetic_space

ROOT = Path(__file__).resolve().parent.parent
TIMEOUT_S = 60  # a row that needs longer is a hang: every check here fires before any real work
UNWRITABLE = Path("/sys")  # read-only even for root on Linux; the rows using it skip where it is not


@pytest.fixture(scope="session")
def artefacts(tmp_path_factory) -> Path:
    """A folder with a synthetic control space ``space.npz`` and its basis ``basis.npz`` (saved once)."""
    folder = tmp_path_factory.mktemp("cli_misuse_artefacts")
    space = make_synthetic_space()
    space.save(folder / "space.npz")
    space.basis.save(folder / "basis.npz")
    return folder


def _tree_digest(*roots: Path) -> dict[str, str]:
    """{path: what it is} for every entry below ``roots``: a file's SHA-256, or its kind (folder, FIFO)."""
    out = {}
    for root in roots:
        for path in sorted(root.rglob("*")):
            mode = path.lstat().st_mode
            if stat.S_ISREG(mode):
                out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
            else:
                out[str(path)] = "dir" if stat.S_ISDIR(mode) else "fifo" if stat.S_ISFIFO(mode) else oct(mode)
    return out


def _offline_env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("MATERIAL_APPEARANCE_DATA",)}
    env["PYTHONPATH"] = str(ROOT)
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")  # empty: nothing downloaded
    for var in ("http_proxy", "https_proxy", "HTTP_PROXY", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        env[var] = "http://127.0.0.1:9"  # the discard port, closed: a --download fails at once, offline
    env.pop("no_proxy", None)
    env.pop("NO_PROXY", None)
    return env


def _run(argv, tmp_path):
    """``python -m core argv`` in a fresh interpreter: (exit code, stdout, stderr)."""
    proc = subprocess.run([sys.executable, "-m", "core", *argv], cwd=tmp_path, env=_offline_env(tmp_path),
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    return proc.returncode, proc.stdout, proc.stderr


def _run_forked(argv, tmp_path):
    """``core.cli.main(argv)`` in a forked child (cwd, environment, stdout and stderr of its own).

    Returns (exit code, stdout, stderr) like :func:`_run`; fails the test if the child outlives TIMEOUT_S.
    An exception escaping ``main`` is printed as the interpreter would, so a traceback is seen.
    """
    from core import cli

    env = _offline_env(tmp_path)
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the child: never returns into pytest
            code = 1
            try:
                os.chdir(tmp_path)
                os.environ.clear()
                os.environ.update(env)
                os.dup2(out.fileno(), 1)
                os.dup2(err.fileno(), 2)
                sys.stdout = open(1, "w", closefd=False)
                sys.stderr = open(2, "w", closefd=False)
                try:
                    code = cli.main(argv)
                except SystemExit as exc:  # argparse's usage errors
                    code = exc.code if isinstance(exc.code, int) else 1
                except BaseException:
                    traceback.print_exc()
                    code = 1
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)
        deadline = time.monotonic() + TIMEOUT_S
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                pytest.fail(f"hang: {argv} ran past {TIMEOUT_S} s")
            time.sleep(0.01)
        out.seek(0)
        err.seek(0)
        return os.waitstatus_to_exitcode(status), out.read().decode(), err.read().decode()


# -- setups: bad files and folders in the test's folder ---------------------------------------------
def _setup(tmp_path: Path) -> None:
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("a plain file\n")
    os.mkfifo(tmp_path / "fifo.npz")
    os.mkfifo(tmp_path / "fifo.binary")
    os.mkfifo(tmp_path / "fifo.h5")
    (tmp_path / "text.npz").write_text("not an archive\n")
    (tmp_path / "junk.binary").write_bytes(b"\x00" * 64)
    (tmp_path / "junk.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 100)
    (tmp_path / "notes.txt").write_text("hello\n")
    surveys = tmp_path / "serrano" / "surveys"
    surveys.mkdir(parents=True)
    (tmp_path / "serrano" / "names.txt").write_text("001.png\n")


def _setup_empty_h5(tmp_path: Path) -> None:
    """A valid HDF5 file with none of the datasets a neural BRDF has (h5py raises KeyError on reading it)."""
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "empty.h5", "w") as f:
        f.create_dataset("unrelated", data=[1.0, 2.0])


def _setup_black_binary(tmp_path: Path) -> None:
    """A MERL file whose every sample is 0: valid as a file, but no material to start from."""
    import numpy as np

    from core.brdf.merl import write_binary

    write_binary(tmp_path / "black.binary", np.zeros((90, 90, 180, 3)))


def _setup_procedural_basis(tmp_path: Path) -> None:
    """A basis that says it was fitted to the procedural library, as the built-in space's is."""
    basis = make_synthetic_space().basis
    basis.provenance_ = {"source": "procedural analytic library (seed 2016)", "n_materials": 12}
    basis.save(tmp_path / "procedural.npz")


def _setup_links(tmp_path: Path, artefacts: Path) -> None:
    os.link(artefacts / "space.npz", tmp_path / "hardlink.npz")
    os.symlink(artefacts / "space.npz", tmp_path / "symlink.npz")


S, B = "{space}", "{basis}"
EDIT = ["edit", S, "--material", "m01"]
GAMUT = ["gamut", S, "--material", "m01", "--keep", "glossy"]

# (id, argv, expected stderr fragment or None, extra setup or None). "{space}"/"{basis}" are the artefacts,
# "{unwritable}" a read-only folder; relative paths are in the test's folder.
CASES = [
    # --- item 3: unwritable, missing or wrong output paths, refused before any build
    ("build-basis-out-is-folder", ["build-basis", "--out", "adir"], "is a folder", None),
    ("build-basis-out-under-file", ["build-basis", "--out", "afile/x.npz"], "is a file, not a folder", None),
    ("build-basis-out-unwritable", ["build-basis", "--out", "{unwritable}/x.npz"], "cannot write in", None),
    ("build-space-out-is-folder", ["build-space", "--out", "adir"], "is a folder", None),
    ("build-space-out-unwritable", ["build-space", "--out", "{unwritable}/x.npz"], "cannot write in", None),
    ("build-default-out-is-folder", ["build-default", "--out", "adir"], "is a folder", None),
    ("build-default-out-under-file", ["build-default", "--out", "afile/sub/x.npz"], "is a file", None),
    ("build-default-out-unwritable", ["build-default", "--out", "{unwritable}/x.npz"], "cannot write in", None),
    ("build-default-out-fifo", ["build-default", "--out", "fifo.npz"], "not a regular file", None),
    ("edit-export-is-folder", [*EDIT, "--set", "glossy=0.5", "--export", "adir"], "is a folder", None),
    ("edit-export-under-file", [*EDIT, "--export", "afile/x.binary"], "is a file, not a folder", None),
    ("edit-export-unwritable", [*EDIT, "--export", "{unwritable}/x.binary"], "cannot write in", None),
    ("edit-export-fifo", [*EDIT, "--export", "fifo.binary"], "not a regular file", None),
    ("mos-out-is-folder", ["mos", "serrano/surveys", "--out", "adir"], "is a folder", None),
    ("mos-out-unwritable", ["mos", "serrano/surveys", "--out", "{unwritable}/m.csv"], "cannot write in", None),
    ("report-out-is-file", ["report", "--space", S, "--out", "afile"], "not a directory", None),
    ("report-out-unwritable", ["report", "--space", S, "--out", "{unwritable}/rep"], "cannot write in", None),
    ("demo-out-is-file", ["demo", "--quick", "--out", "afile"], "not a directory", None),
    ("demo-out-under-file", ["demo", "--quick", "--out", "afile/sub"], "is a file, not a folder", None),
    ("demo-out-unwritable", ["demo", "--quick", "--out", "{unwritable}/demo"], "cannot write in", None),
    ("analytic-out-is-folder", ["analytic-functionals", "--library-space", S, "--out", "adir"], "is a folder", None),
    ("analytic-out-unwritable", ["analytic-functionals", "--library-space", S, "--out", "{unwritable}/f.npz"],
     "cannot write in", None),
    ("fetch-dest-is-file", ["fetch-data", "--dataset", "merl_nbrdf", "--dest", "afile"], "afile", None),
    ("fetch-dest-unwritable", ["fetch-data", "--dataset", "merl_nbrdf", "--dest", "{unwritable}/data"],
     "cannot write in", None),
    ("fetch-dest-fifo", ["fetch-data", "--dataset", "merl_nbrdf", "--dest", "fifo.npz"], "not a directory", None),
    # --- item 3: offline, no data
    ("build-basis-download-offline", ["build-basis", "--out", "b.npz", "--download"], "cannot reach", None),
    ("build-space-download-offline", ["build-space", "--out", "s.npz", "--download"], "cannot reach", None),
    ("report-download-offline", ["report", "--out", "rep", "--download"], "cannot reach", None),
    ("agreement-download-offline", ["agreement", B, "--download"], "cannot reach", None),
    ("agreement-procedural-basis", ["agreement", "procedural.npz"], "not to the MERL materials",
     _setup_procedural_basis),
    ("analytic-download-offline", ["analytic-functionals", "--basis", B, "--download"], "cannot reach", None),
    ("fetch-data-offline", ["fetch-data", "--dataset", "serrano2016", "--dest", "data"], "cannot reach", None),
    ("build-space-no-data", ["build-space", "--out", "s.npz"], "Upstream data not found", None),
    ("mos-no-data", ["mos", "--out", "m.csv"], "Upstream data not found", None),
    ("compare-paper-no-data", ["compare-paper", B], "not a human-rated control space", None),
    # --- item 3/4: damaged, wrong-kind and non-regular inputs (never a hang)
    ("project-space-fifo", ["project", "fifo.npz", "junk.binary"], "not a regular file", None),
    ("info-space-fifo", ["info", "fifo.npz"], "not a regular file", None),
    ("info-space-folder", ["info", "adir"], "is a folder", None),
    ("info-space-missing", ["info", "missing.npz"], "no such file", None),
    ("info-space-text", ["info", "text.npz"], "text.npz", None),
    ("edit-space-text-asks-for-either", ["edit", "text.npz", "--material", "m01"],
     "another file holding a PC basis or a control space", None),
    ("info-on-a-basis", ["info", B], "is a PC basis", None),
    ("project-file-fifo", ["project", S, "fifo.binary"], "not a regular file", None),
    ("project-h5-fifo", ["project", S, "fifo.h5"], "not a regular file", None),
    ("project-file-folder", ["project", S, "adir"], "adir", None),
    ("project-file-missing", ["project", S, "missing.binary"], "no such file", None),
    ("project-binary-junk", ["project", S, "junk.binary"], "junk.binary", None),
    ("project-h5-junk", ["project", S, "junk.h5"], "junk.h5", None),
    ("project-h5-no-datasets", ["project", S, "empty.h5"], "empty.h5", _setup_empty_h5),
    ("project-wrong-suffix", ["project", S, "notes.txt"], "unsupported file type", None),
    ("project-binary-black", ["project", S, "black.binary"], "reflects no light (every sample is 0)",
     _setup_black_binary),
    ("edit-file-black", ["edit", S, "--file", "black.binary"], "reflects no light", _setup_black_binary),
    ("edit-file-fifo", ["edit", S, "--file", "fifo.binary"], "not a regular file", None),
    ("edit-export-png", ["edit", S, "--material", "m01", "--export", "x.png"], "name the file with .binary", None),
    ("edit-on-a-basis", ["edit", B, "--material", "m01"], "is a PC basis", None),
    ("edit-unknown-material", ["edit", S, "--material", "nope"], "nope", None),
    ("similarity-fifo", ["similarity", S, "m01", "fifo.binary"], "not a regular file", None),
    ("mos-survey-dir-fifo", ["mos", "fifo.npz", "--out", "m.csv"], "fifo.npz", None),
    # --- item 5: colour controls as the add-on limits them
    ("lightness-1e39", [*EDIT, "--lightness", "1e39"], "--lightness", None),
    ("lightness-zero", [*EDIT, "--lightness", "0"], "--lightness", None),
    ("lightness-nan", [*EDIT, "--lightness", "nan"], "--lightness", None),
    ("lightness-above-max", [*EDIT, "--lightness", "20.5"], "--lightness", None),
    ("saturation-negative", [*EDIT, "--saturation", "-1"], "--saturation", None),
    ("saturation-inf", [*EDIT, "--saturation", "inf"], "--saturation", None),
    ("saturation-above-max", [*EDIT, "--saturation", "2.5"], "--saturation", None),
    ("hue-1e308", [*EDIT, "--hue", "1e308"], "--hue", None),
    ("hue-nan", [*EDIT, "--hue", "nan"], "--hue", None),
    ("hue-above-max", [*EDIT, "--hue", "181"], "--hue", None),
    ("hue-not-a-number", [*EDIT, "--hue", "red"], None, None),  # argparse: usage error, exit 2
    # --- item 5: targets and holds
    ("set-nan", [*EDIT, "--set", "glossy=nan"], "--set", None),
    ("set-above-one", [*EDIT, "--set", "glossy=1.5"], "--set", None),
    ("set-below-zero", [*EDIT, "--set", "glossy=-0.1"], "--set", None),
    ("set-not-a-number", [*EDIT, "--set", "glossy=high"], "not a number", None),
    ("set-without-value", [*EDIT, "--set", "glossy"], "expected NAME=VALUE", None),
    ("set-unknown-attribute", [*EDIT, "--set", "shiny=0.5"], "unknown attribute", None),
    ("hold-nan", [*EDIT, "--set", "glossy=0.5", "--hold", "metallic=nan"], "--hold", None),
    ("hold-negative", [*EDIT, "--set", "glossy=0.5", "--hold", "metallic=-1"], "--hold", None),
    ("hold-inf", [*EDIT, "--set", "glossy=0.5", "--hold", "metallic=inf"], "--hold", None),
    ("hold-huge", [*EDIT, "--set", "glossy=0.5", "--hold", "metallic=1e30"], "--hold", None),
    ("hold-without-set", [*EDIT, "--hold", "metallic"], "give --set", None),
    # --- item 5: the other commands' numbers
    ("components-zero", ["build-basis", "--out", "b.npz", "--components", "0"], "--components", None),
    ("components-too-many", ["build-basis", "--out", "b.npz", "--components", "1000"], "--components", None),
    ("components-not-int", ["build-basis", "--out", "b.npz", "--components", "2.5"], None, None),
    ("cells-zero", ["analytic-functionals", "--library-space", S, "--cells", "0"], "--cells", None),
    ("demo-seed-negative", ["demo", "--quick", "--out", "d", "--seed", "-1"], "--seed", None),
    ("tolerance-nan", ["similarity", S, "--find-example", "--tolerance", "nan"], "--tolerance", None),
    ("tolerance-negative", ["similarity", S, "--find-example", "--tolerance", "-1"], "--tolerance", None),
    ("similarity-unknown-attribute", ["similarity", S, "--find-example", "--attribute", "shiny"], "shiny", None),
    ("similarity-one-material", ["similarity", S, "m01"], "give two materials", None),
    ("gamut-box-nan", [*GAMUT, "--box=nan,0,0,0,0:1,1,1,1,1"], "--box", None),
    ("gamut-box-inverted", [*GAMUT, "--box=1,1,1,1,1:0,0,0,0,0"], "--box", None),
    ("gamut-box-malformed", [*GAMUT, "--box=a"], "--box", None),
    ("gamut-unknown-keep", ["gamut", S, "--material", "m01", "--keep", "shiny", "--box=0,0,0,0,0:1,1,1,1,1"],
     "unknown attribute", None),
    ("gamut-printable-one", [*GAMUT, "--printable", "m01"], "name at least 6 different materials", None),
    ("gamut-box-nan-says-finite", [*GAMUT, "--box=nan,0,0,0,0:1,1,1,1,1"], "must be finite numbers", None),
    ("edit-set-and-hold", [*EDIT, "--set", "glossy=0.5", "--hold", "glossy"], "both set and held", None),
    ("edit-set-twice", [*EDIT, "--set", "glossy=0.5", "--set", "glossy=0.2"], "names 'glossy' twice", None),
    ("edit-set-no-name", [*EDIT, "--set", "=0.5"], "the attribute name is missing", None),
    ("similarity-pair-and-search", ["similarity", S, "m01", "m02", "--find-example"], "not both", None),
    # --- item 6: an output that is one of the inputs
    ("edit-export-over-space", [*EDIT, "--set", "glossy=0.5", "--export", S], "also an input", None),
    ("edit-export-over-hardlink", ["edit", "hardlink.npz", "--material", "m01", "--export", S], "also an input",
     "links"),
    ("edit-export-over-symlink", ["edit", "symlink.npz", "--material", "m01", "--export", S], "also an input",
     "links"),
    ("edit-export-over-file", ["edit", S, "--file", "junk.binary", "--export", "junk.binary"], "also an input",
     None),
    ("analytic-out-over-space", ["analytic-functionals", "--library-space", S, "--out", S], "also an input", None),
    ("analytic-out-over-basis", ["analytic-functionals", "--basis", B, "--out", B], "also an input", None),
    ("mos-out-over-names", ["mos", "serrano/surveys", "--out", "serrano/names.txt"], "also an input", None),
]


# One row of each kind also runs as a real ``python -m core`` (see the module docstring).
REAL_PROCESS = {"build-default-out-unwritable", "edit-export-over-space", "lightness-1e39", "hold-nan",
                "build-basis-download-offline", "project-space-fifo", "hue-not-a-number", "project-h5-no-datasets"}


@pytest.mark.parametrize("case_id, argv, fragment, extra", CASES, ids=[c[0] for c in CASES])
def test_misuse_ends_in_one_clear_line(case_id, argv, fragment, extra, tmp_path, artefacts):
    argv = [a.format(space=artefacts / "space.npz", basis=artefacts / "basis.npz", unwritable=UNWRITABLE)
            for a in argv]
    if any(a.startswith(str(UNWRITABLE)) for a in argv) and os.access(UNWRITABLE, os.W_OK) \
            and not _is_read_only(UNWRITABLE):
        pytest.skip(f"{UNWRITABLE} is writable here")
    _setup(tmp_path)
    if extra == "links":
        _setup_links(tmp_path, artefacts)
    elif extra is not None:
        extra(tmp_path)
    before = _tree_digest(tmp_path, artefacts)
    runs = [_run_forked] + ([_run] if case_id in REAL_PROCESS else [])
    for run in runs:
        code, stdout, stderr = run(argv, tmp_path)
        assert "Traceback" not in stderr and "Traceback" not in stdout, stderr
        lines = stderr.strip().splitlines()
        if fragment is None:  # argparse refuses it: its usage error
            assert code == 2, stderr
            assert lines and ": error: " in lines[-1], stderr
        else:
            assert code == 1, (code, stderr)
            errors = [line for line in lines if line.startswith("error:")]
            assert len(errors) == 1 and lines[-1] == errors[0], stderr
            assert fragment in errors[0], stderr
        assert _tree_digest(tmp_path, artefacts) == before, f"the failed call changed files on disk ({run.__name__})"


def _is_read_only(folder: Path) -> bool:
    import tempfile

    try:
        fd, probe = tempfile.mkstemp(dir=folder)
    except OSError:
        return True
    os.close(fd)
    os.unlink(probe)
    return False


# -- a closed pipe: quiet, with the shell's SIGPIPE code --------------------------------------------
@pytest.mark.parametrize("argv", [["info", S, "--json"], ["info", S], ["similarity", S, "m01", "m02", "--json"],
                                  ["edit", S, "--material", "m01", "--json"]],
                         ids=["info-json", "info", "similarity-json", "edit-json"])
def test_closed_pipe_exits_quietly(argv, tmp_path, artefacts):
    """``| head -c 10`` closes the pipe early; a read end closed before the first write forces the case."""
    argv = [a.format(space=artefacts / "space.npz") for a in argv]
    read, write = os.pipe()
    os.close(read)
    try:
        proc = subprocess.run([sys.executable, "-m", "core", *argv], cwd=tmp_path, env=_offline_env(tmp_path),
                              stdout=write, stderr=subprocess.PIPE, text=True, timeout=TIMEOUT_S)
    finally:
        os.close(write)
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr
    assert proc.returncode == 141, proc.stderr  # 128 + SIGPIPE, what a shell reports for a killed writer
    assert proc.stderr == ""


# -- what cannot be provoked from outside: the last-resort net in main() ----------------------------
def _main_with(monkeypatch, capsys, exc):
    """Exit code and stderr of ``main`` when a sub-command (``info``) raises ``exc``."""
    from core import cli
    from core.cli import spaces

    def boom(args):
        raise exc

    monkeypatch.setattr(spaces, "cmd_info", boom)  # build_parser, called by main, picks it up
    code = cli.main(["info", "x.npz"])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("exc, expected", [
    (OSError(28, "No space left on device", "out.npz"), "error: out.npz: No space left on device"),
    (PermissionError(13, "Permission denied", "/x/out.npz"), "error: /x/out.npz: Permission denied"),
    (IsADirectoryError(21, "Is a directory", "adir"), "error: adir: Is a directory"),
    (MemoryError(), "error: out of memory"),
])
def test_main_turns_system_errors_into_one_line(monkeypatch, capsys, exc, expected):
    code, err = _main_with(monkeypatch, capsys, exc)
    assert code == 1
    assert err.startswith(expected) and err.count("\n") == 1, err


def test_main_interrupt_and_bugs(monkeypatch, capsys):
    code, err = _main_with(monkeypatch, capsys, KeyboardInterrupt())
    assert code == 130 and err == "interrupted\n"
    # A bug is not a user error: it keeps its traceback.
    with pytest.raises(ZeroDivisionError):
        _main_with(monkeypatch, capsys, ZeroDivisionError("bug"))


def test_core_error_spanning_lines_is_printed_as_one(monkeypatch, capsys):
    from core.errors import CoreError

    code, err = _main_with(monkeypatch, capsys, CoreError("first line\n  second line"))
    assert code == 1 and err == "error: first line second line\n"


def test_case_count():
    """The table's size, so the closing note's count of cases stays true (update both together)."""
    assert len(CASES) == len({c[0] for c in CASES}) == 106  # ids unique
    assert REAL_PROCESS <= {c[0] for c in CASES}


def test_outputs_inside_the_data_folders_or_over_inputs_are_refused(tmp_path):
    """The path checks the build commands run once they know the data root (no real data needed)."""
    from core.errors import UsageError
    from core.outputs import not_an_input, not_inside, writable_output

    data = tmp_path / "upstream" / "merl_nbrdf"
    data.mkdir(parents=True)
    with pytest.raises(UsageError, match="inside the upstream data folder"):
        not_inside(data / "basis.npz", [data], "--out")
    with pytest.raises(UsageError, match="inside the upstream data folder"):
        not_inside(tmp_path / "link" / "basis.npz", [data], "--out") if _symlink(tmp_path / "link", data) else \
            pytest.skip("no symbolic links here")
    not_inside(tmp_path / "upstream" / "basis.npz", [data], "--out")  # beside the dataset is fine
    # An input that does not exist yet is matched by its absolute path; None inputs are skipped.
    with pytest.raises(UsageError, match="also an input"):
        not_an_input(tmp_path / "sub" / ".." / "x.npz", [None, tmp_path / "x.npz"], "--out")
    # A missing parent folder is accepted (the atomic writer makes it) and nothing is created now.
    assert writable_output(tmp_path / "new" / "deeper" / "x.npz", "--out") == tmp_path / "new" / "deeper" / "x.npz"
    assert not (tmp_path / "new").exists()


def _symlink(link: Path, target: Path) -> bool:
    try:
        link.symlink_to(target, target_is_directory=True)
    except OSError:
        return False
    return True


def test_progress_into_a_log_is_a_line_per_tenth(capsys):
    from core.cli.common import stderr_progress

    for done in range(1, 259):  # build-basis's 258 chunks, stderr captured: not a terminal
        stderr_progress(done, 258, "evaluating")
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 10 and "\r" not in "".join(lines)
    assert lines[0] == "  [ 26/258] evaluating" and lines[-1] == "  [258/258] evaluating"
