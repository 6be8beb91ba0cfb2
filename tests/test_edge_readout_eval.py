"""`stars evaluate`'s edge-aware rows: [z_r || z_i || e_ri || e_ir] per run and random encoder,
node tasks only, marked beyond the paper, off with --no-edge-readout."""

import csv
import json

import numpy as np
import pytest
import torch

import evaluation.methods as me
from evaluation.testing import write_toy_store
from stars.cli import main

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from stars.train import pretrain

    d = tmp_path_factory.mktemp("edge-eval")
    store = write_toy_store(d / "toy.h5", num=30)  # node task cause, graph task fast
    run = pretrain([str(store)], "tiny-he", d / "run-he", epochs=1, progress=False)
    return d, store, run


def _evaluate(store, run, out, extra=()):
    return main(["evaluate", "--run", str(run), "--data", str(store), "--seeds", "2", "--fractions", "0.5", "1",
                 "--baselines", "weighted-random", "random-encoder", "--bootstrap", "20", "--no-plots",
                 "--no-progress", "--out", str(out), *extra])


@pytest.fixture(scope="module")
def reports(toy):
    """The default report and the one with --no-edge-readout; the edge-aware features as computed."""
    d, store, run = toy
    seen = []
    orig = me.edge_node_readout

    def spy(mu, window, node, tau, robot, item_window, item_node, pairs):
        x = orig(mu, window, node, tau, robot, item_window, item_node, pairs)
        seen.append(dict(x=x, mu=mu, window=window, node=node, tau=tau, robot=robot,
                         item_window=np.asarray(item_window), item_node=np.asarray(item_node), pairs=pairs))
        return x

    me.edge_node_readout = spy
    try:
        assert _evaluate(store, run, d / "on") == 0
    finally:
        me.edge_node_readout = orig
    assert _evaluate(store, run, d / "off", ["--no-edge-readout"]) == 0
    load = lambda name: json.loads((d / name / "results.json").read_text())  # noqa: E731
    return d, load("on"), load("off"), seen


def test_edge_rows_for_node_tasks_only_and_marked(reports):
    d, on, _, _ = reports
    edge = {"STARS-He (edge-aware)", "Random encoder (He) (edge-aware)"}
    assert edge <= set(on["methods"])
    tasks = {(r["method"], r["task"]) for r in on["rows"]}
    assert {(m, "cause") for m in edge} <= tasks
    assert not {(m, "fast") for m in edge} & tasks  # graph task: no edge-aware rows
    # JSON: which rows go beyond the paper, and on each summary row of them
    assert set(on["beyond_paper"]) == edge
    assert all("[z_r || z_i || e_ri || e_ir]" in v for v in on["beyond_paper"].values())
    marked = {s["method"] for s in on["summary"] if s.get("beyond_paper")}
    assert marked == edge
    assert on["random_of"]["Random encoder (He) (edge-aware)"] == "STARS-He (edge-aware)"
    # Markdown: the rows carry the mark, and the footnote says they go beyond the paper
    md = (d / "on" / "report.md").read_text()
    assert "| STARS-He (edge-aware) † |" in md and "| Random encoder (He) (edge-aware) † |" in md
    assert "| STARS-He |" in md  # the paper's row stays, unmarked
    assert "† Beyond the paper: STARS-He (edge-aware), Random encoder (He) (edge-aware)" in md
    assert "[z_r || z_i || e_ri || e_ir]" in md
    with open(d / "on" / "results.csv") as f:
        assert {"STARS-He (edge-aware)", "Random encoder (He) (edge-aware)"} <= {r["method"] for r in csv.DictReader(f)}


def test_no_edge_readout_removes_them_and_leaves_the_rest(reports):
    _, on, off, _ = reports
    assert not any("edge-aware" in m for m in off["methods"]) and not off["beyond_paper"]
    assert not any(s.get("beyond_paper") for s in off["summary"])
    # the paper's rows do not depend on the option (same latents, same subsets, same probes)
    keep = lambda res: [r for r in res["rows"] if "edge-aware" not in r["method"]]  # noqa: E731
    assert keep(on) == off["rows"]


