"""Bad inputs and OS faults, one row each: exit 2, one line on stderr naming the problem, no
traceback, and no file changed (every file under the watched folders has the same bytes, and
nothing appeared or vanished).

To add a case, append a row to ``ROWS``: ``(id, argv builder, expected)``, where the builder
gets the shared inputs (:class:`Inputs`) and returns the ``stars`` arguments, and
``expected`` is a regular expression the error line must match. An optional fourth element
(a dict) takes ``fsize`` (run in a subprocess under ``RLIMIT_FSIZE`` of that many bytes, the
way a full disk fails a write), ``subprocess`` (run as a separate process anyway) and
``needs`` (modules that must be importable, else the row is skipped).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from stars import cli

REPO = Path(__file__).resolve().parents[1]
DENIED = r"(Permission denied|Operation not permitted)"


# --------------------------------------------------------------------------- shared checker

def snapshot(folders) -> dict[str, str]:
    """Every file and folder below ``folders``: relative path -> sha256 of its bytes (or "dir")."""
    out = {}
    for top in folders:
        top = Path(top)
        for root, dirs, files in os.walk(top):
            for d in dirs:
                out[str(Path(root, d).relative_to(top.parent))] = "dir"
            for f in files:
                p = Path(root, f)
                out[str(p.relative_to(top.parent))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def shown_lines(err: str) -> list[str]:
    """The lines a terminal would show (a progress bar redrawn with \\r counts as what it ends as)."""
    lines = []
    for line in err.split("\n"):
        line = line.rsplit("\r", 1)[-1]
        if line.strip():
            lines.append(line)
    return lines


def _limit_fsize(nbytes: int):
    def set_limit():
        import resource

        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

    return set_limit


def run_stars(argv: list[str], fsize: int | None = None, separate: bool = False) -> tuple[int, str]:
    """``(exit code, stderr)`` of ``stars ARGV``: in this process, or as a subprocess (with a
    file size limit when ``fsize`` is given; a crash then shows as a negative exit code)."""
    if fsize is not None or separate:
        env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
        # bytes, not text: text mode would turn a progress bar's \r into line breaks
        r = subprocess.run([sys.executable, "-m", "stars.cli", *argv], capture_output=True, env=env,
                           preexec_fn=_limit_fsize(fsize) if fsize else None, timeout=300)
        return r.returncode, r.stderr.decode(errors="replace")
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = cli.main(argv)
        except SystemExit as e:  # argparse
            rc = e.code
    return rc, err.getvalue()


def check_bad_input(argv: list[str], expected: str, watch, fsize: int | None = None, separate: bool = False):
    """The contract for a bad input: exit 2, one line ``stars VERB: error: ...`` matching
    ``expected``, no traceback, and no file under ``watch`` changed."""
    before = snapshot(watch)
    rc, err = run_stars(argv, fsize, separate)
    after = snapshot(watch)
    lines = shown_lines(err)
    assert rc == 2, f"exit {rc}; stderr:\n{err}"
    assert "Traceback" not in err, err
    assert len(lines) == 1, f"{len(lines)} lines on stderr:\n{err}"
    assert re.match(r"stars [a-z]+( [a-z-]+)?: error: ", lines[0]), lines[0]
    assert re.search(expected, lines[0]), f"{expected!r} not in {lines[0]!r}"
    assert after == before, f"files changed: {sorted(set(after.items()) ^ set(before.items()))}"


# --------------------------------------------------------------------------- shared inputs

def _replace(h5, name, data):
    del h5[name]
    h5.create_dataset(name, data=data)


# name -> edit of a good toy store, made with h5py directly
BAD_STORES = {
    "string-tracks": lambda h5: _replace(h5, "step/tracks", np.full(h5["step/tracks"].shape, b"x", "S1")),
    "tau-2d": lambda h5: _replace(h5, "agent/tau", np.stack([h5["agent/tau"][()]] * 2, axis=1)),
    "garbage-meta": lambda h5: _replace(h5, "meta", np.full(h5["meta"].shape, 0xFF, np.uint8)),
    "garbage-info": lambda h5: h5.attrs.__setitem__("info", "{not json"),
    "type-codes-out-of-vocabulary": lambda h5: _replace(h5, "agent/tau", np.full(h5["agent/tau"].shape, 7, np.int16)),
    "node-labels-99": lambda h5: _replace(h5, "agent/node_labels",
                                          np.full(h5["agent/node_labels"].shape, 99, np.int16)),
    "graph-labels-99": lambda h5: _replace(h5, "window/graph_labels",
                                           np.full(h5["window/graph_labels"].shape, 99, np.int16)),
    "nan-tracks": lambda h5: _replace(h5, "step/tracks", np.full(h5["step/tracks"].shape, np.nan, np.float32)),
}


def _readonly_folder(base: Path) -> Path | None:
    """A folder nobody can create files in: a 0555 folder, or for root (who ignores modes)
    sysfs, which refuses new files even to root."""
    if os.geteuid() != 0:
        ro = base / "readonly"
        ro.mkdir()
        ro.chmod(0o555)
        return ro
    sys_dir = Path("/sys")
    try:
        (sys_dir / ".stars-probe").touch()
    except OSError:
        return sys_dir
    (sys_dir / ".stars-probe").unlink()
    return None


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A toy store, a 1-epoch run on it, a CSV, bad stores and bad TOML files (read-only
    during the tests: every row watches this folder)."""
    import torch

    from evaluation.testing import toy_info, toy_scenarios, write_toy_store
    from stars.store import write_store
    from stars.train import pretrain

    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("bad-inputs")
    d = base / "in"
    d.mkdir()
    data = write_toy_store(d / "toy.h5", num=30)
    run = pretrain([str(data)], "tiny-he", d / "run", seed=0, epochs=1, progress=False)
    other = write_store(d / "other.h5", toy_info("other"), toy_scenarios(4, seed=1))
    bad = {}
    for name, edit in BAD_STORES.items():
        bad[name] = d / f"bad-{name}.h5"
        shutil.copy(data, bad[name])
        with h5py.File(bad[name], "r+") as h5:
            edit(h5)
    csv = d / "tracks.csv"
    csv.write_text("group,time,agent,x,y,type\n" + "".join(
        f"g,{t / 5:.1f},{a},{t * 0.1 + a:.2f},{a:.1f},{'robot' if a == 0 else 'human'}\n"
        for t in range(12) for a in range(3)))
    (d / "latin1.toml").write_bytes(b'name = "caf\xe9"\n')
    (d / "deep.toml").write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    (d / "a-folder").mkdir()
    (d / "a-folder.rrd").mkdir()
    (d / "a-file").write_text("not a run folder\n")
    ro = _readonly_folder(base)
    yield SimpleNamespace(dir=d, data=str(data), run=str(run), other=str(other), bad={k: str(v) for k, v in bad.items()},
                          csv=str(csv), ro=ro, folder=str(d / "a-folder"), file=str(d / "a-file"))
    if ro is not None and ro.is_relative_to(base):
        ro.chmod(0o755)


