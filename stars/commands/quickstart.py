"""``stars quickstart``: the whole pipeline on a small budget, from nothing to a report.

1. generate a synthetic store from the built-in scenario catalogue (``sim.generate``);
2. pretrain STARS-Ho and STARS-He (``cpu-*`` configurations; ``tiny-*`` at ``--budget tiny``);
3. evaluate node-level intents (label ``cause``, macro F1 over the five actions) and the
   graph-level robot labels (competence, surprise, intention) against the weighted random
   baseline, the MLP on raw inputs and the random encoder;
4. write the report (and a rerun recording of one scene when ``rerun`` is importable) into one
   folder, whose path it prints: :data:`DEFAULT_OUT` (``out/quickstart``, under the ``/out/`` entry
   of the repository's ``.gitignore``, so a checkout stays clean) unless ``--out`` says otherwise.

This is orchestration, so it lives in the wiring layer (``stars/commands``, beside the CLI): it
is the one place besides :mod:`stars.cli` that may import every part (``sim``, ``evaluation``,
the viewer), and it imports them only when it runs (docs/architecture.md).

The folder is an :class:`stars.outdir.OutDir`: every entry is claimed in its marker before it
is written; a folder holding other files needs ``--force`` (the quickstart then writes beside
them and never over them), and an earlier quickstart's output is replaced only with ``--force``
(and then only what that quickstart wrote).

Budgets: ``small`` (default) aims at at most 10 minutes on 2 cores; ``tiny`` is the CI smoke
test (well under a minute), too small for meaningful numbers.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

BUDGETS = {
    "small": dict(count=400, configs=("cpu-ho", "cpu-he"), epochs=8, seeds=10,
                  fractions=[0.01, 0.05, 0.1, 0.25, 0.5, 1.0], mlp={"max_epochs": 100}, plots=True),
    "tiny": dict(count=40, configs=("tiny-ho", "tiny-he"), epochs=1, seeds=2,
                 fractions=[0.25, 1.0], mlp={"max_epochs": 5}, plots=False),
}
DEFAULT_OUT = "out/quickstart"
"""The quickstart's folder, relative to the working directory (``.gitignore`` covers ``/out/``)."""
STORE = "synthetic.h5"
ENTRIES = (STORE, f"{STORE}.summary.json", "runs", "report", ".recording")
"""What the quickstart writes into its folder (claimed before anything is written)."""


def add_arguments(parser):
    parser.add_argument("--out", default=DEFAULT_OUT,
                        help=f"folder for everything (default: {DEFAULT_OUT}, ignored by git in a checkout)")
    parser.add_argument("--budget", default="small", choices=sorted(BUDGETS),
                        help="small (<= 10 min) or tiny (CI) (default: small)")
    parser.add_argument("--seed", type=int, default=0, help="seed of generation and pretraining (default: 0)")
    parser.add_argument("--threads", type=int, default=1, metavar="K",
                        help="torch CPU threads of pretraining and evaluation (default: 1)")
    parser.add_argument("--force", action="store_true",
                        help="replace an earlier quickstart in --out (only what it wrote), or write "
                             "beside other files there (never over them) (default: off)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress output on stderr (default: a bar on a terminal, plain lines in a log)")


def run(args) -> int:
    import torch

    from evaluation.cli import evaluate
    from evaluation.experiment import Experiment
    from sim.generate import GenerateConfig, generate_store
    from stars.errors import UserError
    from stars.outdir import OutDir
    from stars.train import pretrain
    from stars.vocab import NODE_LABEL_CAUSE, ROBOT_LABELS

    if args.threads < 1:
        raise UserError(f"--threads {args.threads}: expected at least 1")
    torch.set_num_threads(args.threads)
    b = BUDGETS[args.budget]
    folder = OutDir(Path(args.out), "quickstart", force=args.force, keep_own=True)
    folder.check()
    if args.force:
        folder.clear_own()
    folder.claim(*ENTRIES)
    out = folder.path
    progress = not args.no_progress
    t0 = time.perf_counter()

    def say(m):
        print(f"[{time.perf_counter() - t0:6.1f}s] {m}", file=sys.stderr)

    say(f"generating {b['count']} synthetic windows")
    store = generate_store(GenerateConfig(out=out / STORE, count=b["count"], seed=args.seed, progress=progress)).path
    runs = []
    for cfg in b["configs"]:
        say(f"pretraining {cfg}")
        runs.append(str(pretrain([str(store)], cfg, out / "runs" / cfg, seed=args.seed,
                                 epochs=b["epochs"], progress=progress)))
    tasks = [NODE_LABEL_CAUSE] + list(ROBOT_LABELS)
    exp = Experiment(name=f"quickstart ({args.budget})", data=str(store), runs=runs, tasks=tasks,
                     fractions=b["fractions"], seeds=b["seeds"],
                     baselines=["weighted-random", "mlp", "random-encoder"], mlp=b["mlp"],
                     latent_plots=b["plots"])
    exp.validate("quickstart")
    extra = {}
    rec = _recording(store, runs[-1], out, say)
    if rec is not None:
        extra["recording"] = rec
    say("evaluating")
    cmd = (f"stars quickstart --out {args.out} --budget {args.budget} --seed {args.seed}"
           + (f" --threads {args.threads}" if args.threads != 1 else ""))
    report = evaluate(exp, out / "report", cmd, progress=progress, extra_dirs=extra, threads=args.threads)
    say("done")
    summary = report_summary(report / "report.md")
    if summary:
        print(summary)
    print(f"quickstart finished in {time.perf_counter() - t0:.0f} s: {report.resolve()}/report.md "
          f"(store {store}, runs {', '.join(runs)})")
    return 0


def report_summary(report_md: Path) -> str:
    """The opening summary of a report (its chance levels, best rows and caveats), as printed at the end."""
    try:
        text = Path(report_md).read_text()
    except OSError:
        return ""
    start = text.find("## Summary")
    if start < 0:
        return ""
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else len(text)].strip()


def _recording(store, run_dir, out: Path, say):
    """A rerun recording of the first test window, when the viewer and rerun are importable."""
    try:
        import rerun  # noqa: F401

        import stars.viewer.cli as view
    except ImportError:
        say("rerun not installed (pip install 'stars-socialnav[viz]'): no recording")
        return None
    try:
        import argparse
        import contextlib
        import io

        from stars.errors import UserError
        from stars.store import Store

        with Store(store) as s:
            idx = int(s.indices("test")[0]) if len(s.indices("test")) else 0
        d = out / ".recording"
        d.mkdir(exist_ok=True)
        parser = argparse.ArgumentParser(prog="stars view")
        view.add_arguments(parser)
        args = parser.parse_args([str(store), "--index", str(idx), "--run", str(run_dir),
                                  "--out", str(d / f"window{idx}.rrd"), "--no-progress"])
        buf = io.StringIO()
        try:
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
                view.run(args)
        except UserError as e:
            say(f"no recording (stars view: {e})")
            return None
        return d
    except Exception as e:  # the recording is an optional extra: never fail the quickstart on it
        say(f"no recording ({type(e).__name__}: {e})")
        return None
