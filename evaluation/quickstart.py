"""``stars quickstart``: the whole pipeline on a small budget, from nothing to a report.

1. generate a synthetic store from the built-in scenario catalogue (``sim.generate``);
2. pretrain STARS-Ho and STARS-He (``cpu-*`` configurations; ``tiny-*`` at ``--budget tiny``);
3. evaluate node-level intents (label ``cause``, macro F1 over the five actions) and the
   graph-level robot labels (competence, surprise, intention) against the weighted random
   baseline, the MLP on raw inputs and the random encoder;
4. write the report (and a rerun recording of one scene when ``rerun`` is importable) into one
   folder, whose path it prints.

Budgets: ``small`` (default) aims at at most 10 minutes on 2 cores; ``tiny`` is the CI smoke
test (well under a minute), too small for meaningful numbers.
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

from stars.errors import UserError

BUDGETS = {
    "small": dict(count=400, configs=("cpu-ho", "cpu-he"), epochs=8, seeds=10,
                  fractions=[0.01, 0.05, 0.1, 0.25, 0.5, 1.0], mlp={"max_epochs": 100}, plots=True),
    "tiny": dict(count=40, configs=("tiny-ho", "tiny-he"), epochs=1, seeds=2,
                 fractions=[0.25, 1.0], mlp={"max_epochs": 5}, plots=False),
}


def add_arguments(parser):
    parser.add_argument("--out", default="quickstart", help="folder for everything (default ./quickstart)")
    parser.add_argument("--budget", default="small", choices=sorted(BUDGETS), help="small (<= 10 min) or tiny (CI)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--force", action="store_true", help="overwrite an existing quickstart folder")
    parser.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    import torch

    from evaluation.cli import evaluate
    from evaluation.experiment import Experiment
    from sim.generate import GenerateConfig, generate_store
    from stars.train import pretrain
    from stars.vocab import NODE_LABEL_CAUSE, ROBOT_LABELS

    torch.set_num_threads(1)
    b = BUDGETS[args.budget]
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        if not args.force:
            raise UserError(f"{out}: exists and is not empty; pass --force or choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress
    t0 = time.perf_counter()

    def say(m):
        print(f"[{time.perf_counter() - t0:6.1f}s] {m}", file=sys.stderr)

    say(f"generating {b['count']} synthetic windows")
    store = generate_store(GenerateConfig(out=out / "synthetic.h5", count=b["count"], seed=args.seed,
                                          progress=progress)).path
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
    cmd = f"stars quickstart --out {args.out} --budget {args.budget} --seed {args.seed}"
    report = evaluate(exp, out / "report", cmd, progress=progress, extra_dirs=extra)
    say("done")
    print(f"quickstart finished in {time.perf_counter() - t0:.0f} s: {report.resolve()}/report.md "
          f"(store {store}, runs {', '.join(runs)})")
    return 0


def _recording(store, run_dir, out: Path, say):
    """A rerun recording of the first test window, when the viewer and rerun are importable."""
    try:
        import rerun  # noqa: F401

        import stars.viewer.cli  # noqa: F401
    except ImportError:
        say("rerun not installed (pip install 'stars-socialnav[viz]'): no recording")
        return None
    try:
        import contextlib
        import io

        from stars.cli import main as stars_main
        from stars.store import Store

        with Store(store) as s:
            idx = int(s.indices("test")[0]) if len(s.indices("test")) else 0
        d = out / ".recording"
        d.mkdir(exist_ok=True)
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            rc = stars_main(["view", str(store), "--index", str(idx), "--run", str(run_dir),
                             "--out", str(d / f"window{idx}.rrd")])
        if rc != 0:
            say(f"no recording (stars view exited {rc}: {buf.getvalue().strip().splitlines()[-1:]})")
            return None
        return d
    except Exception as e:  # the recording is an optional extra: never fail the quickstart on it
        say(f"no recording ({type(e).__name__}: {e})")
        return None