def _ro(c, name: str) -> str:
    if c.ro is None:
        pytest.skip("no folder here refuses new files (root without sysfs)")
    return str(c.ro / name)


# --------------------------------------------------------------------------- rows

def _generate(out, *extra):
    return ["generate", "--out", out, "--count", "2", "--no-progress", *extra]


def _import(c, out):
    return ["import", "csv", c.csv, "--out", out, "--window", "1", "--rate", "5", "--stride", "1"]


def _encode(c, out):
    return ["encode", "--run", c.run, "--data", c.data, "--out", out, "--no-progress", "--threads", "1"]


def _pretrain(c, out):
    return ["pretrain", "--data", c.data, "--config", "tiny-he", "--out", out, "--epochs", "1",
            "--no-progress", "--threads", "1"]


def _evaluate(c, out):
    return ["evaluate", "--run", c.run, "--data", c.data, "--out", out, "--seeds", "1", "--baseline-seeds", "1",
            "--fractions", "1", "--no-progress", "--no-plots", "--tasks", "cause"]


def _view(c, out):
    return ["view", c.data, "--out", out]


def _merge(c, out):
    return ["merge", c.data, c.data, "--out", out]


VIEWER = {"needs": ("rerun",)}

ROWS = [
    # -- OS errors: read-only output folder, --out a folder or a file, a path under /proc, a full disk
    ("generate-readonly-folder", lambda c: _generate(_ro(c, "x.h5")), DENIED),
    ("import-readonly-folder", lambda c: _import(c, _ro(c, "x.h5")), DENIED),
    ("encode-readonly-folder", lambda c: _encode(c, _ro(c, "x.h5")), DENIED),
    ("pretrain-readonly-folder", lambda c: _pretrain(c, _ro(c, "run")), DENIED),
    ("evaluate-readonly-folder", lambda c: _evaluate(c, _ro(c, "report")), DENIED),
    ("view-readonly-folder", lambda c: _view(c, _ro(c, "x.rrd")), DENIED, VIEWER),
    ("merge-readonly-folder", lambda c: _merge(c, _ro(c, "x.h5")), DENIED),
    ("generate-out-is-a-folder", lambda c: _generate(c.folder), r"a-folder is a folder"),
    ("import-out-is-a-folder", lambda c: _import(c, c.folder), r"a-folder: is a folder"),
    ("encode-out-is-a-folder", lambda c: _encode(c, c.folder), r"a-folder: is a folder"),
    ("view-out-is-a-folder", lambda c: _view(c, c.folder + ".rrd"), r"a-folder\.rrd: is a folder", VIEWER),
    ("merge-out-is-a-folder", lambda c: _merge(c, c.folder), r"a-folder: is a folder"),
    ("pretrain-out-is-a-file", lambda c: _pretrain(c, c.file), r"a-file: exists and is not a folder"),
    ("generate-under-proc", lambda c: _generate("/proc/self/stars/x.h5"), r"/proc/self/stars(/x\.h5)?: No such file"),
    ("info-of-a-proc-file", lambda c: ["info", "/proc/self/status"], r"/proc/self/status: not a readable HDF5 file"),
    # RLIMIT_FSIZE fails a write as a full disk does; HDF5 used to print ~180 lines from object
    # destructors and crash the interpreter at exit (SIGSEGV, exit 139)
    ("generate-disk-full", lambda c: _generate(str(c.dir / "full.h5")), r"full\.h5: File too large",
     {"fsize": 20000}),
    ("import-disk-full", lambda c: _import(c, str(c.dir / "full.h5")), r"full\.h5: File too large",
     {"fsize": 2000}),
    ("merge-disk-full", lambda c: _merge(c, str(c.dir / "full.h5")), r"full\.h5: File too large",
     {"fsize": 20000}),
    # -- stores checked by value: `info` and `merge` of stores crafted with h5py
    *[(f"info-{name}", lambda c, n=name: ["info", c.bad[n]], expect) for name, expect in {
        "string-tracks": r"corrupt store: step/tracks has dtype \|S1, expected floating-point",
        "tau-2d": r"corrupt store: agent/tau has shape \[\d+, 2\], expected \[\*\]",
        "garbage-meta": r"invalid values: meta: 30 windows whose metadata is not a JSON object",
        "garbage-info": r"corrupt store: dataset info attribute unreadable",
        "type-codes-out-of-vocabulary": r"agent/tau: \d+ type codes outside the vocabulary \['robot', 'human'\] "
                                        r"\(first: window 0, agent 0, code 7\)",
        "node-labels-99": r"agent/node_labels: \d+ 'cause' labels outside -1\.\.2 \(first: window 0, agent 0, value 99\)",
        "graph-labels-99": r"window/graph_labels: 30 'fast' labels outside -1\.\.1",
        "nan-tracks": r"step/tracks: \d+ non-finite values at valid steps \(first: window 0, agent 0, step 0",
    }.items()],
    *[(f"merge-{name}", lambda c, n=name: ["merge", c.data, c.bad[n], "--out", str(c.dir / "merged.h5")],
       re.escape(f"bad-{name}.h5: ") + r"(corrupt|invalid) store") for name in BAD_STORES],
    ("merge-other-dataset", lambda c: ["merge", c.data, c.other, "--out", str(c.dir / "merged.h5")],
     r'other\.h5: not the dataset of .*toy\.h5 \(name: "other" vs "toy"\)'),
    ("merge-negative-seed", lambda c: ["merge", c.data, c.data, "--out", str(c.dir / "merged.h5"),
                                       "--split-seed", "-1"], r"--split-seed: expected a whole number >= 0, got '-1'"),
    # -- TOML and options
    ("scenarios-not-utf8", lambda c: ["scenarios", "--scenarios-dir", str(c.dir / "latin1.toml")],
     r"latin1\.toml: not UTF-8 text \(byte 0xe9 on line 1\)"),
    ("generate-deeply-nested-toml", lambda c: _generate(str(c.dir / "x.h5"), "--scenarios-dir", str(c.dir / "deep.toml")),
     r"deep\.toml: not valid TOML \(arrays or tables nested too deeply\)"),
    ("generate-scenarios-comma", lambda c: _generate(str(c.dir / "x.h5"), "--scenarios", ","),
     r"--scenarios: no family named in ','"),
    # -- stars clean
    ("clean-missing-folder", lambda c: ["clean", str(c.dir / "nowhere")], r"nowhere: no such folder"),
    ("clean-a-file", lambda c: ["clean", c.file], r"a-file: not a folder"),
    ("clean-negative-age", lambda c: ["clean", str(c.dir), "--older-than", "-1"],
     r"--older-than: expected a number of hours >= 0"),
]


@pytest.mark.parametrize("row", [pytest.param(r, id=r[0]) for r in ROWS])
def test_bad_input(inputs, row):
    name, build, expected, *rest = row
    opts = rest[0] if rest else {}
    for module in opts.get("needs", ()):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{module} is not installed")
    argv = build(inputs)
    check_bad_input(argv, expected, watch=[inputs.dir], fsize=opts.get("fsize"),
                    separate=opts.get("subprocess", False))
