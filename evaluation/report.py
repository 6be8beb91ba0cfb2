"""Reports: Table-1-style Markdown, every number in CSV and JSON, data-efficiency plots.

The folder is built under a temporary name beside the target and moved in when complete, so
an interrupted evaluation leaves the previous report untouched; :mod:`stars.outdir` decides what
it may replace (only an earlier report's own files). ``results.csv`` and
``results.json`` hold no timings or paths of temporary files: the same experiment and seeds give
byte-identical files.

Under leave-one-group-out every row also names its ``fold``: the held-out group, ``mean`` (the
mean over the folds per seed: the headline) or ``pooled`` (every group's out-of-fold predictions
concatenated per seed and scored once); the main tables and plots show the ``mean`` rows and a
per-group table (with the mean and the pooled figure) follows them.

The report opens with a summary (:mod:`evaluation.caveats`): per task its chance level and best
rows, then the caveats found automatically. A method measured over pretraining seeds (a seed
folder as ``--run``) has rows with ``pretrain_seed`` (a column of ``results.csv``) and a table of
its spread over pretraining seeds (:mod:`evaluation.seedstats`). ``plots=False`` writes no
``plots/`` folder.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import shutil
from pathlib import Path

import numpy as np

from evaluation.caveats import TaskView, caveats, summary_markdown
from evaluation.fmt import BEYOND, METRIC_NAMES, beyond_footnote
from evaluation.fmt import md as _md
from evaluation.fmt import pct as _pct
from evaluation.fmt import row as _row
from evaluation.plots import efficiency_figure, save_figure
from evaluation.results import Results
from evaluation.seedstats import lookup as pretrain_lookup
from evaluation.seedstats import paired_gap_table, paired_gaps, pretrain_summary, pretrain_table
from stars.outdir import OutDir

CSV_FIELDS = ("method", "task", "metric", "fraction", "seed", "value")
"""Columns of ``results.csv``; leave-one-group-out adds ``fold`` after ``task`` (kfold also
``repeat``), and a method measured over pretraining seeds ``pretrain_seed`` after those."""
__all__ = ["CSV_FIELDS", "METRIC_NAMES", "summarise", "write_report", "plot_efficiency"]


def _has_folds(res: Results) -> bool:
    return any("fold" in r for r in res.rows)


def summarise(res: Results) -> list[dict]:
    """Mean and standard deviation (over seeds, ddof=0) per method, task, metric, fraction (and fold);
    a row of a method beyond the paper (``Results.beyond_paper``) carries ``beyond_paper: true``."""
    groups: dict[tuple, list[float]] = {}
    for r in res.rows:
        groups.setdefault((r["method"], r["task"], r["metric"], r["fraction"], r.get("fold")), []).append(r["value"])
    out = []
    for (m, t, k, f, fold), v in groups.items():
        a = np.asarray(v, np.float64)
        row = dict(method=m, task=t, metric=k, fraction=f, mean=float(a.mean()),
                   std=float(a.std()), n=int(a.size))
        if fold is not None:
            row["fold"] = fold
        if m in res.beyond_paper:
            row["beyond_paper"] = True
        out.append(row)
    return out


def _lookup(summary, fold: str | None = None):
    """``{(method, task, metric, fraction): summary row}`` of one fold (``None``: rows without folds;
    when every row has a fold, ``None`` means the ``mean`` rows)."""
    if fold is None and any("fold" in s for s in summary):
        fold = "mean"
    return {(s["method"], s["task"], s["metric"], s["fraction"]): s for s in summary if s.get("fold") == fold}


def headline_fold(res: Results, task) -> str | None:
    """The fold whose rows are the task's headline (``None``: the store's split, or not recorded)."""
    return res.headline.get(task.name) or None


def _intervals(res: Results, task, fold: str | None) -> dict:
    """``{(method, fraction): (lo, hi)}`` of the task's headline intervals."""
    return {(i["method"], i["fraction"]): (i["lo"], i["hi"]) for i in res.intervals
            if i["task"] == task.name and i["metric"] == task.headline and (i["fold"] or None) == fold}


