"""``stars pretrain --seeds``: K runs that differ only in their pretraining seed.

``OUT/seed-<s>/`` is a normal run folder per seed (same stores, same configuration, same epochs;
``run.json`` differs in ``seed`` only), and ``OUT/seeds.json`` (written atomically, before the
first run starts) lists them with their common configuration, so that a later ``--resume``
continues every seed run (or starts one that never began) and
:func:`stars.train.runs.seed_runs` finds them for an evaluation that aggregates over
pretraining seeds.
"""

from __future__ import annotations

import numbers
from pathlib import Path

from stars.errors import UserError
from stars.train.files import CONFIG, SEEDS, checkpoint_path, read_seed_index, seed_run_name


def parse_seeds(text: str, base: int | None = None) -> list[int]:
    """``--seeds``: ``K`` (a count: ``base, ..., base + K - 1``, base 0 unless ``--seed`` gives one)
    or a comma-separated list ``0,1,2`` (then ``--seed`` must not be given)."""
    text = str(text).strip()
    try:
        if "," in text:
            if base is not None:
                raise UserError(f"--seeds {text}: a list of seeds and --seed {base} together; give one of them")
            seeds = [int(x) for x in text.split(",") if x.strip()]
        else:
            k = int(text)
            if k < 1:
                raise UserError(f"--seeds {text}: expected a count of at least 1 or a list such as 0,1,2")
            seeds = list(range(base or 0, (base or 0) + k))
    except ValueError:
        raise UserError(f"--seeds {text}: expected a count (3) or a comma-separated list of seeds (0,1,2)") from None
    return check_seeds(seeds, f"--seeds {text}")


def check_seeds(seeds, what: str = "seeds") -> list[int]:
    """Distinct non-negative whole numbers, at least one."""
    out = []
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, numbers.Integral) or s < 0:
            raise UserError(f"{what}: seed {s!r} is not a whole number >= 0")
        out.append(int(s))
    if not out:
        raise UserError(f"{what}: no seed given")
    dup = sorted({s for s in out if out.count(s) > 1})
    if dup:
        raise UserError(f"{what}: seed {dup[0]} given twice")
    return out


def plan(data_paths, config, out: Path, seeds, overrides, resume: bool):
    """Check everything the K runs need before anything is written; returns
    ``(seeds, config, dataset names, [(seed, folder, resume this one)])``.

    Fresh: ``out`` must hold no run and no seed index. ``resume``: ``out`` must hold a seed index;
    ``seeds`` (``None``: the index's) must be the index's, the stores its datasets, and the
    overrides its configuration; every seed run that has a ``last.pt`` is checked as a single
    ``--resume`` would check it.
    """
    from stars.config import StarsConfig
    from stars.train.data import open_stores
    from stars.train.pretraining import _resumed, as_config

    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    index_path, index = out / SEEDS, None
    data_paths = [str(p) for p in (data_paths if isinstance(data_paths, (list, tuple)) else [data_paths])]
    if resume:
        if not index_path.exists():
            what = "holds a single run: drop --seeds to resume it" if (out / CONFIG).exists() else \
                "holds no seed runs to continue"
            raise UserError(f"--resume --seeds: {out} {what} (no {SEEDS})")
        index = read_seed_index(out)
        if seeds is not None and list(seeds) != index["seeds"]:
            raise UserError(f"--seeds {','.join(map(str, seeds))}: {index_path} lists seeds "
                            f"{','.join(map(str, index['seeds']))}; resume with those (or omit --seeds)")
        seeds = index["seeds"]
        cfg = StarsConfig.from_dict(index["config"], where=str(index_path))
        for k, v in (overrides or {}).items():
            was = getattr(cfg, k, None)
            if getattr(cfg.replace(**{k: v}), k) != was:
                raise UserError(f"--resume: {k}={v!r} differs from the seed runs' configuration in {index_path} "
                                f"({k}={was!r}); resumed runs keep their configuration")
    else:
        seeds = check_seeds(seeds)
        if index_path.exists():
            raise UserError(f"{out}: already holds seed runs ({SEEDS}); pass --resume to continue them "
                            "or choose another --out")
        if (out / CONFIG).exists():
            raise UserError(f"{out}: already holds a run; choose another --out for --seeds")
        cfg = as_config(config, overrides)
    stores = open_stores(data_paths)
    try:
        names = [s.info.name for s in stores]
        if resume and names != list(index.get("datasets", names)):
            raise UserError(f"--resume: the seed runs in {out} were trained on {index['datasets']}, got {names}")
        runs = []
        for s in seeds:
            d = out / seed_run_name(s)
            has_last = checkpoint_path(d, "last").exists()
            if has_last and not resume:
                raise UserError(f"{d}: already holds a run; pass --resume to continue it or choose another --out")
            if has_last:
                _resumed(d, stores, overrides)
            runs.append((s, d, has_last))
    finally:
        for st in stores:
            st.close()
    return seeds, cfg, names, runs


def pretrain_seeds(data_paths, config, out_dir, seeds=None, epochs: int | None = None,
                   progress: bool = True, overrides: dict | None = None, resume: bool = False,
                   device: str = "auto", on_run=None) -> list[Path]:
    """Pretrain one run per seed into ``out_dir/seed-<s>/``; returns the run folders.

    ``seeds``: a list of seeds (``None`` with ``resume``: those of ``seeds.json``). With
    ``resume`` every seed run continues from its ``last.pt`` (one that has none starts, with the
    configuration of ``seeds.json``). ``on_run(seed, folder, resumed)`` is called before each run.
    The other arguments are :func:`stars.train.pretrain`'s.
    """
    from stars import distributed
    from stars.train.files import write_seed_index
    from stars.train.pretraining import _check_epochs, pretrain

    out = Path(out_dir)
    _check_epochs(epochs)
    data = [str(p) for p in (data_paths if isinstance(data_paths, (list, tuple)) else [data_paths])]
    ctx, _, _ = distributed.setup(device)  # under torchrun: every rank plans before rank 0 writes
    seeds, cfg, names, runs = plan(data, config, out, seeds, overrides, resume)
    distributed.barrier()
    if not resume and ctx.is_main:
        from stars.outdir import OutDir

        # never write beside (or over) files stars did not write there
        own = OutDir(out, "pretrain")
        own.check()
        own.claim(SEEDS, *(f.name for _, f, _ in runs))
        write_seed_index(out, seeds, cfg, data, names)
    done = []
    for seed, folder, again in runs:
        if on_run is not None:
            on_run(seed, folder, again)
        # a seed run that never began takes the index's configuration (overrides already in it)
        pretrain(data, cfg, folder, seed=seed, epochs=epochs, progress=progress,
                 overrides=overrides if again else None, resume=again, device=device)
        done.append(folder)
    return done
