"""Locating, downloading and verifying upstream data, against a local HTTP server and fake datasets made here.

No test touches the internet: every download goes to a ``ThreadingHTTPServer`` on 127.0.0.1 serving files
written into ``tmp_path``. Only the ``upstream``-marked test reads the real data (via MATERIAL_APPEARANCE_DATA).
"""

from __future__ import annotations

import argparse
import hashlib
import http.server
import importlib.util
import io
import os
import stat
import threading
import zipfile
from functools import partial
from pathlib import Path

import pytest

from core.cli import data as data_cli
from core.upstream import store as data
from core.artifact import ArtifactError, sha256_file
from core.upstream import layout
from core.upstream.layout import Upstream
from core.upstream.store import DataNotFoundError, DownloadCancelled, DownloadError

ROOT = Path(__file__).resolve().parent.parent
PUBLIC_ZIP = "https://example.invalid/merl_nbrdf.zip"  # never contacted: tests override it
PUBLIC_BASE = "https://example.invalid/data_Mturks/"


# ---------------------------------------------------------------------------------------------------------------
# Local server and fake datasets


class _Handler(http.server.SimpleHTTPRequestHandler):
    def send_header(self, keyword, value):
        # Lets a test check the streamed-byte limit, which must hold without a Content-Length.
        if keyword.lower() == "content-length" and self.server.omit_length:
            return
        super().send_header(keyword, value)

    def log_message(self, *args):
        pass


@pytest.fixture
def server(tmp_path, monkeypatch):
    """Serve ``tmp_path/www`` on 127.0.0.1; yields ``(base_url, www_dir, server)``."""
    for var in ("http_proxy", "HTTP_PROXY", "https_proxy", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.delenv(data.ENV_VAR, raising=False)
    www = tmp_path / "www"
    www.mkdir()
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), partial(_Handler, directory=str(www)))
    httpd.daemon_threads = True
    httpd.omit_length = False
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.01}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}", www, httpd
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(5)


def _entry(content: bytes, required: bool = True, remote: str | None = None) -> dict:
    entry = {"size": len(content), "sha256": hashlib.sha256(content).hexdigest(), "required": required}
    if remote is not None:
        entry["remote"] = remote
    return entry


# Contents of the fake datasets. a.h5 spans several download chunks so progress and cancel have room to act.
MERL = {"a.h5": os.urandom(150_000), "a.json": b'{"layers": 3}', "LICENSE": b"MIT licence text"}
SERRANO = {
    "attributes.txt": b"glossy\nmetallic\n",
    "names.txt": b"001.png\nalum-bronze_5PCs.png\n",
    "surveys/s1.json": b'{"1": {"image": "001.png"}}' + b" " * 100_000,
    "projections_Lab/alum-bronze _5PCs.mat": b"MATLAB 5.0 fake",
    "surveys/tokens.xls": b"optional, not served",
}
SERRANO_REMOTE = {"surveys/s1.json": "data/s1.json", "surveys/tokens.xls": "data/tokens.xls"}


def _zip_bytes(members: dict[str, bytes], *, symlink: str | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("pack/", b"")
        for name, content in members.items():
            zf.writestr(name, content)
        if symlink:
            info = zipfile.ZipInfo(symlink)
            info.create_system = 3
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            zf.writestr(info, "/etc/passwd")
    return buf.getvalue()


@pytest.fixture
def fake(server):
    """A fake manifest and the files it describes, served; returns a namespace of handy paths and URLs."""
    base, www, httpd = server
    manifest = {
        "kind": data.MANIFEST_KIND,
        "format_version": data.MANIFEST_FORMAT_VERSION,
        "datasets": {
            "merl_nbrdf": {
                "kind": "zip",
                "url": PUBLIC_ZIP,
                "files": {k: _entry(v, required=k != "LICENSE") for k, v in MERL.items()},
            },
            "serrano2016": {
                "kind": "files",
                "url": PUBLIC_BASE,
                "files": {
                    k: _entry(v, required=k != "surveys/tokens.xls", remote=SERRANO_REMOTE.get(k, k))
                    for k, v in SERRANO.items()
                },
            },
        },
    }
    # Members under nested folders, LICENSE left out (it is optional), one unexpected member.
    (www / "merl.zip").write_bytes(
        _zip_bytes({"pack/inner/a.h5": MERL["a.h5"], "pack/inner/a.json": MERL["a.json"], "pack/README": b"x"})
    )
    for rel, content in SERRANO.items():
        if rel == "surveys/tokens.xls":
            continue  # optional and absent upstream: a 404 must be tolerated
        path = www / "serrano" / SERRANO_REMOTE.get(rel, rel)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content)
    ns = argparse.Namespace(
        manifest=manifest,
        www=www,
        httpd=httpd,
        dest=www.parent / "dest",
        base_urls={"merl_nbrdf": f"{base}/merl.zip", "serrano2016": f"{base}/serrano/"},
    )
    return ns


