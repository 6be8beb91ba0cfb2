"""The ``stars`` command line: one verb per pipeline stage.

This is the one place that wires all parts together. Each verb lives in its own module, which
is imported only when that verb runs, so ``stars --help`` and ``import stars`` stay light.
A verb module provides ``add_arguments(parser)`` and ``run(args) -> int``.

User mistakes raise :class:`stars.errors.UserError`; they are printed on one line as
``stars <verb>: error: ...`` and exit with code 2, without a traceback. So are the operating
system's refusals (``OSError``: permission, missing folder, a folder where a file belongs,
disk full, a file that exists), as ``stars <verb>: error: PATH: reason``; the atomic writers
(:mod:`stars.io`) have already removed their temporary files by then.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys

from stars.errors import Terminated

# verb -> (module, one-line help)
VERBS: dict[str, tuple[str, str]] = {
    "quickstart": ("stars.commands.quickstart", "generate, pretrain and evaluate end to end on a small budget"),
    "generate": ("sim.generate", "simulate labelled crowds from the scenario catalogue into a store"),
    "merge": ("stars.commands.merge", "join generated shards into one store"),
    "import": ("stars.commands.importer", "import trajectories (csv, navwareset, eth-ucy) into a store"),
    "info": ("stars.commands.info", "print what a store holds"),
    "pretrain": ("stars.train", "pretrain a STARS graph VAE on one or more stores"),
    "encode": ("stars.encode", "write frozen per-node latents of a store"),
    "evaluate": ("evaluation.cli", "probe frozen latents against baselines and write a report"),
    "diagnose": ("evaluation.diagnose", "latent diagnostics of a run on a store: active units, KL, reconstruction, probes"),
    "tune": ("evaluation.tune", "hyper-parameter search (Optuna, optional extra)"),
    "view": ("stars.viewer.cli", "write a rerun recording of a scene (viz extra)"),
    "scenarios": ("scenarios.cli", "list the scenario catalogue"),
    "clean": ("stars.commands.clean", "remove temporary files that killed runs left behind"),
}


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, unless the text already states one."""

    def _get_help_string(self, action):
        text = action.help or ""
        if (not action.option_strings or action.required or "default" in text.lower()
                or isinstance(action, (argparse._HelpAction, argparse._VersionAction))
                or action.default is argparse.SUPPRESS):
            return text
        if action.nargs == 0:  # a flag
            return f"{text} (default: {'on' if action.default else 'off'})"
        if action.default is None:
            return f"{text} (default: none)"
        return f"{text} (default: %(default)s)"


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    parser = argparse.ArgumentParser(
        prog="stars",
        description="STARS: labelled multi-agent interaction data, graph VAE pretraining and probes.",
    )
    from stars import __version__

    parser.add_argument("--version", action="version", version=f"stars {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    subparsers = {}
    for verb, (_, help_text) in VERBS.items():
        subparsers[verb] = sub.add_parser(verb, help=help_text, description=help_text,
                                          formatter_class=DefaultsHelpFormatter)
    return parser, subparsers


_H5_NAME = re.compile(r"(?:file ?name|name) = '([^']+)'")
_H5_ERRNO = re.compile(r"errno = (\d+)")


def hdf5_os_error(e: RuntimeError) -> OSError | None:
    """The ``OSError`` inside an h5py ``RuntimeError`` from a failed file write (h5py reports
    some write failures, e.g. at close, as ``RuntimeError``), or ``None`` for anything else."""
    text = str(e)
    m, n = _H5_ERRNO.search(text), _H5_NAME.search(text)
    if m is None or n is None or "file write failed" not in text and "unable to open file" not in text:
        return None
    code = int(m.group(1))
    return OSError(code, os.strerror(code), n.group(1))


def describe_os_error(e: OSError) -> str:
    """One line for an ``OSError``: ``PATH: reason`` (a temporary's name is shown as its target's).

    h5py's errors carry the path and the reason only inside a long message (``name = '...'``,
    ``errno = 13``); both are taken from there.
    """
    from stars.io import target_name

    names = [os.fsdecode(n) for n in (e.filename, e.filename2) if n is not None]
    text = str(e)
    if not names:
        m = _H5_NAME.search(text)
        if m:
            names = [m.group(1)]
    reason = None
    if e.errno and (names or not e.strerror):
        reason = os.strerror(e.errno)
        if e.strerror and e.strerror != reason and e.filename is not None:
            reason = e.strerror  # our own wording ("is a folder; expected a file name")
    reason = reason or e.strerror or text or type(e).__name__
    where = " -> ".join(dict.fromkeys(target_name(n) for n in names))
    line = f"{where}: {reason}" if where else reason
    return " ".join(line.split())


def _sigterm_as_exception():
    """Install a SIGTERM handler for this process; returns the previous one (or None)."""
    import os
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return None  # someone (a launcher, a test harness) already decided
    pid = os.getpid()

    def handler(signum, frame):
        if os.getpid() != pid:  # a forked worker: die as it would have
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second one must not interrupt the cleanup
        raise Terminated()

    signal.signal(signal.SIGTERM, handler)
    return signal.SIG_DFL


def main(argv: list[str] | None = None) -> int:
    import signal

    from stars.errors import UserError

    argv = list(sys.argv[1:] if argv is None else argv)
    parser, subparsers = build_parser()
    # Only the chosen verb's module is imported (and only it adds its arguments).
    verb = next((a for a in argv if not a.startswith("-")), None)
    if verb in VERBS:
        module_name = VERBS[verb][0]
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name and module_name.startswith(e.name):
                print(f"stars {verb}: error: this verb is not available in this build "
                      f"({module_name} missing)", file=sys.stderr)
                return 2
            raise
        module.add_arguments(subparsers[verb])
    args = parser.parse_args(argv)
    if args.verb is None:
        parser.print_help()
        return 0
    world = int(os.environ.get("WORLD_SIZE", "1") or 1)
    # under torchrun every rank meets the same user error: one of them says it
    say = int(os.environ.get("RANK", "0") or 0) == 0
    if world > 1 and args.verb != "pretrain":
        if say:
            print(f"stars {args.verb}: error: only `pretrain` runs under torchrun (WORLD_SIZE={world}); "
                  f"run `stars {args.verb}` as one process", file=sys.stderr)
        return 2
    previous = _sigterm_as_exception()
    try:
        rc = module.run(args)
    except UserError as e:
        if say:
            print(f"stars {args.verb}: error: {e}", file=sys.stderr)
        return 2
    except Terminated:
        if say:
            print(f"stars {args.verb}: terminated; no partial output was kept", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        if say:
            print(f"stars {args.verb}: interrupted; no partial output was kept", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # `stars info X.h5 | head`: the reader left; say nothing more and exit quietly.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as e:
        if say:
            print(f"stars {args.verb}: error: {describe_os_error(e)}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        os_error = hdf5_os_error(e)
        if os_error is None:
            raise
        if say:
            print(f"stars {args.verb}: error: {describe_os_error(os_error)}", file=sys.stderr)
        return 2
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
