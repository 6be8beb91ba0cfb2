"""rerun recordings of scenes, their interaction graphs and latent trajectories (``viz`` extra).

``stars view`` (:mod:`stars.viewer.cli`) writes a ``.rrd`` recording of one window or of the
consecutive windows of one group, on one timeline in seconds. :mod:`stars.viewer.scene` turns
windows into flat per-step arrays and sends them in bulk with ``rr.send_columns``;
:mod:`stars.viewer.latents` encodes windows with a trained run and projects the latents with a
PCA fitted on the dataset's latents; :mod:`stars.viewer.recording` opens the stream, lays out the
blueprint and writes the file atomically. The live simulator renderer
(``sim.render_rerun.RerunRenderer``) reuses the entity layout and colours of
:mod:`stars.viewer.style`.

rerun is imported only inside functions, through :func:`require_rerun`, so that this package
imports without the extra and the CLI can say how to install it.
"""

from __future__ import annotations

from stars.errors import UserError

INSTALL_HINT = "pip install 'stars-socialnav[viz]'"


def require_rerun():
    """Import and return the ``rerun`` module, or raise :class:`UserError` saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise UserError(f"the viewer needs rerun-sdk, which is not installed; install it with: {INSTALL_HINT}") from None
    return rerun
