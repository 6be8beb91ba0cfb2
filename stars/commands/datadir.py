"""Where the shared real data lives: for the command line and the tests, never the library.

The data folder (the one holding ``real/``) is ``$STARS_DATA_DIR`` if set, else
``../shared/data`` beside the project checkout. ``$STARS_DATA_DIR`` may also point at
``real/`` itself. Importers take a folder argument; only their command-line default and the
tests that need the recordings ask here, and tests skip with :func:`missing_data_message`
when the data is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "STARS_DATA_DIR"
"""Environment variable naming the data folder (the one holding ``real/``) or ``real/`` itself."""


def project_root() -> Path:
    """The project checkout (the folder holding the ``stars`` package)."""
    return Path(__file__).resolve().parents[2]


def data_dir() -> Path | None:
    """The shared data folder, or ``None`` when neither candidate exists (a fresh clone)."""
    env = os.environ.get(ENV_VAR)
    candidates = [Path(env).expanduser()] if env else []
    candidates.append(project_root().parent / "shared" / "data")
    for c in candidates:
        if c.is_dir():
            return c
    return None


def real_dir(*parts: str) -> Path | None:
    """``<data>/real/<parts...>`` if it exists, else ``None``."""
    base = data_dir()
    if base is None:
        return None
    real = base / "real" if (base / "real").is_dir() else base
    p = real.joinpath(*parts)
    return p if p.exists() else None


def missing_data_message(*parts: str) -> str:
    """The skip or error message when a real-data folder is absent."""
    where = "/".join(("real",) + parts)
    return (f"real data {where} not found: set ${ENV_VAR} to the folder holding real/ "
            f"or place it at {project_root().parent / 'shared' / 'data'}")


def resolve(folder, *parts: str) -> Path:
    """``folder`` if given, else the shared ``real/<parts>``; a :class:`UserError` naming where
    it looked when neither exists."""
    from stars.errors import UserError

    if folder is not None:
        return Path(folder)
    found = real_dir(*parts)
    if found is None:
        raise UserError(missing_data_message(*parts) + " (or give the folder)")
    return found
