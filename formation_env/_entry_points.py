"""Installed entry points by group, read once until an install can have changed them.

``importlib.metadata.entry_points`` reads every installed distribution's metadata on
each call: about 17 ms here with 130 distributions. Every controller lookup made one
or two of those calls, so the benchmark's start (a controller per row: 144 on the
standard suite) spent 3-4 s in them. The lookup is kept here, keyed by ``sys.path``
and the modification time of each of its folders: an install or uninstall adds or
removes a ``.dist-info`` folder in one of them, which changes that folder's time,
and the next lookup reads the metadata again.
"""

from __future__ import annotations

import os
import sys
from importlib import metadata

__all__ = ["installed"]

_CACHE: dict[str, tuple[tuple, dict[str, metadata.EntryPoint]]] = {}


def _stamp() -> tuple:
    """``sys.path`` with the modification time [ns] of each folder (None: none)."""
    stamp = []
    for entry in sys.path:
        try:
            mtime = os.stat(entry or ".").st_mtime_ns
        except (OSError, ValueError):  # a missing folder, a bad name
            mtime = None
        stamp.append((entry, mtime))
    return tuple(stamp)


def installed(group: str) -> dict[str, metadata.EntryPoint]:
    """The installed entry points of ``group`` by name (a fresh dict each call).

    Args:
        group: the entry point group, e.g. ``"formation_env.controllers"``.
    """
    stamp = _stamp()
    hit = _CACHE.get(group)
    if hit is None or hit[0] != stamp:
        found = {ep.name: ep for ep in metadata.entry_points(group=group)}
        hit = _CACHE[group] = (stamp, found)
    return dict(hit[1])