def _fetch(fake, dataset, **kw):
    return data.fetch(dataset, fake.dest, base_urls=fake.base_urls, manifest=fake.manifest, **kw)


def _assert_nothing_left(dest: Path):
    """A failed fetch leaves no file, and no folder it created (``dest`` did not exist before)."""
    assert not dest.exists(), f"left behind: {sorted(p.name for p in dest.rglob('*'))}"


# ---------------------------------------------------------------------------------------------------------------
# Successful downloads


def test_fetch_zip_dataset_locates_members_by_name_and_verifies(fake):
    folder = _fetch(fake, "merl_nbrdf")
    assert folder == fake.dest / "merl_nbrdf"
    assert (folder / "a.h5").read_bytes() == MERL["a.h5"]
    assert (folder / "a.json").read_bytes() == MERL["a.json"]
    assert not (folder / "LICENSE").exists()  # optional and not in the zip
    # README and folders not extracted; the stamp records the verified files' sizes and times.
    assert sorted(p.name for p in folder.rglob("*")) == [data.STAMP_NAME, "a.h5", "a.json"]
    assert sorted(p.name for p in fake.dest.iterdir()) == ["merl_nbrdf"]  # no temporary folder or zip left
    assert data.verify(fake.dest, "merl_nbrdf", manifest=fake.manifest) == []


def test_fetch_per_file_dataset_uses_remote_paths_and_quotes_spaces(fake):
    folder = _fetch(fake, "serrano2016")
    for rel, content in SERRANO.items():
        if rel != "surveys/tokens.xls":
            assert (folder / rel).read_bytes() == content, rel
    assert not (folder / "surveys/tokens.xls").exists()
    assert sorted(p.name for p in fake.dest.iterdir()) == ["serrano2016"]
    assert data.verify(fake.dest, "serrano2016", manifest=fake.manifest) == []


def test_progress_reports_increasing_byte_counts(fake):
    calls = []
    _fetch(fake, "serrano2016", progress=lambda done, total, label: calls.append((done, total, label)))
    done = [c[0] for c in calls]
    assert len(calls) > 3
    assert all(b > a for a, b in zip(done, done[1:]))
    served = sum(len(v) for k, v in SERRANO.items() if k != "surveys/tokens.xls")
    assert done[-1] == served
    assert {c[1] for c in calls} == {sum(len(v) for v in SERRANO.values())}
    assert "serrano2016/surveys/s1.json" in {c[2] for c in calls}

    calls.clear()
    _fetch(fake, "merl_nbrdf", progress=lambda done, total, label: calls.append((done, total, label)))
    zip_size = (fake.www / "merl.zip").stat().st_size
    assert len(calls) > 1 and calls[-1][:2] == (zip_size, zip_size)
    assert all(b[0] > a[0] for a, b in zip(calls, calls[1:]))


# ---------------------------------------------------------------------------------------------------------------
# Failures leave nothing behind


def test_checksum_mismatch_names_the_file_and_leaves_nothing(fake):
    served = fake.www / "serrano" / "names.txt"
    served.write_bytes(served.read_bytes().replace(b"001", b"002"))  # same size, other bytes
    with pytest.raises(DownloadError) as err:
        _fetch(fake, "serrano2016")
    message = str(err.value)
    assert "serrano2016/names.txt" in message
    assert hashlib.sha256(SERRANO["names.txt"]).hexdigest() in message
    assert hashlib.sha256(served.read_bytes()).hexdigest() in message
    _assert_nothing_left(fake.dest)


