"""``stars clean DIR``: remove the temporary files and folders that killed runs left behind.

Every writer in STARS writes beside its target under a recognisable name and renames when
done (:mod:`stars.io`); SIGKILL or a power cut can leave such a temporary behind. This verb
walks ``DIR`` (not following links) and removes only names of that scheme:

- ``.<target>.stars-tmp-<host>-<pid>-<random>``: removed when ``<host>`` is this machine and
  process ``<pid>`` is not running; kept while it runs. One written on another machine (a
  shared file system) cannot be checked from here and follows the next rule.
- names without a checkable writer (another host; the names STARS used before this scheme:
  ``.<target>.<8 random>.tmp``, ``.<target>.tmp-<pid>``, ``.eval-scratch-<8 random>``):
  removed once nothing in them changed for ``--older-than`` hours (default 24).

Nothing else is touched: no user file, no link, no previous report. ``--dry-run`` lists what
would be removed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
from pathlib import Path

from stars.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="folder to clean (searched recursively), e.g. runs/ or data/")
    parser.add_argument("--dry-run", action="store_true", help="only list what would be removed")
    parser.add_argument("--older-than", default="24", metavar="HOURS",
                        help="age after which a temporary whose writer cannot be checked from this "
                             "machine counts as stale (default 24)")


def _last_change(path: Path) -> float:
    """Newest modification time of ``path`` and, for a folder, anything inside it."""
    newest = path.lstat().st_mtime
    if path.is_dir() and not path.is_symlink():
        for root, dirs, files in os.walk(path):
            for name in dirs + files:
                try:
                    newest = max(newest, os.lstat(os.path.join(root, name)).st_mtime)
                except OSError:
                    pass
    return newest


def _size(path: Path) -> int:
    if not path.is_dir():
        return path.lstat().st_size
    total = 0
    for root, _, files in os.walk(path):
        for name in files:
            try:
                total += os.lstat(os.path.join(root, name)).st_size
            except OSError:
                pass
    return total


def find_temporaries(root: str | os.PathLike, older_than_s: float = 24 * 3600.0,
                     now: float | None = None) -> list[tuple[Path, bool, str]]:
    """``(path, stale, why)`` for every temporary of ours below ``root``, in walk order."""
    from stars.io import parse_temporary

    now = time.time() if now is None else now
    found = []
    for top, dirs, files in os.walk(root):
        for name in sorted(dirs) + sorted(files):
            t = parse_temporary(name)
            if t is None:
                continue
            path = Path(top) / name
            if path.is_symlink():
                continue  # we never write links: not ours
            state = t.stale()
            if state is True:
                found.append((path, True, f"its writer, process {t.pid}, is gone"))
            elif state is False:
                found.append((path, False, f"process {t.pid} is still writing it"))
            else:
                age = now - _last_change(path)
                who = "written on another machine" if not t.legacy else "named before writers recorded their process"
                if age >= older_than_s:
                    found.append((path, True, f"{who}; unchanged for {age / 3600:.1f} h"))
                else:
                    found.append((path, False, f"{who}; changed {age / 3600:.1f} h ago"))
        dirs[:] = sorted(d for d in dirs if parse_temporary(d) is None and not (Path(top) / d).is_symlink())
    return found


def run(args) -> int:
    root = Path(args.dir)
    if not root.exists():
        raise UserError(f"{root}: no such folder")
    if not root.is_dir():
        raise UserError(f"{root}: not a folder")
    try:
        hours = float(args.older_than)
    except ValueError:
        hours = float("nan")
    if not hours >= 0:
        raise UserError(f"--older-than: expected a number of hours >= 0, got {args.older_than!r}")
    removed = kept = freed = 0
    failed: list[str] = []
    for path, stale, why in find_temporaries(root, hours * 3600.0):
        if not stale:
            kept += 1
            print(f"kept          {path} ({why})")
            continue
        size = _size(path)
        if args.dry_run:
            print(f"would remove  {path} ({size / 1e6:.2f} MB; {why})")
        else:
            try:
                if path.is_dir():
                    shutil.rmtree(path)
                else:
                    path.unlink()
            except OSError as e:
                failed.append(f"{path}: {e.strerror or e}")
                print(f"not removed   {path} ({e.strerror or e})")
                continue
            print(f"removed       {path} ({size / 1e6:.2f} MB; {why})")
        removed += 1
        freed += size
    verb = "would remove" if args.dry_run else "removed"
    print(f"{verb} {removed} stale temporaries ({freed / 1e6:.2f} MB) under {root}; kept {kept} in use or recent")
    if failed:
        raise UserError(f"could not remove {len(failed)} temporaries; first: {failed[0]}")
    return 0
