"""Atomic file output: write to a temporary name in the target folder, then rename.

An interrupted or failed write leaves no partial file and the previous version intact. Every
writer in STARS (stores, scalers, checkpoints, reports) goes through these helpers.

Temporaries are named ``.<target>.stars-tmp-<host>-<pid>-<random>`` (``host``: 8 hex digits
of a hash of the host name; ``pid``: the writing process), so that one left behind by a hard
kill is recognisable as ours and as stale (its process is gone): a new write of the same
target removes such leftovers of that target, and ``stars clean DIR`` removes them anywhere
below ``DIR`` (:mod:`stars.commands.clean`). Nothing else is ever removed.

A failed write (disk full, file too large, permission) raises an ``OSError`` whose
``filename`` is the target path, never the temporary name.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

TEMP_MARK = "stars-tmp"
"""The fixed part of every temporary name (``.<target>.stars-tmp-<host>-<pid>-<random>``)."""

_OURS = re.compile(r"^\.(?P<target>.+)\.stars-tmp-(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-[a-z0-9_]{8}$")
# Names STARS used before this scheme (no host; most without a pid): recognised by their exact
# shape only, and treated as stale only after a quiet period (see stars.commands.clean).
_LEGACY = (
    re.compile(r"^\.(?P<target>.+)\.[a-z0-9_]{8}\.tmp$"),        # tempfile.mkstemp / mkdtemp
    re.compile(r"^\.(?P<target>.+)\.tmp-(?P<pid>\d+)$"),        # rerun recordings
    re.compile(r"^\.eval-scratch-[a-z0-9_]{8}$"),                # evaluate's scratch folder
)


def current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def host_tag() -> str:
    """8 hex digits naming this host in temporary names (a pid only means something on its host)."""
    return hashlib.blake2b(socket.gethostname().encode(), digest_size=4).hexdigest()


def pid_alive(pid: int) -> bool:
    """Whether a process with this id runs on this host (a zombie or another user's counts)."""
    if pid == os.getpid():
        return True
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OverflowError, OSError):
        return False
    return True


@dataclass(frozen=True)
class Temporary:
    """What a temporary's name says about it."""

    target: str | None
    """The name it would have been renamed to (``None`` for evaluate's scratch folders)."""
    host: str | None
    """The writer's :func:`host_tag` (``None`` for names from before this scheme)."""
    pid: int | None
    """The writer's process id, when the name holds one."""
    legacy: bool
    """A name from before this scheme (no host tag)."""

    def stale(self) -> bool | None:
        """``True``: its writer is gone; ``False``: it still runs; ``None``: cannot tell here
        (another host, or a name without pid)."""
        if self.legacy or self.host != host_tag() or self.pid is None:
            return None
        return not pid_alive(self.pid)


def parse_temporary(name: str) -> Temporary | None:
    """The :class:`Temporary` a file or folder name denotes, or ``None`` if it is not ours."""
    m = _OURS.match(name)
    if m:
        return Temporary(m["target"], m["host"], int(m["pid"]), legacy=False)
    for pat in _LEGACY:
        m = pat.match(name)
        if m:
            d = m.groupdict()
            return Temporary(d.get("target"), None, int(d["pid"]) if d.get("pid") else None, legacy=True)
    return None


def target_name(path: str | os.PathLike) -> str:
    """``path`` as the user knows it: a temporary's name (anywhere in the path) is replaced by
    its target's, or the path is cut at its folder when the temporary has no target (for error
    messages: the user never named the temporary)."""
    parts = list(Path(os.fsdecode(path)).parts)
    for k, part in enumerate(parts):
        t = parse_temporary(part)
        if t is None:
            continue
        if not t.target:
            return str(Path(*parts[:k])) if k else "."
        parts[k] = t.target
    return str(Path(*parts)) if parts else os.fsdecode(path)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    else:
        p.unlink()


def sweep_stale(path: str | os.PathLike) -> list[Path]:
    """Remove this host's stale temporaries of ``path`` (their writer is gone); best effort.

    Only names of this scheme whose target is ``path``'s name and whose pid is not running are
    touched. Returns what was removed.
    """
    path = Path(path)
    prefix = f".{path.name}.{TEMP_MARK}-{host_tag()}-"
    removed = []
    try:
        entries = [e for e in os.scandir(path.parent) if e.name.startswith(prefix)]
    except OSError:
        return removed
    for e in entries:
        t = parse_temporary(e.name)
        if t is None or t.target != path.name or t.stale() is not True:
            continue
        try:
            _remove(Path(e.path))
            removed.append(Path(e.path))
        except OSError:
            pass
    return removed


def _prefix(path: Path) -> str:
    return f".{path.name}.{TEMP_MARK}-{host_tag()}-{os.getpid()}-"


def _named(e: OSError, path: Path) -> OSError:
    """The same error, naming ``path`` (the target) instead of a temporary or nothing."""
    return OSError(e.errno, e.strerror or os.strerror(e.errno or 0) or str(e), str(path))


def _prepare(path: Path) -> None:
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder; expected a file name", str(path))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError as e:  # a parent is a file
        raise NotADirectoryError(errno.ENOTDIR, "a parent of this path is a file", e.filename or str(path)) from None
    sweep_stale(path)


def make_temp_file(path: str | os.PathLike) -> str:
    """Create an empty temporary file beside ``path`` (mode 0600) and return its name."""
    path = Path(path)
    _prepare(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_prefix(path), suffix="")
    except OSError as e:
        raise _named(e, path) from None
    os.close(fd)
    return tmp