def test_checksum_mismatch_in_zip_member(fake):
    bad = bytearray(MERL["a.h5"])
    bad[0] ^= 1
    (fake.www / "merl.zip").write_bytes(_zip_bytes({"pack/a.h5": bytes(bad), "pack/a.json": MERL["a.json"]}))
    with pytest.raises(DownloadError, match=r"merl_nbrdf/a\.h5: checksum mismatch"):
        _fetch(fake, "merl_nbrdf")
    _assert_nothing_left(fake.dest)


def test_failed_fetch_keeps_the_previous_copy(fake):
    _fetch(fake, "serrano2016")
    (fake.www / "serrano" / "attributes.txt").write_bytes(b"tampered!!!!!!!!")
    with pytest.raises(DownloadError, match="attributes.txt"):
        _fetch(fake, "serrano2016")
    assert data.verify(fake.dest, "serrano2016", manifest=fake.manifest) == []
    assert sorted(p.name for p in fake.dest.iterdir()) == ["serrano2016"]


def _failing_replace(monkeypatch, fail_on: set[int]):
    """Make the n-th calls (1-based) of ``os.replace`` inside core.upstream.store raise, as a full or racing disk would."""
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append((Path(src), Path(dst)))
        if len(calls) in fail_on:
            raise PermissionError(13, "Permission denied", str(dst))
        return real(src, dst)

    monkeypatch.setattr(data.os, "replace", replace)
    return calls


def test_failed_swap_restores_the_previous_copy(fake, monkeypatch):
    _fetch(fake, "serrano2016")
    previous = (fake.dest / "serrano2016" / "names.txt").read_bytes()
    # Call 1 writes the new copy's stamp (atomic write), 2 moves the old copy aside, 3 moves the new one in.
    calls = _failing_replace(monkeypatch, {3})
    with pytest.raises(PermissionError):
        _fetch(fake, "serrano2016")
    assert calls[2][1] == fake.dest / "serrano2016", calls  # the failing call was the move into place
    monkeypatch.undo()
    assert data.verify(fake.dest, "serrano2016", manifest=fake.manifest) == []
    assert (fake.dest / "serrano2016" / "names.txt").read_bytes() == previous
    assert sorted(p.name for p in fake.dest.iterdir()) == ["serrano2016"]


def test_failed_swap_and_restore_keeps_the_previous_copy_aside(fake, monkeypatch):
    _fetch(fake, "serrano2016")
    _failing_replace(monkeypatch, {3, 4})  # the move in and the move back both fail
    with pytest.raises(DownloadError, match="previous copy is kept in") as err:
        _fetch(fake, "serrano2016")
    monkeypatch.undo()
    aside = Path(str(err.value).split("kept in ")[1].split(": move it back")[0])
    assert aside.parent.parent == fake.dest and aside.is_dir()
    assert data.verify(aside.parent, aside.name, manifest={**fake.manifest, "datasets": {
        aside.name: fake.manifest["datasets"]["serrano2016"]}}) == []


def _cached(fake, tmp_path):
    cache = tmp_path / "cache"
    data.resolve_data_dir(("serrano2016",), allow_download=True, cache_dir=cache, manifest=fake.manifest,
                          base_urls=fake.base_urls)
    return cache


def test_truncated_cached_file_is_found_on_resolve(fake, tmp_path):
    cache = _cached(fake, tmp_path)
    path = cache / "serrano2016" / "surveys" / "s1.json"
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(DataNotFoundError, match=r"is damaged: .*s1\.json: size \d+ bytes, expected") as err:
        data.resolve_data_dir(("serrano2016",), cache_dir=cache, manifest=fake.manifest)
    assert f"{data.FETCH_COMMAND} --dataset serrano2016 --dest {cache}" in str(err.value)
    assert "\n" not in str(err.value)
    # With the download allowed, the damaged dataset is replaced by a verified copy.
    data.resolve_data_dir(("serrano2016",), allow_download=True, cache_dir=cache, manifest=fake.manifest,
                          base_urls=fake.base_urls)
    assert data.verify(cache, "serrano2016", manifest=fake.manifest) == []


