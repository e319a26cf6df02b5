"""Write ``core/upstream/manifest.json``: names, sizes and SHA-256 of the public upstream files.

Usage: ``python tools/make_data_manifest.py UPSTREAM_DIR [--out core/upstream/manifest.json]``

UPSTREAM_DIR holds one folder per dataset, laid out as the project reads them (``merl_nbrdf/``,
``serrano2016/``). The manifest records checksums only, never data, so it may be committed. Where the
files come from (a zip, or one URL per file) and where each file lives on the remote is recorded here,
per file, so that ``core/upstream/store.py`` holds no knowledge of the upstream layouts. Output is deterministic:
sorted keys, no timestamps.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
# The repository root is not on the path for a script.
from core.artifact import sha256_file  # noqa: E402
from core.upstream.layout import NBRDF, SERRANO, SURVEYS, Upstream  # noqa: E402
from core.upstream.store import STAMP_NAME  # noqa: E402

FORMAT_VERSION = 1
KIND = "perceptual-materials/upstream-manifest"

# What the upstream folders cannot tell us: public homes, and which files the project can do without.
DATASETS = {
    NBRDF: {
        "kind": "zip",
        "url": "https://github.com/asztr/Neural-BRDF/raw/main/data/merl_nbrdf.zip",
        "homepage": "https://github.com/asztr/Neural-BRDF",
        "licence": "MIT (see LICENSE)",
        "citation": "Sztrajman, Rainer, Ritschel, Weyrich: Neural BRDF Representation and Importance Sampling. "
        "Computer Graphics Forum 40(6), 2021.",
        # The licence text sits next to the zip upstream; it may not be inside it.
        "optional": {"LICENSE"},
        "remote_prefix": {},
    },
    SERRANO: {
        "kind": "files",
        "url": "https://github.com/ana-serrano/Material-app/raw/master/surveydata_and_training/data_Mturks/",
        "homepage": "https://github.com/ana-serrano/Material-app",
        "licence": "none stated; the authors ask users to cite the paper",
        "citation": "Serrano, Gutierrez, Myszkowski, Seidel, Masia: An intuitive control space for material "
        "appearance. ACM TOG 35(6), SIGGRAPH Asia 2016.",
        # The authors' helper files next to the surveys; nothing here reads them.
        "optional": {"surveys/token_count.m", "surveys/tokens.xls"},
        # Local surveys/ is data/ on the remote.
        "remote_prefix": {f"{SURVEYS}/": "data/"},
    },
}


def remote_path(rel: str, prefixes: dict[str, str]) -> str:
    """Path of local file ``rel`` (POSIX, relative to the dataset folder) below the remote base URL."""
    for local, remote in prefixes.items():
        if rel.startswith(local):
            return remote + rel[len(local) :]
    return rel


def dataset_entry(folder: Path, spec: dict) -> dict:
    """Manifest entry of one dataset folder: its source and every file's size, hash and requiredness."""
    if not folder.is_dir():
        raise SystemExit(f"error: {folder} is not a folder; pass the upstream root that contains it")
    files = {}
    for path in sorted(folder.rglob("*")):
        if path.is_symlink():
            raise SystemExit(f"error: {path} is a symbolic link; the manifest lists plain files only")
        if not path.is_file() or path.name == STAMP_NAME:  # the cache's own verification stamp is not data
            continue
        rel = path.relative_to(folder).as_posix()
        entry = {"size": path.stat().st_size, "sha256": sha256_file(path), "required": rel not in spec["optional"]}
        if spec["kind"] == "files":
            entry["remote"] = remote_path(rel, spec["remote_prefix"])
        files[rel] = entry
    missing_optional = spec["optional"] - files.keys()
    if missing_optional:
        raise SystemExit(f"error: {folder} lacks {sorted(missing_optional)}, which the spec marks optional")
    if spec["kind"] == "zip":
        # Zip members are found by basename, so basenames must be unique.
        names = [rel.rsplit("/", 1)[-1] for rel in files]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise SystemExit(f"error: {folder} has several files named {dupes}; zip members are matched by name")
    keys = ("kind", "url", "homepage", "licence", "citation")
    return {**{k: spec[k] for k in keys}, "files": files}


def build_manifest(upstream: Path) -> dict:
    """The whole manifest for the upstream root ``upstream``."""
    return {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "datasets": {name: dataset_entry(Upstream(upstream).dataset_dir(name), spec)
                     for name, spec in DATASETS.items()},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("upstream", type=Path, help="folder holding merl_nbrdf/ and serrano2016/")
    default_out = Path(__file__).resolve().parent.parent / "core" / "upstream" / "manifest.json"
    parser.add_argument("--out", type=Path, default=default_out, help=f"output file (default {default_out})")
    args = parser.parse_args(argv)
    manifest = build_manifest(args.upstream)
    text = json.dumps(manifest, indent=1, sort_keys=True, ensure_ascii=True) + "\n"
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(args.out)
    counts = ", ".join(f"{name}: {len(d['files'])} files" for name, d in manifest["datasets"].items())
    print(f"wrote {args.out} ({counts})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
