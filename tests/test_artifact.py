"""core.artifact: regular-file checks, bounded JSON, and temporaries left by killed writers."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core import artifact
from core.artifact import ArtifactError, MissingFileError, parse_json, require_regular_file

REPO = Path(__file__).resolve().parents[1]


def test_require_regular_file_says_what_is_wrong(tmp_path):
    (tmp_path / "f").write_text("x")
    assert require_regular_file(tmp_path / "f").st_size == 1
    with pytest.raises(MissingFileError, match="no such file; expected a thing") as info:
        require_regular_file(tmp_path / "nope", "a thing")
    assert isinstance(info.value, FileNotFoundError)
    with pytest.raises(ArtifactError, match="is a folder, not a file"):
        require_regular_file(tmp_path)
    os.mkfifo(tmp_path / "p")
    with pytest.raises(ArtifactError, match=r"not a regular file \(a FIFO"):
        artifact.open_regular_file(tmp_path / "p")


def test_a_missing_file_is_the_readers_error_and_file_not_found():
    class ReaderError(ArtifactError):
        pass

    with pytest.raises(ReaderError) as info:
        require_regular_file("/nonexistent/x", "a thing", ReaderError)
    assert isinstance(info.value, FileNotFoundError)


@pytest.mark.parametrize("text, words", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ("{oops", "not valid JSON"),
    (b"\xff\xfe\x00", "not UTF-8"),
    ("9" * 10_000, "unusable JSON"),  # beyond Python's integer-string limit
])
def test_parse_json_refuses_in_one_line(text, words):
    with pytest.raises(ArtifactError, match=words) as info:
        parse_json(text, "f.json", "a test file")
    assert "\n" not in str(info.value)


def _temporaries(folder: Path, name: str) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(f".{name}.") and p.name.endswith(".tmp"))


_HOLD = """
import sys, time
from core.artifact import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_bytes(b"partial")
    print("ready", flush=True)
    time.sleep(600)
"""


def _writer(target: Path) -> subprocess.Popen:
    """A process that starts an atomic write of ``target`` and waits inside it (until killed)."""
    proc = subprocess.Popen([sys.executable, "-c", _HOLD, str(target)], cwd=REPO, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.stdout.readline().strip() == "ready"
    return proc


def test_a_killed_writers_temporary_is_removed_by_the_next_write_but_a_live_ones_is_kept(tmp_path):
    target = tmp_path / "out.npz"
    killed = _writer(target)
    live = _writer(target)
    try:
        assert len(_temporaries(tmp_path, target.name)) == 2
        killed.send_signal(signal.SIGKILL)
        killed.wait(timeout=30)
        left = _temporaries(tmp_path, target.name)
        assert len(left) == 2  # kill -9 leaves its temporary behind
        artifact.write_text_atomic(target, "done")
        # The dead writer's file is gone at once; the live writer's is untouched.
        remaining = _temporaries(tmp_path, target.name)
        assert len(remaining) == 1 and f".{live.pid}-" in remaining[0]
        assert target.read_text() == "done"
    finally:
        for proc in (killed, live):
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)


def test_old_style_temporaries_are_removed_once_stale_and_others_never(tmp_path):
    target = tmp_path / "a.json"
    old = tmp_path / ".a.json.abcd1234.tmp"  # the name an earlier version gave its temporaries
    recent = tmp_path / ".a.json.efgh5678.tmp"
    other_target = tmp_path / ".a.json.b.abcd1234.tmp"  # a temporary of a.json.b, not of a.json
    for p in (old, recent, other_target):
        p.write_text("partial")
    stale = time.time() - artifact.STALE_TEMPORARY_S - 5
    os.utime(old, (stale, stale))
    os.utime(other_target, (stale, stale))
    artifact.write_text_atomic(target, "x")
    assert not old.exists() and recent.exists() and other_target.exists()