def test_altered_cached_file_of_the_same_size_is_found(fake, tmp_path):
    cache = _cached(fake, tmp_path)
    path = cache / "serrano2016" / "names.txt"
    st = path.stat()
    path.write_bytes(path.read_bytes().replace(b"001", b"002"))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a write moves the time; make sure it did
    with pytest.raises(DataNotFoundError, match=r"names\.txt: checksum mismatch"):
        data.resolve_data_dir(("serrano2016",), cache_dir=cache, manifest=fake.manifest)


def test_verified_cache_is_checked_by_stat_and_rehashes_only_what_changed(fake, tmp_path, monkeypatch):
    cache = _cached(fake, tmp_path)
    hashed = []
    real = data.sha256_file
    monkeypatch.setattr(data, "sha256_file", lambda path: hashed.append(Path(path).name) or real(path))
    assert data.resolve_data_dir(("serrano2016",), cache_dir=cache, manifest=fake.manifest) == cache
    assert hashed == []  # the stamp stands for the hashes
    path = cache / "serrano2016" / "attributes.txt"
    os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 5_000_000))  # touched, same bytes
    data.resolve_data_dir(("serrano2016",), cache_dir=cache, manifest=fake.manifest)
    assert hashed == ["attributes.txt"]
    data.resolve_data_dir(("serrano2016",), cache_dir=cache, manifest=fake.manifest)
    assert hashed == ["attributes.txt"]  # the stamp was renewed


def test_truncated_file_in_the_env_folder_is_found(fake, tmp_path, monkeypatch):
    env_root = tmp_path / "env"
    _fill(env_root, fake.manifest, "merl_nbrdf")
    (env_root / "merl_nbrdf" / "a.h5").write_bytes(MERL["a.h5"][:1000])
    monkeypatch.setenv(data.ENV_VAR, str(env_root))
    with pytest.raises(DataNotFoundError, match=rf"{data.ENV_VAR}=.* is damaged: .*a\.h5: size 1000 bytes"):
        data.resolve_data_dir(manifest=fake.manifest)
    assert not (env_root / "merl_nbrdf" / data.STAMP_NAME).exists()  # the user's folder is never written


def test_missing_required_file_is_an_error(fake):
    (fake.www / "serrano" / "data" / "s1.json").unlink()
    with pytest.raises(DownloadError, match=r"serrano2016/surveys/s1\.json: the server answered 404"):
        _fetch(fake, "serrano2016")
    _assert_nothing_left(fake.dest)


def test_oversize_response_is_refused_by_content_length(fake):
    (fake.www / "serrano" / "names.txt").write_bytes(b"x" * 10_000)
    with pytest.raises(DownloadError, match=r"serrano2016/names\.txt: the server announces 10000 bytes"):
        _fetch(fake, "serrano2016")
    _assert_nothing_left(fake.dest)


def test_oversize_response_is_refused_while_streaming(fake):
    fake.httpd.omit_length = True
    (fake.www / "serrano" / "names.txt").write_bytes(b"x" * 10_000)
    with pytest.raises(DownloadError, match=r"serrano2016/names\.txt: more than the \d+ bytes allowed"):
        _fetch(fake, "serrano2016")
    _assert_nothing_left(fake.dest)


@pytest.mark.parametrize("omit_length", [False, True])
def test_zip_larger_than_the_dataset_budget_is_refused(fake, omit_length):
    fake.httpd.omit_length = omit_length
    with pytest.raises(DownloadError, match=r"merl_nbrdf\.zip: .*more than the 50000 (bytes )?allowed"):
        _fetch(fake, "merl_nbrdf", max_bytes=50_000)
    _assert_nothing_left(fake.dest)


def test_files_beyond_the_dataset_budget_are_refused(fake):
    # Every file is within its own listed size; together they exceed the budget.
    with pytest.raises(DownloadError, match="serrano2016: more than 50000 bytes received in all"):
        _fetch(fake, "serrano2016", max_bytes=50_000)
    _assert_nothing_left(fake.dest)


