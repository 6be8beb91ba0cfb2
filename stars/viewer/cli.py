"""``stars view``: write a rerun recording of one window, or of a group's windows in time order.

    stars view STORE.h5 [--index I | --group G] [--run runs/NAME [--allow-transfer]] [--out scene.rrd]
               [--spawn] [--threads K]

Headless by default: the recording is written (atomically) to ``--out``; ``--spawn`` then
opens the rerun viewer on it. With ``--run`` the windows of the group are encoded by the
trained model (latent trajectories beside the scene, graph edge widths from attention), if the
run can read the store (:func:`stars.compat.check_compatible`, as in ``stars encode``). See
docs/viewer.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from stars.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("store", type=Path, help="the HDF5 store (stars generate / stars import)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--index", type=int, default=None, help="window to show (default: 0)")
    which.add_argument("--group", default=None,
                       help="play every window of this group, episode by episode, in time order (t0) "
                            "(default: the group of --index)")
    parser.add_argument("--run", type=Path, default=None,
                        help="a run folder (stars pretrain): latent trajectories and attention widths (default: none)")
    parser.add_argument("--allow-transfer", action="store_true",
                        help="let a STARS-Ho --run read a store of another dataset (default: off; see docs/model.md)")
    parser.add_argument("--out", type=Path, default=Path("scene.rrd"), help="recording to write, .rrd (default: %(default)s)")
    parser.add_argument("--spawn", action="store_true", help="open the rerun viewer on the recording (default: off)")
    parser.add_argument("--pca-windows", type=int, default=1000,
                        help="windows of the store (seeded sample) whose latents fit the PCA (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the PCA sample (default: %(default)s)")
    parser.add_argument("--batch-size", type=int, default=32,
                        help="windows per forward pass with --run (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads with --run (default: torch's; use 1 on a shared machine)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar or lines while encoding (default: shown)")


def select_windows(store, index: int | None, group: str | None) -> tuple[list[int], list[int], str]:
    """``(scene windows, episode windows, title)`` as store indices.

    ``--group G``: every window of G. ``--index I`` (default 0): window I, and the windows of
    its group (the episode the latent view slides along). A bad index or group raises UserError.
    """
    groups = store.groups
    if group is not None:
        idx = np.flatnonzero(groups == str(group))
        if idx.size == 0:
            names = store.group_names
            shown = ", ".join(repr(g) for g in names[:10]) + (" ..." if len(names) > 10 else "")
            raise UserError(f"{store.path}: --group {group!r}: no such group ({len(names)} groups: {shown})")
        return idx.tolist(), idx.tolist(), f"{store.path.stem} group {group}"
    i = 0 if index is None else int(index)
    if not 0 <= i < len(store):
        raise UserError(f"{store.path}: --index {i} out of range (the store has {len(store)} windows, 0..{len(store) - 1})")
    g = groups[i]
    return [i], np.flatnonzero(groups == g).tolist(), f"{store.path.stem} window {i} (group {g})"


def encode_for_view(run_dir: Path, store, latent_idx: list[int], pca_windows: int, seed: int,
                    batch_size: int, progress: bool = False, allow_transfer: bool = False, notes=None):
    """Load the run, encode the episode's windows and a PCA sample of the store.

    The run must be able to read the store (:func:`stars.compat.check_compatible`, the rule of
    ``stars encode`` and ``stars evaluate``); its notes are appended to ``notes`` when given.
    Returns ``(Encoded for latent_idx, PCA)``.
    """
    from stars.batch import WindowDataset
    from stars.compat import check_compatible
    from stars.train import load_run
    from stars.viewer.latents import Encoded, encode_windows, fit_pca, pca_sample

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserError(f"--run {run_dir}: not a run folder")
    run = load_run(run_dir)
    model, config = run.model, run.config
    found = check_compatible(run, store, allow_transfer)
    if notes is not None:
        notes.extend(found)
    # The windows as the model was fitted on them (Ho resampled, scaled); positions = store indices.
    data = WindowDataset.for_config(store, config, scaler=run.scaler)
    get_batch = data.batch

    sample = pca_sample(len(store), pca_windows, seed).tolist()
    todo = sorted(set(latent_idx) | set(sample))  # each window encoded once
    out = encode_windows(model, get_batch, todo, batch_size=batch_size, progress=progress)
    at = {i: k for k, i in enumerate(todo)}
    enc = Encoded(mu=[out.mu[at[i]] for i in latent_idx], attention=[out.attention[at[i]] for i in latent_idx])
    pca = fit_pca(np.concatenate([out.mu[at[i]] for i in sample]), k=2, seed=seed)
    return enc, pca


def run(args) -> int:
    from stars.viewer import require_rerun

    require_rerun()
    from stars.store import Store
    from stars.viewer.latents import latent_tracks, log_latents
    from stars.viewer.recording import open_recording, open_viewer
    from stars.viewer.scene import arrange, log_scene

    if args.out.suffix != ".rrd":
        raise UserError(f"--out {args.out}: a rerun recording must end in .rrd")
    if not args.out.resolve().parent.is_dir():
        raise UserError(f"--out {args.out}: folder {args.out.parent} does not exist")
    if args.pca_windows < 2:
        raise UserError(f"--pca-windows: expected at least 2, got {args.pca_windows}")
    if args.batch_size < 1:
        raise UserError(f"--batch-size: expected at least 1, got {args.batch_size}")
    if args.threads is not None and args.threads < 1:
        raise UserError(f"--threads {args.threads}: expected at least 1")
    if args.allow_transfer and args.run is None:
        raise UserError("--allow-transfer: applies to a --run only")
    if args.threads and args.run is not None:
        import torch

        torch.set_num_threads(args.threads)
    t_start = time.perf_counter()
    with Store(args.store) as store:
        info = store.info
        scene_idx, episode_idx, title = select_windows(store, args.index, args.group)
        # One timeline for the group: windows by episode and t0 (see scene.arrange). A single
        # window without a run keeps its own t0 and needs no other window read.
        need = episode_idx if (args.group is not None or args.run is not None) else scene_idx
        arranged = dict(zip(need, arrange([store[i] for i in need]), strict=True))
        order = sorted(need, key=lambda i: (arranged[i].t0, i))
        shown = set(scene_idx)
        scene_idx = [i for i in order if i in shown]
        episode_idx = order
        enc = pca = None
        notes: list[str] = []
        if args.run is not None:
            enc, pca = encode_for_view(args.run, store, episode_idx, args.pca_windows, args.seed,
                                       args.batch_size, progress=not args.no_progress,
                                       allow_transfer=args.allow_transfer, notes=notes)
        for note in notes:
            print(f"stars view: note: {note}", file=sys.stderr)
    attention = None
    if enc is not None:
        by_index = dict(zip(episode_idx, enc.attention, strict=True))
        attention = [by_index[i] for i in scene_idx]
    with open_recording(args.out, title, with_latents=enc is not None) as rec:
        log_scene(rec, info, [arranged[i] for i in scene_idx], attention=attention)
        if enc is not None:
            lt = latent_tracks([arranged[i] for i in episode_idx], [pca.transform(m) for m in enc.mu])
            log_latents(rec, info, lt, pca)
    took = time.perf_counter() - t_start
    what = f"{len(scene_idx)} window{'s' if len(scene_idx) != 1 else ''}"
    if enc is not None:
        ev = " + ".join(f"{100 * e:.0f}%" for e in pca.explained[:2])
        what += f" + latent trajectories over {len(episode_idx)} windows (PCA axes explain {ev} of the variance)"
    print(f"wrote {args.out} ({what}) in {took:.1f} s; open it with: rerun {args.out}", file=sys.stdout)
    if args.spawn:
        open_viewer(args.out)
        print(f"opened the rerun viewer on {args.out}")
    return 0