def _check_edge_part(store, loaded, s, windows=(0, 7, 19)):
    """The edge part of the recorded features ``s`` is ``loaded``'s model's edge states (He: after
    message passing), computed here window by window."""
    from stars.model.testing import make_batch
    from stars.store import Store

    dz, dh = loaded.config.d_latent, loaded.config.d_hidden
    x = s["x"]
    with Store(store) as st, torch.no_grad():
        for w in windows:
            sc = st[w]
            states, valid = loaded.model.edge_states(make_batch([sc], st.info, scaler=loaded.scaler), "updated")
            r = int(np.flatnonzero(sc.tau == st.info.robot_code)[0])
            ks = np.flatnonzero(s["item_window"] == w)
            assert len(ks)
            for k in ks:
                i = int(s["item_node"][k])
                assert valid[0, r, i] and valid[0, i, r]  # the toy store's agents are always observed
                np.testing.assert_allclose(x[k, 2 * dz:2 * dz + dh], states[0, r, i].numpy(), rtol=1e-4, atol=1e-5)
                np.testing.assert_allclose(x[k, 2 * dz + dh:], states[0, i, r].numpy(), rtol=1e-4, atol=1e-5)


def test_edge_features_have_the_documented_width_and_read_the_models_states(toy, reports):
    from stars.train import load_run

    _, store, run = toy
    seen = reports[3]
    loaded = load_run(run)
    dz, dh = loaded.config.d_latent, loaded.config.d_hidden
    assert len(seen) == 2  # the run and its random encoder, on the node task only
    for s in seen:
        assert s["x"].shape == (len(s["item_window"]), 2 * dz + 2 * dh)
        # the first 2 d_z columns are the paper's [z_r || z_i] of the same latents
        np.testing.assert_array_equal(s["x"][:, :2 * dz], me.node_readout(
            s["mu"], s["window"], s["node"], s["tau"], s["robot"], s["item_window"], s["item_node"]))
    _check_edge_part(store, loaded, seen[0])


def test_random_encoder_edge_row_is_its_own(toy, reports):
    from evaluation.experiment import load_run_checked
    from stars.encode import encode_store

    _, store, run = toy
    _, on, _, seen = reports
    run_x, rnd_x = seen[0]["x"], seen[1]["x"]
    assert run_x.shape == rnd_x.shape
    assert not np.allclose(run_x, rnd_x)  # other weights: other latents and other edge states
    # like for like: the random encoder's edge-aware row reads the latents and the edge states of
    # the one random initialisation its paper row reads (seeded by the first label seed, 0)
    rnd = me.random_encoder(load_run_checked(run), 0)
    np.testing.assert_array_equal(seen[1]["mu"], encode_store(rnd, store).mu)
    _check_edge_part(store, rnd, seen[1])
    look = {(s["method"], s["task"], s["metric"], s["fraction"]) for s in on["summary"]}
    assert ("Random encoder (He) (edge-aware)", "cause", "macro_f1", 1.0) in look


def test_edge_probe_sees_the_paper_probes_subsets(toy, monkeypatch):
    import evaluation.context as co
    import evaluation.experiment as ex

    _, store, run = toy
    seen = []
    orig = co.fit_probes

    def spy(x_train, y_train, levels, *args, **kwargs):
        seen.append((x_train.shape[1], np.array(levels)))
        return orig(x_train, y_train, levels, *args, **kwargs)

    monkeypatch.setattr(co, "fit_probes", spy)
    exp = ex.Experiment(data=str(store), runs=[str(run)], seeds=2, fractions=[0.5, 1.0], tasks=["cause"],
                        baselines=[], latent_plots=False, bootstrap=0)
    ex.run_experiment(exp, progress=False)
    (w_paper, paper), (w_edge, edge) = seen  # the paper's probe, then the edge-aware one
    assert w_edge - w_paper == 2 * 16  # + e_ri, e_ir of tiny-he's d_hidden
    np.testing.assert_array_equal(paper, edge)


def test_experiment_file_flag_is_checked(tmp_path, toy):
    _, store, _ = toy
    exp = tmp_path / "e.json"
    exp.write_text(json.dumps({"data": str(store), "edge_readout": "no"}))
    assert main(["evaluate", "--experiment", str(exp), "--out", str(tmp_path / "r"), "--no-progress"]) == 2