@pytest.mark.parametrize("name", ["../evil", "pack/../../evil", "/tmp/evil", "C:\\evil", "..\\evil"])
def test_zip_with_unsafe_path_is_refused(fake, name):
    (fake.www / "merl.zip").write_bytes(_zip_bytes({"pack/a.h5": MERL["a.h5"], "pack/a.json": MERL["a.json"],
                                                     name: b"evil"}))
    with pytest.raises(DownloadError, match="refusing the archive"):
        _fetch(fake, "merl_nbrdf")
    _assert_nothing_left(fake.dest)
    assert not (fake.dest.parent / "evil").exists()


def test_zip_with_symlink_is_refused(fake):
    (fake.www / "merl.zip").write_bytes(
        _zip_bytes({"pack/a.json": MERL["a.json"]}, symlink="pack/a.h5")
    )
    with pytest.raises(DownloadError, match="symbolic link"):
        _fetch(fake, "merl_nbrdf")
    _assert_nothing_left(fake.dest)


def test_zip_member_and_size_limits(fake, monkeypatch):
    monkeypatch.setattr(data, "MAX_ZIP_MEMBERS", 3)  # the zip has 4 entries with its folder
    with pytest.raises(DownloadError, match="members, more than the 3 allowed"):
        _fetch(fake, "merl_nbrdf")
    monkeypatch.setattr(data, "MAX_ZIP_MEMBERS", 100)
    monkeypatch.setattr(data, "MAX_UNPACKED_BYTES", 100_000)
    with pytest.raises(DownloadError, match="would unpack to"):
        _fetch(fake, "merl_nbrdf")
    _assert_nothing_left(fake.dest)


def test_not_a_zip(fake):
    (fake.www / "merl.zip").write_bytes(b"<html>rate limited</html>")
    with pytest.raises(DownloadError, match="not a readable zip"):
        _fetch(fake, "merl_nbrdf")
    _assert_nothing_left(fake.dest)


@pytest.mark.parametrize("dataset", ["merl_nbrdf", "serrano2016"])
def test_cancel_mid_download_leaves_nothing(fake, dataset):
    cancel = threading.Event()
    seen = []

    def progress(done, total, label):
        seen.append(done)
        cancel.set()

    with pytest.raises(DownloadCancelled):
        _fetch(fake, dataset, progress=progress, cancel=cancel)
    assert len(seen) == 1  # stopped at the first chunk boundary after the event
    _assert_nothing_left(fake.dest)


def test_refuses_non_http_urls(fake):
    with pytest.raises(DownloadError, match="only http and https"):
        data.fetch("serrano2016", fake.dest, base_urls={"serrano2016": "file:///etc/"}, manifest=fake.manifest)


# ---------------------------------------------------------------------------------------------------------------
# verify and resolve_data_dir


def test_verify_reports_missing_resized_and_altered_files(fake):
    folder = _fetch(fake, "serrano2016")
    (folder / "attributes.txt").unlink()
    (folder / "names.txt").write_bytes(b"short")
    s1 = bytearray((folder / "surveys/s1.json").read_bytes())
    s1[-1:] = b"!"
    (folder / "surveys/s1.json").write_bytes(bytes(s1))
    problems = data.verify(fake.dest, "serrano2016", manifest=fake.manifest)
    assert len(problems) == 3
    assert "attributes.txt: missing" in problems[0]
    assert "names.txt: size 5 bytes" in problems[1]
    assert "s1.json: checksum mismatch" in problems[2]
    assert data.verify(fake.dest / "nowhere", "serrano2016", manifest=fake.manifest)[0].endswith(
        f"--dataset serrano2016 --dest {fake.dest / 'nowhere'}"  # the fix fills the folder given, not the cache
    )


def _fill(root: Path, manifest: dict, dataset: str) -> None:
    contents = MERL if dataset == "merl_nbrdf" else SERRANO
    for rel, content in contents.items():
        (root / dataset / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / dataset / rel).write_bytes(content)


