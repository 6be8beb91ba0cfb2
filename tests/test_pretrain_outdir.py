"""`stars pretrain --out` never writes beside or over files stars did not write there."""

from __future__ import annotations

import os

import pytest

from stars.cli import main


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    import sim.generate as gen

    d = tmp_path_factory.mktemp("data")
    return gen.generate_store(gen.GenerateConfig(out=d / "s.h5", count=6, seed=0, progress=False)).path


def snapshot(folder):
    return {p.name: (p.read_bytes(), os.stat(p).st_mtime_ns) for p in folder.iterdir() if p.is_file()}


@pytest.mark.parametrize("seeds", [None, "2"])
@pytest.mark.parametrize("names", [("notes.txt",), ("config.json", "notes.txt")])
def test_a_folder_of_user_files_is_refused_and_untouched(store, tmp_path, capsys, seeds, names):
    out = tmp_path / "mine"
    out.mkdir()
    for n in names:
        (out / n).write_text(f"{n}: keep me")
    before = snapshot(out)
    argv = ["pretrain", "--data", str(store), "--config", "tiny-he", "--epochs", "1", "--out", str(out),
            "--no-progress", "--threads", "1"] + (["--seeds", seeds] if seeds else [])
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "Traceback" not in err[0]
    assert snapshot(out) == before and sorted(p.name for p in out.iterdir()) == list(names)


def test_a_run_folder_lists_what_pretrain_wrote(store, tmp_path):
    from stars.outdir import read_marker

    out = tmp_path / "run"
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--epochs", "1", "--out", str(out),
                 "--no-progress", "--threads", "1"]) == 0
    marker = read_marker(out)
    present = {p.name for p in out.iterdir()} - {".stars-written.json"}
    assert present <= set(marker) and set(marker.values()) == {"pretrain"}
