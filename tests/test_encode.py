"""`stars encode` / encode_store: one row per valid node, joinable to the store, equal to the
model applied to each window alone, and a clear error for a dataset the run never saw."""

import numpy as np
import pytest
import torch

from stars.encode import encode_pairs, encode_store, read_latents
from stars.errors import UserError
from stars.model.testing import make_batch, random_scenarios, synthetic_info
from stars.store import Store, write_store
from stars.train import load_run, pretrain

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    d = tmp_path_factory.mktemp("enc")
    info = synthetic_info("alpha", d_v=5, robot_attrs=True, window_steps=8)
    store = write_store(d / "a.h5", info, random_scenarios(14, info, 8, seed=1),
                        split_fractions=(0.6, 0.2, 0.2), seed=0)
    other_info = synthetic_info("gamma", window_steps=8)
    other = write_store(d / "g.h5", other_info, random_scenarios(4, other_info, 8, seed=2))
    run = pretrain([str(store)], "tiny-he", d / "run", seed=0, epochs=1, progress=False)
    return run, store, other


def test_latents_join_back_and_equal_per_window_model(trained):
    run, store, _ = trained
    model, cfg, scaler, _ = load_run(run)
    lat = encode_store((model, cfg, scaler, None), store, batch_size=3, with_pairs=True)
    with Store(store) as s:
        assert len(lat) == int(s.num_agents.sum())
        assert lat.mu.dtype == np.float32 and lat.mu.shape[1] == cfg.d_latent
        for w in (0, 5, 13):
            sc = s[w]
            rows = lat.window == w
            assert np.array_equal(lat.node[rows], np.arange(sc.num_agents))
            assert np.array_equal(lat.tau[rows], sc.tau)
            with torch.no_grad():
                out = model(make_batch([sc], s.info, scaler=scaler))
            np.testing.assert_allclose(lat.mu[rows], out["mu"][0].numpy(), rtol=1e-4, atol=1e-5)
            prow = lat.pairs.window == w
            valid = sc.valid[:, None] & sc.valid[None] & ~np.eye(sc.num_agents, dtype=bool)[..., None]
            assert prow.sum() == valid.any(-1).sum()
    pairs = encode_pairs(run, store, split="test")
    with Store(store) as s:
        assert set(np.unique(pairs.window)) == set(s.indices("test"))


def test_unknown_dataset_is_a_user_error(trained):
    run, _, other = trained
    with pytest.raises(UserError, match="gamma"):
        encode_store(run, other)


def test_cli_writes_latents(trained, tmp_path, capsys):
    from stars.cli import main

    run, store, _ = trained
    out = tmp_path / "lat.h5"
    assert main(["encode", "--run", str(run), "--data", str(store), "--out", str(out),
                 "--split", "val", "--no-progress"]) == 0
    assert "wrote" in capsys.readouterr().out
    lat = read_latents(out)
    ref = encode_store(run, store, split="val")
    np.testing.assert_array_equal(lat.mu, ref.mu)
    np.testing.assert_array_equal(lat.window, ref.window)


def test_existing_output_needs_force_and_force_replaces_only_latents(trained, tmp_path, capsys):
    import hashlib

    from stars.cli import main

    run, store, _ = trained
    out = tmp_path / "lat.h5"
    argv = ["encode", "--run", str(run), "--data", str(store), "--out", str(out), "--no-progress"]
    assert main(argv + ["--split", "val"]) == 0
    capsys.readouterr()
    val = hashlib.sha256(out.read_bytes()).hexdigest()
    assert main(argv) == 2  # refused before any work: the file keeps the val latents
    err = capsys.readouterr().err
    assert "exists; pass --force" in err and err.count("\n") == 1
    assert hashlib.sha256(out.read_bytes()).hexdigest() == val
    assert main(argv + ["--force"]) == 0
    assert len(read_latents(out).mu) == len(encode_store(run, store).mu)  # now every window
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lat.h5"]  # nothing else made or left
    # --force replaces only a latents file: never another file, a folder, or the store itself
    other = tmp_path / "notes.h5"
    other.write_text("not latents")
    for target, needle in [(other, "not a latents file"), (tmp_path, "is a folder"), (store, "is the store")]:
        before = target.read_bytes() if target.is_file() else None
        assert main(["encode", "--run", str(run), "--data", str(store), "--out", str(target), "--force"]) == 2
        assert needle in capsys.readouterr().err
        if before is not None:
            assert target.read_bytes() == before


@pytest.mark.parametrize("verb", ["pretrain", "encode", "view"])
def test_help_shows_every_default(verb):
    """Each option that takes a value (and each flag) says its default in --help."""
    import importlib

    from stars.cli import VERBS, build_parser

    _, subs = build_parser()
    parser = subs[verb]
    importlib.import_module(VERBS[verb][0]).add_arguments(parser)
    missing = [a.option_strings[0] for a in parser._actions
               if a.option_strings and a.option_strings[0] != "-h" and not a.required
               and "(default:" not in (a.help or "")]
    assert not missing, missing
    text = parser.format_help()
    assert "(default: cpu-he)" in text if verb == "pretrain" else "(default:" in text
