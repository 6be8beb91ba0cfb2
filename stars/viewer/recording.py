"""Open a recording stream that writes an ``.rrd`` file atomically, and the default blueprint."""

from __future__ import annotations

import errno
import os
import re
import shutil
import subprocess
import sys
import uuid
from contextlib import contextmanager
from pathlib import Path

from stars.errors import UserError
from stars.io import make_temp_file, publish
from stars.viewer import require_rerun, style

APP_ID = "stars"


def blueprint(with_latents: bool):
    """Scene on the left; latent view (when there is one) and the plots on the right."""
    import rerun.blueprint as rrb

    scene = rrb.Spatial2DView(origin=style.SCENE, name="scene")
    plots = [
        rrb.TimeSeriesView(origin=f"{style.PLOTS}/distance", name="minimum robot-person distance"),
        rrb.TimeSeriesView(origin=f"{style.PLOTS}/speed", name="speeds"),
    ]
    if with_latents:
        right = rrb.Vertical(rrb.Spatial2DView(origin=style.LATENT, name="latent (PCA)"), *plots,
                             row_shares=[2, 1, 1])
        layout = rrb.Horizontal(scene, right, column_shares=[3, 2])
    else:
        layout = rrb.Horizontal(scene, rrb.Vertical(*plots), column_shares=[3, 2])
    return rrb.Blueprint(layout, rrb.TimePanel(state="expanded"), collapse_panels=False)


@contextmanager
def open_recording(path: str | os.PathLike, name: str, with_latents: bool = False):
    """Yield a ``RecordingStream`` saving to a temporary file beside ``path``, renamed when done.

    If the body raises, the temporary file is removed and ``path`` is left as it was.
    """
    rr = require_rerun()
    path = Path(path)
    if not path.parent.exists():
        raise UserError(f"{path}: folder {path.parent} does not exist")
    tmp = Path(make_temp_file(path))  # OSError naming path if it cannot be written there
    rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
    try:
        try:
            rec.save(tmp, default_blueprint=blueprint(with_latents))
        except RuntimeError as e:  # rerun's sink failed: say why as the OS would
            raise _write_error(e, tmp, path) from None
        rec.send_recording_name(name)
        yield rec
        try:
            rec.flush()
            rec.disconnect()
        except RuntimeError as e:
            raise _write_error(e, tmp, path) from None
        publish(tmp, path)
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise


def _write_error(e: RuntimeError, tmp: Path, path: Path) -> OSError:
    """rerun reports a failed file write as a ``RuntimeError`` ("os error 27" in the message,
    or only "File-writer thread shut down prematurely"): the ``OSError`` it stands for."""
    m = re.search(r"os error (\d+)", str(e))
    if m is None:
        try:  # one more byte at the end meets the same refusal (disk full, file size limit)
            fd = os.open(tmp, os.O_WRONLY)
            try:
                os.pwrite(fd, b"\0", os.fstat(fd).st_size)
            finally:
                os.close(fd)
        except OSError as probe:
            return OSError(probe.errno, probe.strerror, str(path))
        return OSError(errno.EIO, f"the recording could not be written ({e})", str(path))
    code = int(m.group(1))
    return OSError(code, os.strerror(code), str(path))


def rerun_executable() -> str:
    """The ``rerun`` viewer executable of this environment (beside Python), else on ``PATH``."""
    exe = Path(sys.executable).parent / "rerun"
    if exe.exists():
        return str(exe)
    found = shutil.which("rerun")
    if found is None:
        raise UserError("cannot find the rerun viewer executable; install it with: pip install 'stars-socialnav[viz]'")
    return found


def open_viewer(path: str | os.PathLike) -> None:
    """Start the rerun viewer on a written recording, detached from this process."""
    subprocess.Popen([rerun_executable(), str(path)], start_new_session=True,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