def interval_description(res: Results, task) -> str:
    """What the task's intervals resample, and a caution when that is one or a few groups."""
    from evaluation.bootstrap import FEW_UNITS

    n = res.interval_units.get((task.name, res.headline.get(task.name, "")))
    if n is None or not res.n_boot:
        return ""
    what = "held-out groups" if res.headline.get(task.name) == "mean" else "groups of the scored items"
    if n < 2:
        return ("No bootstrap interval: the scored items come from one group, and one scene cannot "
                "show how much the score varies from scene to scene.")
    if n < FEW_UNITS:
        return (f"The intervals resample {n} {what}: with so few they are rough, and rather too "
                "narrow than too wide.")
    return f"The intervals resample {n} {what}."


def headline_description(res: Results, task) -> str:
    """What the task's headline rows are, in words (empty under the store's split)."""
    fold = headline_fold(res, task)
    if fold == "pooled":
        if res.protocol == "kfold":
            return ("pooled: per repetition, every fold's out-of-fold predictions scored at once; "
                    "mean ± std over repetitions and seeds")
        return "pooled: every held-out group's out-of-fold predictions scored at once"
    if fold == "mean":
        return "the mean over the held-out groups"
    return ""


def results_csv(res: Results) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    folds = _has_folds(res)
    repeats = any("repeat" in r for r in res.rows)
    pseeds = any("pretrain_seed" in r for r in res.rows)
    extra = ("fold",) * folds + ("repeat",) * repeats + ("pretrain_seed",) * pseeds
    w.writerow(CSV_FIELDS[:2] + extra + CSV_FIELDS[2:])
    for r in res.rows:
        w.writerow([r["method"], r["task"], *([r.get("fold", "")] if folds else []),
                    *([r.get("repeat", "")] if repeats else []),
                    *([r.get("pretrain_seed", "")] if pseeds else []), r["metric"],
                    repr(float(r["fraction"])), r["seed"], repr(float(r["value"]))])
    return buf.getvalue()


def headline_table(res: Results, task, summary, metric: str | None = None) -> str:
    """Markdown table method x fraction of the task's headline metric (or ``metric``), best mean
    in bold, with the 95% bootstrap interval of the headline in brackets."""
    fold = headline_fold(res, task)
    look = _lookup(summary, fold)
    metric = metric or task.headline
    ci = _intervals(res, task, fold) if metric == task.headline else {}
    methods = [m for m in res.methods if (m, task.name, metric, res.fractions[0]) in look]
    n_max = max((look[(m, task.name, metric, res.fractions[0])]["n"] for m in methods
                 if m not in res.pretrain_seeds), default=0)
    best = {}
    for f in res.fractions:
        vals = [look[(m, task.name, metric, f)]["mean"] for m in methods]
        best[f] = max(vals) if vals else None
    lines = ["| Method | " + " | ".join(_pct(f) for f in res.fractions) + " |",
             "|---|" + "---|" * len(res.fractions)]
    for m in methods:
        cells = []
        for f in res.fractions:
            s = look[(m, task.name, metric, f)]
            txt = f"{s['mean']:.3f} ± {s['std']:.3f}"
            if (m, f) in ci and np.isfinite(ci[(m, f)]).all():
                txt += " [{:.3f}, {:.3f}]".format(*ci[(m, f)])
            if best[f] is not None and np.isclose(s["mean"], best[f], rtol=0, atol=5e-4):
                txt = f"**{txt}**"
            cells.append(txt)
        n = look[(m, task.name, metric, res.fractions[0])]["n"]
        unit = "runs" if fold == "pooled" and res.protocol == "kfold" else "seeds"
        if m in res.pretrain_seeds:
            k = len(res.pretrain_seeds[m])
            note = f" ({k} pretraining x {n // k} {'label ' + unit if unit == 'seeds' else unit})"
        else:
            note = "" if n == n_max else f" ({n} {unit})"
        lines.append(f"| {_row(m, res.beyond_paper)}{note} | " + " | ".join(cells) + " |")
    foot = beyond_footnote(methods, res.beyond_paper)
    return "\n".join(lines) + (f"\n\n{foot}" if foot else "")