def test_resolve_prefers_the_env_var(fake, tmp_path, monkeypatch):
    env_root, cache = tmp_path / "env", tmp_path / "cache"
    for root in (env_root, cache):
        _fill(root, fake.manifest, "merl_nbrdf")
    monkeypatch.setenv(data.ENV_VAR, str(env_root))
    assert data.resolve_data_dir(cache_dir=cache, manifest=fake.manifest) == env_root
    monkeypatch.delenv(data.ENV_VAR)
    assert data.resolve_data_dir(cache_dir=cache, manifest=fake.manifest) == cache


def test_env_var_missing_a_dataset_is_an_error_not_a_fallback(fake, tmp_path, monkeypatch):
    env_root, cache = tmp_path / "env", tmp_path / "cache"
    _fill(env_root, fake.manifest, "merl_nbrdf")
    for ds in ("merl_nbrdf", "serrano2016"):
        _fill(cache, fake.manifest, ds)
    monkeypatch.setenv(data.ENV_VAR, str(env_root))
    with pytest.raises(DataNotFoundError) as err:
        data.resolve_data_dir(("merl_nbrdf", "serrano2016"), cache_dir=cache, allow_download=True,
                              manifest=fake.manifest, base_urls=fake.base_urls)
    message = str(err.value)
    assert f"{data.ENV_VAR}={env_root}" in message and "serrano2016" in message
    assert f"{data.FETCH_COMMAND} --dataset serrano2016 --dest {env_root}" in message
    assert set(err.value.missing) == {"serrano2016"}
    assert not (env_root / "serrano2016").exists()  # allow_download never writes into the user's folder


def test_offline_with_nothing_cached_says_what_to_do(fake, tmp_path):
    with pytest.raises(DataNotFoundError) as err:
        data.resolve_data_dir(("merl_nbrdf", "serrano2016"), cache_dir=tmp_path / "cache", manifest=fake.manifest)
    assert isinstance(err.value, FileNotFoundError)
    message = str(err.value)
    for needle in (data.ENV_VAR, "python -m core fetch-data --dataset all", PUBLIC_ZIP, PUBLIC_BASE,
                   str(tmp_path / "cache"), "e.g. a.h5"):
        assert needle in message, needle
    assert err.value.missing["merl_nbrdf"] == ["a.h5", "a.json"]  # LICENSE is optional


def test_incomplete_cache_is_reported_as_such(fake, tmp_path):
    _fill(tmp_path / "cache", fake.manifest, "merl_nbrdf")
    (tmp_path / "cache" / "merl_nbrdf" / "a.json").unlink()
    with pytest.raises(DataNotFoundError, match="incomplete, 1 of 2 files missing"):
        data.resolve_data_dir(cache_dir=tmp_path / "cache", manifest=fake.manifest)


def test_resolve_downloads_into_the_cache_when_allowed(fake, tmp_path):
    cache = tmp_path / "cache"
    root = data.resolve_data_dir(("merl_nbrdf", "serrano2016"), allow_download=True, cache_dir=cache,
                                 manifest=fake.manifest, base_urls=fake.base_urls)
    assert root == cache
    assert data.verify(cache, "merl_nbrdf", manifest=fake.manifest) == []
    assert data.verify(cache, "serrano2016", manifest=fake.manifest) == []
    fake.httpd.shutdown()  # from now on offline: the cache alone must do
    assert data.resolve_data_dir(("serrano2016",), cache_dir=cache, manifest=fake.manifest) == cache


def test_unknown_dataset(fake):
    with pytest.raises(ValueError, match="unknown dataset 'merl'"):
        data.resolve_data_dir("merl", manifest=fake.manifest)


def test_default_cache_dir_follows_xdg(monkeypatch, tmp_path):
    if os.name == "nt":
        pytest.skip("XDG applies to POSIX systems")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert data.default_cache_dir() == tmp_path / "perceptual-materials" / "upstream"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/path")
    assert data.default_cache_dir() == Path.home() / ".cache" / "perceptual-materials" / "upstream"


# ---------------------------------------------------------------------------------------------------------------
# Manifest and command line


