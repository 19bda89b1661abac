"""Where a run's numbers came from: versions, the git commit, model hashes (run.json).

Nothing here imports the packages it reports: versions come from the installed
distributions' metadata (:mod:`importlib.metadata`), so recording torch's version
costs no torch import.
"""

from __future__ import annotations

import os
import platform
import subprocess
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

from formation_env._files import sha256_file

__all__ = ["provenance", "package_versions", "git_commit", "sha256_file", "machine"]

PACKAGES = (
    "formation-env",
    "numpy",
    "gymnasium",
    "pettingzoo",
    "torch",
    "stable-baselines3",
)
"""Distributions whose versions ``run.json`` records (``None`` when not installed)."""


def package_versions(names: Iterable[str] = PACKAGES) -> dict[str, str | None]:
    """Installed versions of the named distributions, ``None`` for a missing one."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_commit(where: Path | str | None = None) -> dict[str, Any] | None:
    """The git commit of the source tree of ``formation_env`` (or of ``where``).

    Returns:
        ``{"commit": sha, "dirty": bool}``, or ``None`` when git is not installed,
        the tree is no git checkout (an installed wheel) or git fails.
    """
    if where is None:
        where = Path(__file__).resolve().parents[2]
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}  # never take the index lock

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", "-C", str(where), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
            env=env,
        )
        return done.stdout.strip()

    try:
        top = Path(git("rev-parse", "--show-toplevel")).resolve()
        # An installed package inside some other repository is not that repository.
        if not (top / "formation_env").is_dir():
            return None
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": dirty}


def machine() -> dict[str, Any]:
    """The CPU, cores, system and Python of this machine."""
    from formation_env.bench.config import default_workers

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": default_workers(),
        "system": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
    }


def provenance(models: Iterable[dict[str, Any]] = ()) -> dict[str, Any]:
    """What ``run.json`` records about the code behind a run.

    Args:
        models: one ``{"controller", "scenario", "path", "sha256"}`` per model file a
            learned controller loaded.

    Returns:
        ``formation_env_version``, ``git`` (see :func:`git_commit`), ``packages``
        (see :func:`package_versions`) and ``models``.
    """
    versions = package_versions()
    return {
        "formation_env_version": versions.pop("formation-env"),
        "git": git_commit(),
        "packages": versions,
        "models": list(models),
    }