TRANSPOSE_GROUPS = 8
"""Per-group tables with more held-out groups list the groups as rows (methods as columns)."""


def fold_table(res: Results, task, summary, fraction: float) -> str:
    """Leave-one-group-out: method x held-out group at one fraction (pair tasks: ``F1 / AP``),
    then the mean over the groups and the pooled figure; groups as rows when there are more than
    ``TRANSPOSE_GROUPS``."""
    # k-fold folds are arbitrary deals of groups (25 of them at 5 x 5): only their mean and pooled figure
    folds = res.folds.get(task.name, []) if res.protocol != "kfold" else []
    pair = task.headline == "ap"
    metrics = ["f1", "ap"] if pair else [task.headline]
    looks = {f: _lookup(summary, f) for f in [*folds, "mean", "pooled"]}
    methods = [m for m in res.methods
               if any((m, task.name, metrics[0], fraction) in looks[g] for g in ("mean", "pooled"))]

    def cell(m, g):
        s = [looks[g].get((m, task.name, k, fraction)) for k in metrics]
        return " / ".join("-" if x is None else f"{x['mean']:.3f}" for x in s)

    unit = " F1 / AP" if pair else ""
    if len(folds) > TRANSPOSE_GROUPS:
        lines = [f"| Held-out group{unit} | " + " | ".join(_row(m, res.beyond_paper) for m in methods) + " |",
                 "|---|" + "---|" * len(methods)]
        for g in [*folds, "mean", "pooled"]:
            label = {"mean": "**mean**", "pooled": "**pooled**"}.get(g, g)
            lines.append(f"| {label} | " + " | ".join(cell(m, g) for m in methods) + " |")
        return "\n".join(lines)
    lines = ["| Method | " + " | ".join(f"{g}{unit}" for g in [*folds, "mean", "pooled"]) + " |",
             "|---|" + "---|" * (len(folds) + 2)]
    for m in methods:
        cells = [cell(m, g) for g in [*folds, "mean", "pooled"]]
        lines.append(f"| {_row(m, res.beyond_paper)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def class_table(res: Results, task, summary, fraction: float) -> str:
    """Per-class F1, accuracy and probability of agreement of every method at one fraction."""
    look = _lookup(summary, headline_fold(res, task))
    metrics = [f"f1/{c}" for c in task.classes] + ["accuracy", "pa"]
    head = [f"F1 {c}" for c in task.classes] + ["accuracy", "PA"]
    if task.headline == "ap":
        metrics.append("ap")
        head.append(f"AP {task.classes[1]}")
    lines = ["| Method | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
    for m in res.methods:
        if (m, task.name, metrics[0], fraction) not in look:
            continue
        cells = [f"{look[(m, task.name, k, fraction)]['mean']:.3f}" for k in metrics]
        lines.append(f"| {_row(m, res.beyond_paper)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fold_label(res: Results, task) -> str:
    what = {"mean": " (mean over held-out groups)", "pooled": " (pooled out-of-fold)"}
    return what.get(headline_fold(res, task) or ("mean" if _has_folds(res) else ""), "")


def plot_efficiency(res: Results, task, summary, out: Path) -> Path:
    """Headline metric against the labelled fraction (log axis), mean and +- std band (clipped to
    [0, 1]) per method in its fixed colour, and the chance line (:mod:`evaluation.plots`)."""
    look = _lookup(summary, headline_fold(res, task))
    fig = efficiency_figure(res, task, look, _fold_label(res, task), res.chance.get(task.name))
    return save_figure(fig, out)


def task_views(res: Results, summary, psummary) -> list[TaskView]:
    """Each task's headline numbers as the report shows them (for the summary and caveats)."""
    views = []
    for task in res.tasks:
        fold = headline_fold(res, task)
        look, plook = _lookup(summary, fold), pretrain_lookup(psummary, fold)
        key = lambda m, f, t=task: (m, t.name, t.headline, f)  # noqa: E731
        methods = [m for m in res.methods if all(key(m, f) in look for f in res.fractions)]
        views.append(TaskView(
            task=task, fractions=list(res.fractions),
            mean={m: np.array([look[key(m, f)]["mean"] for f in res.fractions]) for m in methods},
            std={m: np.array([look[key(m, f)]["std"] for f in res.fractions]) for m in methods},
            ci=_intervals(res, task, fold),
            pretrain_std={m: np.array([plook[key(m, f)]["std"] for f in res.fractions]) for m in methods
                          if all(key(m, f) in plook for f in res.fractions)},
            chance=res.chance.get(task.name)))
    return views


def render_markdown(res: Results, summary, title: str, command: str, config: dict,
                    data_desc: str, elapsed: float | None, plots: bool = True, psummary=None,
                    found: list[dict] | None = None) -> str:
    protocol = res.extra.get("protocol", "split")
    inner = (f"early stopping on an inner validation share ({res.extra.get('inner_val_fraction', 0.15):g}, "
             "seeded) of the training groups' windows; ")
    if protocol == "leave-one-group-out":
        stopping = inner + ("leave one group out: the main tables show the mean over the held-out groups, "
                            "or the pooled out-of-fold figure where the groups hold one class each (said "
                            "under the task's heading)")
    elif protocol == "kfold":
        k = res.extra.get("kfold", {})
        stopping = inner + (f"repeated stratified group k-fold ({k.get('folds', '?')} folds x "
                            f"{k.get('repeats', '?')} repetitions): the main tables show the pooled "
                            "out-of-fold figure")
    else:
        stopping = "early stopping on the validation split"
    if res.intervals:
        n_boot = res.n_boot
        ci = (f" In brackets: the 95% bootstrap interval of the headline (mean over seeds), {n_boot} "
              "resamples (seeded) of the test groups, or of the held-out groups for a mean over them.")
    else:
        ci = ""
    parts = [f"# Evaluation: {title}", "",
             f"Probed store: {data_desc}", ""]
    tr = res.extra.get("transfer")
    if tr:
        parts += [f"**Transfer (allow_transfer):** probed on dataset {tr['probed']!r}; "
                  + "; ".join(f"{_md(m)} was pretrained on {', '.join(map(repr, d))}" for m, d in tr["runs"].items())
                  + ".", ""]
    psummary = pretrain_summary(res) if psummary is None else psummary
    views = task_views(res, summary, psummary)
    found = caveats(res, views) if found is None else found
    parts += [summary_markdown(res, views, found), "## Protocol", ""]
    parts += ["Frozen representations, one linear probe per task on standardised readouts "
              "(Eq. 7: graph `[z_r || mean z_h]`, node `[z_r || z_i]`; pair tasks: the pair readouts "
              f"named in the method), {stopping}; nested stratified label subsets shared by every "
              "method of a seed. Mean ± std over seeds; best mean per column in bold." + ci, ""]
    if res.beyond_paper:
        parts += [beyond_footnote(res.methods, res.beyond_paper) + f" Rows marked {BEYOND} are probed like the "
                  "others, on the same label subsets.", ""]
    if res.extra.get("certificate"):
        parts += certificate_markdown(res.extra["certificate"])
    counts = res.extra.get("counts", {})
    fold_counts = res.extra.get("fold_counts", {})
    for task in res.tasks:
        c = counts.get(task.name, {})
        parts += [f"## {task.label}", ""]
        if c:
            sizes = ", ".join(f"{_pct(f)}: {n}" for f, n in zip(res.fractions, c["subset_sizes"], strict=False))
            parts += [f"{task.level}-level task; items train/val/test {c['train']}/{c['val']}/{c['test']}; "
                      f"labelled subset sizes {sizes}.", ""]
        fc = fold_counts.get(task.name, {})
        if fc and protocol == "kfold":
            tests = [v["test"] for v in fc.values()]
            parts += [f"{task.level}-level task, {len(fc)} folds in all; test items per fold "
                      f"{min(tests)}-{max(tests)}.", ""]
        elif fc:
            desc = "; ".join(f"{g}: {v['train']}/{v['val']}/{v['test']}"
                             + (f" ({v['test_positive']} {task.classes[1]!r})" if v.get("test_positive") is not None else "")
                             for g, v in fc.items())
            parts += [f"{task.level}-level task, leave one group out; items train/val/test per held-out "
                      f"group: {desc}.", ""]
        if headline_description(res, task):
            parts += [f"Headline: {headline_description(res, task)}.", ""]
        ci_line = interval_description(res, task)
        if ci_line:
            parts += [ci_line, ""]
        if task.name in res.chance:
            parts += [f"Chance level of the headline: {res.chance[task.name]:.3f} (best constant or "
                      "stratified guess on the scored items).", ""]
        parts += [headline_table(res, task, summary), ""]
        ptable = pretrain_table(res, task, psummary, headline_fold(res, task))
        if ptable:
            parts += ["Over pretraining seeds: per pretraining seed the mean over label seeds, then the mean ± "
                      "std (ddof 0) of those means across pretraining seeds (the main table's ± pools both "
                      "kinds of seed):", "", ptable, ""]
            gtable = paired_gap_table(res, task, psummary, headline_fold(res, task))
            if gtable:
                parts += ["Pretraining's gain, paired by pretraining seed: per seed the STARS row's mean over "
                          "label seeds minus that of the random encoder drawn from the same seed, then the "
                          "mean ± std (ddof 0) of those gaps:", "", gtable, ""]
        if any(s["task"] == task.name and s["metric"] == "macro_f1_present" for s in summary):
            parts += ["Macro F1 over the classes present in the scored items (see the notes):", "",
                      headline_table(res, task, summary, metric="macro_f1_present"), ""]
        if res.folds.get(task.name) and protocol == "kfold":
            parts += [f"Mean over the folds and pooled figure at {_pct(res.fractions[-1])} of the labels "
                      "(the mean counts folds whose test items hold two classes or more):", "",
                      fold_table(res, task, summary, res.fractions[-1]), ""]
        elif res.folds.get(task.name):
            parts += [f"Per held-out group at {_pct(res.fractions[-1])} of the labels (mean: over the "
                      "groups with two classes or more; pooled: every group's out-of-fold predictions "
                      "scored at once; mean over seeds):", "",
                      fold_table(res, task, summary, res.fractions[-1]), ""]
        if plots:
            parts += [f"![data efficiency]({'plots/' + _slug(task.name) + '.png'})", ""]
        parts += [f"Per class at {_pct(res.fractions[-1])} of the labels:", "",
                  class_table(res, task, summary, res.fractions[-1]), ""]
        if len(res.fractions) > 1:
            parts += [f"Per class at {_pct(res.fractions[0])} of the labels:", "",
                      class_table(res, task, summary, res.fractions[0]), ""]
    if res.latent_stats:
        parts += ["## Latent space", "",
                  "Node latents `z_i` of labelled pedestrians; the numbers are measured in the full latent "
                  "space (standardised): silhouette of the labels, and accuracy of a k-NN classifier fitted "
                  "on the training split and scored on the test split.", "",
                  "| Method | task | silhouette | k-NN accuracy | projection |", "|---|---|---|---|---|"]
        for s in res.latent_stats:
            parts.append(f"| {s['method']} | {s['task']} | {s['silhouette']:.3f} | {s['knn_accuracy']:.3f} "
                         f"| [png]({s['png']}) |")
        parts.append("")
        for s in res.latent_stats:
            parts += [f"![{s['method']} {s['task']}]({s['png']})", ""]
    if res.notes:
        parts += ["## Notes", ""] + [f"- {n}" for n in res.notes] + [""]
    parts += ["## Reproduce", "", "```", command, "```", "", "Configuration:", "", "```json",
              json.dumps(config, indent=2, sort_keys=True, default=str), "```", ""]
    if elapsed is not None:
        parts += [f"Wall time: {elapsed:.1f} s.", ""]
    parts += ["Every number: `results.csv` (one row per method, task, metric, fraction and seed) and "
              "`results.json` (the same plus means and standard deviations).", ""]
    return "\n".join(parts)


def certificate_markdown(rows: list[dict]) -> list[str]:
    """The "Context certificate" section (rows: :class:`evaluation.certificate.CertificateRow` as dicts)."""
    from evaluation.certificate import CertificateRow, format_table

    names = {f.name for f in dataclasses.fields(CertificateRow)}
    table = format_table([CertificateRow(**{k: v for k, v in r.items() if k in names}) for r in rows])
    return ["## Context certificate", "",
            "How much each node task needs context, on the raw inputs: macro F1 of a linear probe on the "
            "pedestrian's own track and its two edges with the robot (local) against the same probe plus "
            "context pooled from every other agent (whole); context F1 uses the store's ground-truth pair "
            "labels (docs/labels.md, \"Context certificate\"). A gap near 0 says the task can be read "
            "without the graph.", "", table, ""]


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in s)


def write_report(res: Results, out_dir, title: str, command: str, config: dict, data_desc: str,
                 elapsed: float | None = None, extra_dirs: dict[str, Path] | None = None,
                 force: bool = False, plots: bool = True) -> Path:
    """Write ``report.md``, ``results.csv``, ``results.json`` and (unless ``plots`` is false)
    ``plots/`` into ``out_dir``.

    The report is built in a temporary folder and published by :class:`stars.outdir.OutDir`:
    it replaces an earlier report of ``stars evaluate`` and never deletes or overwrites anything
    else (a folder holding other files needs ``force``, and then the report goes beside them).
    ``extra_dirs`` ({name: folder}) are moved into the report (e.g. the latent projections
    written during the run, or a rerun recording).
    """
    out = OutDir(Path(out_dir), "evaluate", force=force)
    out.check()
    tmp = out.staging()
    try:
        summary = summarise(res)
        psummary = pretrain_summary(res)
        found = caveats(res, task_views(res, summary, psummary))
        (tmp / "results.csv").write_text(results_csv(res))
        (tmp / "results.json").write_text(json.dumps({
            "title": title, "command": command, "config": config,
            "fractions": res.fractions, "methods": res.methods,
            "tasks": [dict(name=t.name, level=t.level, classes=list(t.classes),
                           subset=None if t.subset is None else list(t.subset), headline=t.headline)
                      for t in res.tasks],
            "summary": summary, "rows": res.rows, "latent_space": res.latent_stats,
            "notes": res.notes, "extra": res.extra, "folds": res.folds, "protocol": res.protocol,
            "headline": res.headline, "intervals": res.intervals,
            "interval_units": [dict(task=k[0], fold=k[1], groups=v) for k, v in res.interval_units.items()],
            "pretrain_seeds": res.pretrain_seeds, "pretrain_summary": psummary, "random_of": res.random_of,
            "paired_gaps": paired_gaps(psummary, res.random_of),
            "beyond_paper": res.beyond_paper,
            "chance": res.chance, "class_counts": res.class_counts, "caveats": found},
            indent=1, sort_keys=True, default=str))
        if plots:
            (tmp / "plots").mkdir()
            for task in res.tasks:
                plot_efficiency(res, task, summary, tmp / "plots" / f"{_slug(task.name)}.png")
        for name, d in (extra_dirs or {}).items():
            if d is not None and Path(d).exists():
                shutil.move(str(d), str(tmp / name))
        if (tmp / "recording").is_dir():
            for rrd in sorted((tmp / "recording").glob("*.rrd")):
                res.notes.append(f"rerun recording of one test scene: `recording/{rrd.name}` "
                                 f"(open with `rerun recording/{rrd.name}`).")
        (tmp / "report.md").write_text(render_markdown(res, summary, title, command, config,
                                                       data_desc, elapsed, plots, psummary, found))
        out.publish(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out.path