def test_committed_manifest_lists_the_upstream_files():
    manifest = data.load_manifest()
    merl = manifest["datasets"]["merl_nbrdf"]["files"]
    serrano = manifest["datasets"]["serrano2016"]["files"]
    assert sum(k.endswith(".h5") for k in merl) == 100 and sum(k.endswith(".json") for k in merl) == 100
    assert merl["LICENSE"]["required"] is False
    assert sum(k.startswith("projections_Lab/") and k.endswith(".mat") for k in serrano) == 400
    assert sum(k.startswith("surveys/") and k.endswith(".json") for k in serrano) >= 400
    assert all(f["remote"] == "data/" + k[len("surveys/"):] for k, f in serrano.items() if k.startswith("surveys/"))
    assert serrano["projections_Lab/alum-bronze _5PCs.mat"]["required"]
    assert manifest["datasets"]["merl_nbrdf"]["url"].endswith("asztr/Neural-BRDF/raw/main/data/merl_nbrdf.zip")


def _manifest_tool():
    spec = importlib.util.spec_from_file_location("make_data_manifest", ROOT / "tools" / "make_data_manifest.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    return tool


def test_manifest_tool_is_deterministic(tmp_path):
    tool = _manifest_tool()
    up = tmp_path / "up"
    for rel in ("merl_nbrdf/a.h5", "merl_nbrdf/a.json", "merl_nbrdf/LICENSE", "serrano2016/names.txt",
                "serrano2016/surveys/x.json", "serrano2016/surveys/token_count.m", "serrano2016/surveys/tokens.xls",
                "serrano2016/projections_Lab/b _5PCs.mat"):
        (up / rel).parent.mkdir(parents=True, exist_ok=True)
        (up / rel).write_bytes(rel.encode())
    out1, out2 = tmp_path / "m1.json", tmp_path / "m2.json"
    assert tool.main([str(up), "--out", str(out1)]) == 0
    assert tool.main([str(up), "--out", str(out2)]) == 0
    assert out1.read_bytes() == out2.read_bytes()
    manifest = data.load_manifest(out1)
    files = manifest["datasets"]["serrano2016"]["files"]
    assert files["surveys/x.json"] == {**_entry(b"serrano2016/surveys/x.json"), "remote": "data/x.json"}
    assert files["surveys/tokens.xls"]["required"] is False
    assert manifest["datasets"]["merl_nbrdf"]["files"]["LICENSE"]["required"] is False


def test_bad_manifest_is_rejected(tmp_path):
    path = tmp_path / "m.json"
    path.write_text('{"kind": "perceptual-materials/upstream-manifest", "format_version": 99}')
    with pytest.raises(ArtifactError, match="format version 99"):
        data.load_manifest(path)
    bad = {"kind": data.MANIFEST_KIND, "format_version": data.MANIFEST_FORMAT_VERSION,
           "datasets": {"x": {"kind": "zip", "url": "https://x", "files": {"../up": _entry(b"")}}}}
    with pytest.raises(ArtifactError, match="not a safe relative path"):
        data.verify(tmp_path, "x", manifest=bad)


def _cli(argv):
    parser = argparse.ArgumentParser(prog="core")
    data_cli.add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_fetch_and_verify(fake, monkeypatch, capsys):
    for name, url in fake.base_urls.items():
        fake.manifest["datasets"][name]["url"] = url
    monkeypatch.setattr(data, "load_manifest", lambda path=None: fake.manifest)
    dest = str(fake.dest)
    assert _cli(["fetch-data", "--verify", "--dest", dest]) == 1
    assert _cli(["fetch-data", "--dataset", "all", "--dest", dest]) == 0
    err = capsys.readouterr().err
    assert "downloaded and verified" in err and "\r" in err
    assert _cli(["fetch-data", "--verify", "--dest", dest]) == 0
    (fake.dest / "merl_nbrdf" / "a.json").write_bytes(b"{}")
    assert _cli(["fetch-data", "--dataset", "merl_nbrdf", "--verify", "--dest", dest]) == 1
    assert "a.json: size 2 bytes" in capsys.readouterr().err
    # A failing download is one error line, not a traceback.
    (fake.www / "merl.zip").write_bytes(b"not a zip")
    assert _cli(["fetch-data", "--dataset", "merl_nbrdf", "--dest", dest]) == 1
    err = capsys.readouterr().err
    assert "error: merl_nbrdf.zip: not a readable zip" in err and "Traceback" not in err


def test_cli_verify_checks_the_folder_the_project_reads_and_writes_nothing_there(fake, monkeypatch, capsys, tmp_path):
    for name, url in fake.base_urls.items():
        fake.manifest["datasets"][name]["url"] = url
    monkeypatch.setattr(data, "load_manifest", lambda path=None: fake.manifest)
    monkeypatch.setattr(data, "default_cache_dir", lambda: tmp_path / "cache")
    assert _cli(["fetch-data", "--dataset", "all", "--dest", str(fake.dest)]) == 0
    for stamp in fake.dest.glob(f"*/{data.STAMP_NAME}"):  # the download's own stamps
        stamp.unlink()
    capsys.readouterr()
    monkeypatch.setenv(data.ENV_VAR, str(fake.dest))
    assert _cli(["fetch-data", "--verify"]) == 0  # the folder MATERIAL_APPEARANCE_DATA names, not the cache
    assert f"present and verified in {fake.dest / 'merl_nbrdf'}" in capsys.readouterr().err
    assert not list(fake.dest.glob(f"*/{data.STAMP_NAME}"))  # the user's folder is only read
    monkeypatch.delenv(data.ENV_VAR)
    assert _cli(["fetch-data", "--verify", "--dataset", "merl_nbrdf", "--dest", str(tmp_path / "none")]) == 1
    err = capsys.readouterr().err  # the fix names the folder given
    assert f"fetch-data --dataset merl_nbrdf --dest {tmp_path / 'none'}" in err


def test_terminal_progress_draws_one_updating_line():
    out = io.StringIO()
    bar = data.TerminalProgress(out, width=10, min_interval=0)
    bar(50, 100, "x/a.h5")
    bar(100, 100, "x/a.h5")
    bar(7_000_000, None, "x.zip")
    bar.close()
    text = out.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and "\n" not in text[:-1]
    assert "[#####     ]  50%" in text and "[##########] 100%" in text and "7.0 MB" in text


# ---------------------------------------------------------------------------------------------------------------
# The real upstream data


@pytest.mark.upstream
def test_real_upstream_matches_committed_manifest():
    root = os.environ.get(data.ENV_VAR)
    if not root:
        pytest.skip(f"{data.ENV_VAR} is not set")
    for dataset in data.DATASETS:
        assert data.verify(root, dataset) == [], dataset
    # The committed manifest is current: regenerating it from the same folder changes nothing.
    tool = _manifest_tool()
    assert tool.build_manifest(Path(root)) == data.load_manifest()
    assert data.resolve_data_dir(data.DATASETS) == Path(root).expanduser()


# ---------------------------------------------------------------------------------------------------------------
# The layout: one object names every place


def test_upstream_names_the_places_the_committed_manifest_lists(tmp_path):
    manifest = data.load_manifest()
    assert tuple(manifest["datasets"]) == layout.DATASETS == data.DATASETS
    up = Upstream(str(tmp_path))
    assert up.root == tmp_path and up.dataset_dirs() == [up.nbrdf_dir, up.serrano_dir]
    assert up.nbrdf_dir.parent == up.serrano_dir.parent == tmp_path

    def listed(dataset, folder, suffix):
        return [rel for rel in manifest["datasets"][dataset]["files"]
                if (up.dataset_dir(dataset) / rel).parent == folder and rel.endswith(suffix)]

    assert len(listed(layout.NBRDF, up.nbrdf_dir, ".h5")) == 100  # the MERL networks
    assert len(listed(layout.SERRANO, up.surveys_dir, ".json")) > 100  # the raw surveys
    assert len(listed(layout.SERRANO, up.published_dir, ".mat")) == 400  # 94 MERL + 306 synthesized stimuli


def test_sha256_file_is_the_digest_of_the_bytes(tmp_path):
    path = tmp_path / "blob"
    payload = os.urandom(3 * (1 << 20) + 17)  # spans several read blocks
    path.write_bytes(payload)
    assert sha256_file(path) == hashlib.sha256(payload).hexdigest()
    (tmp_path / "empty").write_bytes(b"")
    assert sha256_file(tmp_path / "empty") == hashlib.sha256(b"").hexdigest()
