"""Warp's console output for the package's scripts and tests."""

from __future__ import annotations

import os

import warp as wp

LOG_MODULES_ENV = "PEPC_WARP_LOG_MODULES"
"""Set to 1 to keep Warp's per-module load messages (which modules compiled, and for how long)."""


def quiet_warp() -> None:
    """Silence Warp's start-up banner and its per-module load messages, keeping its warnings.

    Warp 1.20 replaced ``wp.config.quiet`` with ``wp.config.log_level``; setting ``quiet`` there
    only adds an unread attribute, so this sets whichever the installed Warp reads. Call it before
    ``wp.init()`` to silence the banner too. ``PEPC_WARP_LOG_MODULES=1`` leaves Warp as it is."""
    if os.environ.get(LOG_MODULES_ENV) == "1":
        return
    if hasattr(wp.config, "log_level") and hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = wp.LOG_WARNING
    else:  # Warp < 1.20
        wp.config.quiet = True