def make_temp_dir(path: str | os.PathLike) -> Path:
    """Create an empty temporary folder beside ``path`` (mode 0700) and return it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "exists and is not a folder", str(path))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError as e:
        raise NotADirectoryError(errno.ENOTDIR, "a parent of this path is a file", e.filename or str(path)) from None
    sweep_stale(path)
    try:
        return Path(tempfile.mkdtemp(dir=path.parent, prefix=_prefix(path), suffix=""))
    except OSError as e:
        raise _named(e, path) from None


def publish(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """Give ``tmp`` ordinary permissions (``mkstemp`` makes it 0600) and rename it to ``path``."""
    os.chmod(tmp, 0o666 & ~current_umask())
    os.replace(tmp, path)


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """Yield a temporary path next to ``path``; on success it replaces ``path``.

    On any exception (KeyboardInterrupt included) the temporary file is removed and ``path``
    is untouched; an ``OSError`` of the write names ``path``.
    """
    path = Path(path)
    tmp = make_temp_file(path)
    try:
        yield tmp
        publish(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        if e.filename is None or os.fsdecode(e.filename) == tmp:
            raise _named(e, path) from None
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)
    return Path(path)


def write_json_atomic(path: str | os.PathLike, obj, **dumps_kwargs) -> Path:
    dumps_kwargs.setdefault("indent", 1)
    return write_text_atomic(path, json.dumps(obj, **dumps_kwargs) + "\n")


# --------------------------------------------------------------------------- HDF5

_pwrite = os.pwrite  # module attributes so that a test can make the disk fill up


class _Sink:
    """The file object under h5py's ``fileobj`` driver for a file being written.

    With HDF5's own driver a failed write (disk full, ``RLIMIT_FSIZE``) leaves the file half
    closed: every later close fails again, h5py prints each failure from object destructors,
    and the library's exit handler crashes the interpreter (SIGSEGV) flushing it once more.
    An exception raised here would not do better: h5py calls the driver from destructors too,
    where it cannot propagate. So the first failure is only kept (:attr:`error`), and from then
    on writes are dropped: HDF5 sees a working file and closes it normally; the writer checks
    :func:`check_write` between blocks and :func:`atomic_h5` raises the kept error at the end.
    """

    def __init__(self, path: str):
        self._fd = os.open(path, os.O_RDWR | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0))
        self._pos = 0
        self.error: OSError | None = None
        self._dropping = False

    def discard(self) -> None:
        """Drop every write from now on (the file will be removed)."""
        self._dropping = True

    def seek(self, pos: int, whence: int = 0) -> int:
        if whence == os.SEEK_SET:
            self._pos = pos
        elif whence == os.SEEK_CUR:
            self._pos += pos
        else:
            self._pos = os.fstat(self._fd).st_size + pos
        return self._pos

    def tell(self) -> int:
        return self._pos

    def read(self, n: int = -1) -> bytes:
        try:
            b = os.pread(self._fd, n, self._pos)
        except OSError:
            if not self._dropping:
                raise
            b = b""
        if self._dropping and len(b) < n:
            b += bytes(n - len(b))
        self._pos += len(b)
        return b

    def write(self, b) -> int:
        mv = memoryview(b).cast("B")
        if not self._dropping:
            done = 0
            try:
                while done < len(mv):  # a short write is not an error: write the rest
                    done += _pwrite(self._fd, mv[done:], self._pos + done)
            except OSError as e:
                self.error, self._dropping = e, True
        self._pos += len(mv)
        return len(mv)

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else size
        if not self._dropping:
            try:
                os.ftruncate(self._fd, size)
            except OSError as e:
                self.error, self._dropping = e, True
        return size

    def flush(self) -> None:
        pass  # nothing is buffered here

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@contextmanager
def atomic_h5(path: str | os.PathLike, **file_kwargs):
    """``with atomic_h5(path) as h5:`` write a new HDF5 file atomically (see :func:`atomic_path`).

    A failed write, at any point up to the final close, raises ``OSError`` naming ``path``
    (e.g. ``[Errno 28] No space left on device``) after the partial file is removed; no HDF5
    error stack is printed and the interpreter does not crash at exit. ``file_kwargs`` go to
    ``h5py.File`` (``libver``, ``track_order``, ...).
    """
    import h5py

    path = Path(path)
    with atomic_path(path) as tmp:
        sink = _Sink(tmp)
        try:
            h5 = None
            try:
                h5 = h5py.File(sink, "w", **file_kwargs)
                h5._stars_sink = sink
                yield h5
                h5.close()  # the last metadata and chunks go out here: it may fail too
            except BaseException as e:
                sink.discard()
                if h5 is not None:
                    try:
                        h5.close()
                    except Exception:  # noqa: BLE001 - the file is being discarded; the cause is re-raised
                        pass
                if sink.error is not None and isinstance(e, Exception):
                    raise _named(sink.error, path) from None
                raise
        finally:
            sink.close()
        if sink.error is not None:  # a failure h5py reported only to a destructor
            raise _named(sink.error, path)


def check_write(h5) -> None:
    """Raise the first failed write of a file from :func:`atomic_h5` (call it between blocks,
    so a full disk stops the writer early instead of at the end)."""
    sink = getattr(h5, "_stars_sink", None)
    if sink is not None and sink.error is not None:
        raise sink.error
