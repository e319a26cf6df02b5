"""``fetch-data``: download (or only verify) the public upstream datasets; the network only when asked.

Running the command is the user's consent to use the network.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..artifact import ArtifactError
from ..errors import CoreError
from ..outputs import writable_output
from ..upstream import store


def run_fetch_data(args) -> int:
    """Body of ``fetch-data``: download (or with ``--verify`` only check) datasets; return an exit code.

    0 when every dataset is present and verified, 1 on any problem, 130 when interrupted. Errors are printed
    to stderr as one message each, without a traceback.
    """
    names = store.DATASETS if args.dataset == "all" else (args.dataset,)
    env = os.environ.get(store.ENV_VAR, "")
    cache = store.default_cache_dir()
    # --verify alone checks the folder the project reads: the one MATERIAL_APPEARANCE_DATA names, if set.
    dest = Path(args.dest or (env if args.verify and env else cache)).expanduser()
    # A verification stamps only the per-user cache (the stamp spares later uses hashing it); a folder of
    # the user's own, maybe shared or read-only, is only read. (A download stamps the folder it fills, and
    # a cache without a stamp is hashed once on its next use and stamped then.)
    stamp = dest.resolve() == cache.resolve()
    if not args.verify:
        try:  # before any download: the folder must be able to take it
            writable_output(dest, "--dest", folder=True)
        except CoreError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    if env and Path(env).expanduser().resolve() != dest.resolve() and not args.verify:
        print(f"note: {store.ENV_VAR}={env} is set, so the project reads data from there, not from {dest}",
              file=sys.stderr)
    status = 0
    for name in names:
        try:
            problems = store.verify(dest, name)
            if not problems:
                try:
                    if stamp:
                        store.mark_verified(dest, name)
                except OSError:
                    pass  # e.g. a read-only cache: still verified, only not stamped
                print(f"{name}: present and verified in {dest / name}", file=sys.stderr)
                continue
            if args.verify:
                print(f"{name}: {len(problems)} problem(s) in {dest / name}:", file=sys.stderr)
                for p in problems[:20]:
                    print(f"  {p}", file=sys.stderr)
                if len(problems) > 20:
                    print(f"  ... and {len(problems) - 20} more", file=sys.stderr)
                status = 1
                continue
            print(f"{name}: downloading from {store.load_manifest()['datasets'][name]['url']}", file=sys.stderr)
            bar = store.TerminalProgress()
            try:
                folder = store.fetch(name, dest, progress=bar)
            finally:
                bar.close()
            print(f"{name}: downloaded and verified into {folder}", file=sys.stderr)
        except KeyboardInterrupt:
            print(f"{name}: interrupted; nothing was written", file=sys.stderr)
            return 130
        except (store.DownloadError, store.DownloadCancelled, ArtifactError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            status = 1
    return status


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Add the ``fetch-data`` sub-command to an ``argparse`` sub-parsers object; return its parser.

    The parser's ``func`` default is :func:`run_fetch_data`, so a main can do ``return args.func(args)``.
    Running the command is the user's consent to use the network.
    """
    parser = subparsers.add_parser(
        "fetch-data",
        help="download (and verify) the public upstream data",
        description="Download the public upstream datasets into a local folder, verifying every SHA-256 "
        f"against the project's manifest. The project finds them there (or wherever {store.ENV_VAR} points).",
    )
    parser.add_argument("--dataset", choices=(*store.DATASETS, "all"), default="all",
                        help="which dataset (default all)")
    parser.add_argument("--dest", metavar="DIR", default=None,
                        help=f"data root to fill or check (default the per-user cache, {store.default_cache_dir()}; "
                             f"with --verify, the folder {store.ENV_VAR} names if it is set)")
    parser.add_argument("--verify", action="store_true", help="only check the files already there; no network")
    parser.set_defaults(func=run_fetch_data)
    return parser
