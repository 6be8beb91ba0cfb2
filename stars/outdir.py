"""Output folders: what a verb may write into, and what it may delete there.

A verb that writes a folder (``evaluate --out``, ``quickstart --out``, ``tune --out``) keeps a
marker file in it, ``.stars-written.json``, naming each top-level entry (file or folder) that
stars wrote there and which writer wrote it. The rules:

- a missing or empty folder, or one whose entries the marker lists under this writer, is
  written without ado;
- any other folder (files stars did not write, or another verb's output such as a run folder
  of ``pretrain``) is refused (:class:`UserError`) unless ``force``; with ``force`` the verb
  writes beside what is there;
- with or without ``force``, nothing that the marker does not list under the same writer is
  deleted or overwritten: an entry of the same name that is not the writer's is refused;
- ``keep_own`` writers (the quickstart) also refuse to replace their own earlier output unless
  ``force``.

Publishing is staged (:meth:`OutDir.staging`, :meth:`OutDir.publish`): the output is built in a
temporary folder beside the target and moved in at the end. Into a missing or empty folder, or
one holding only this writer's earlier output, that is one rename, so an interrupted run leaves
the previous state; next to other files, it is one rename per entry, each listed in the marker
before it is moved in. Progressive writers (the quickstart, the search) :meth:`OutDir.claim`
their entries before writing them.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from stars.errors import UserError
from stars.io import current_umask, write_json_atomic

MARKER = ".stars-written.json"
FORMAT = 1


def read_marker(folder) -> dict[str, str]:
    """``{entry: writer}`` of a folder's marker; ``{}`` when it has none or it cannot be read
    (an unreadable marker vouches for nothing)."""
    p = Path(folder) / MARKER
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError):
        return {}
    entries = d.get("entries") if isinstance(d, dict) else None
    if not isinstance(entries, dict):
        return {}
    return {str(k): str(v) for k, v in entries.items() if "/" not in str(k) and str(k) not in ("", ".", "..")}


def _write_marker(folder: Path, entries: dict[str, str]):
    write_json_atomic(folder / MARKER, {"format": FORMAT, "written_by": "stars",
                                        "entries": dict(sorted(entries.items()))}, indent=1)


def _present(folder: Path) -> list[str]:
    return sorted(n for n in os.listdir(folder) if n != MARKER)


def _remove(path: Path):
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


@dataclass
class OutDir:
    """The output folder of one verb (see the module docstring)."""

    path: Path
    writer: str
    """Who writes, e.g. ``evaluate``: the marker lists each entry under its writer."""
    force: bool = False
    """Write beside entries stars did not write (never over them)."""
    keep_own: bool = False
    """Refuse to replace this writer's own earlier output unless ``force``."""

    def __post_init__(self):
        self.path = Path(self.path)

    def check(self) -> None:
        """Refuse (UserError) a folder this writer may not write into; run it before the work."""
        p = self.path
        if p.exists() and not p.is_dir():
            raise UserError(f"{p}: exists and is not a folder; choose another --out")
        if not p.exists():
            return
        try:
            present = _present(p)
        except OSError as e:
            raise UserError(f"{p}: cannot read the folder ({e.strerror})") from None
        marker = read_marker(p)
        foreign = [n for n in present if n not in marker]
        others = [n for n in present if n in marker and marker[n] != self.writer]
        if foreign and not self.force:
            what = f"{len(foreign)} entries" if len(foreign) > 1 else "an entry"
            raise UserError(f"{p}: the folder holds {what} stars did not write ({foreign[0]!r}"
                            f"{', ...' if len(foreign) > 1 else ''}); choose another --out, or pass --force "
                            "to write beside them (nothing of theirs is deleted or overwritten)")
        if others and not self.force:  # e.g. a run folder: pretrain's files, not this verb's
            raise UserError(f"{p}: the folder holds the output of `stars {marker[others[0]]}` ({others[0]!r}"
                            f"{', ...' if len(others) > 1 else ''}); choose another --out, or pass --force "
                            "to write beside it (nothing of it is deleted or overwritten)")
        own = [n for n in present if marker.get(n) == self.writer]
        if own and self.keep_own and not self.force:
            raise UserError(f"{p}: holds the output of an earlier `stars {self.writer}` ({', '.join(own)}); "
                            "pass --force to replace it, or choose another --out")

    def _collisions(self, names, marker: dict[str, str]):
        for n in names:
            q = self.path / n
            if (q.exists() or q.is_symlink()) and marker.get(n) != self.writer:
                whose = f"`stars {marker[n]}` wrote it" if n in marker else "stars did not write it"
                raise UserError(f"{q}: exists and {whose}, so it is not replaced "
                                "(move it, or choose another --out)")

    def staging(self) -> Path:
        """A fresh temporary folder beside the target, to build the output in."""
        parent = self.path.parent
        parent.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(dir=parent, prefix=f".{self.path.name}.", suffix=".tmp"))

    def publish(self, staged: Path, replace: bool = True) -> Path:
        """Move the entries of ``staged`` into the folder (``staged`` is consumed).

        ``replace``: this writer's earlier entries that ``staged`` does not hold are removed.
        """
        staged, p = Path(staged), self.path
        self.check()
        new = _present(staged)
        entries = {n: self.writer for n in new}
        os.chmod(staged, 0o777 & ~current_umask())  # mkdtemp makes it 0700
        if not p.exists() or (p.is_dir() and not os.listdir(p)):
            _write_marker(staged, entries)
            os.replace(staged, p)  # onto a missing or an empty folder: one rename
            return p
        marker = read_marker(p)
        present = _present(p)
        self._collisions(new, marker)
        if replace and all(marker.get(n) == self.writer for n in present):
            # only this writer's earlier output: swap the folders
            _write_marker(staged, entries)
            old = p.with_name(f".{p.name}.old-{os.getpid()}")
            os.replace(p, old)
            os.replace(staged, p)
            shutil.rmtree(old, ignore_errors=True)
            return p
        stale = [n for n in present if replace and marker.get(n) == self.writer and n not in entries]
        kept = {n: w for n, w in marker.items() if n in present}
        _write_marker(p, {**kept, **entries})  # listed before they are moved in
        trash = Path(tempfile.mkdtemp(dir=p.parent, prefix=f".{p.name}.", suffix=".old"))
        try:
            for n in new:
                if (p / n).exists() or (p / n).is_symlink():
                    os.replace(p / n, trash / n)
                os.replace(staged / n, p / n)
            for n in stale:
                os.replace(p / n, trash / n)
            _write_marker(p, {n: w for n, w in {**kept, **entries}.items() if n not in stale})
        finally:
            shutil.rmtree(trash, ignore_errors=True)
            shutil.rmtree(staged, ignore_errors=True)
        return p

    def claim(self, *names: str) -> None:
        """List ``names`` in the marker as this writer's, before writing them (creates the folder).

        Refuses a name that exists and is not this writer's.
        """
        p = self.path
        p.mkdir(parents=True, exist_ok=True)
        marker = read_marker(p)
        self._collisions(names, marker)
        _write_marker(p, {**{n: w for n, w in marker.items() if w == self.writer or (p / n).exists()},
                          **{n: self.writer for n in names}})

    def clear_own(self) -> list[str]:
        """Delete this writer's earlier entries (only those the marker lists); returns their names."""
        p = self.path
        if not p.is_dir():
            return []
        marker = read_marker(p)
        gone = [n for n, w in marker.items() if w == self.writer and ((p / n).exists() or (p / n).is_symlink())]
        for n in gone:
            _remove(p / n)
        _write_marker(p, {n: w for n, w in marker.items() if w != self.writer and (p / n).exists()})
        return gone


def check_output_file(path, force: bool, what: str = "store") -> None:
    """Refuse (:class:`UserError`) to replace an existing output file unless ``force``; even with
    ``force``, only a file stars wrote (a store: an HDF5 file whose ``schema`` is ``stars.store``)
    is replaced. Run it before the work."""
    p = Path(path)
    if not p.exists() or p.is_dir():
        return  # a folder is the writers' own one-line error
    if not force:
        raise UserError(f"--out {p}: exists; pass --force to replace it, or choose another --out")
    if not _is_stars_store(p):
        raise UserError(f"--out {p}: exists and is not a {what} stars wrote, so it is not replaced "
                        "(even with --force); move it, or choose another --out")


def _is_stars_store(p: Path) -> bool:
    try:
        import h5py

        with h5py.File(p, "r") as f:
            return f.attrs.get("schema") in ("stars.store", b"stars.store")
    except Exception:  # noqa: BLE001 - not an HDF5 file we can read: not ours
        return False
