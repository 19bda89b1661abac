"""The results folder of a benchmark run: every file name in one place.

=========================== ==========================================================
``episodes.jsonl``          one line per finished episode, appended (flushed and
                            synced) the moment it finishes
``episodes.rejected.jsonl`` lines that ``--resume`` cut out of ``episodes.jsonl``
                            (unreadable or duplicated), kept verbatim
``config.json``             the settings of every episode in ``episodes.jsonl``
                            (``--resume`` checks each record against it)
``summary.json``            ``{"rows": [...]}``, one row per controller and scenario
``summary.md``              the table, units in the headers
``marl_eval.json``          the episodes in marl-eval's layout, seed blocks as runs
                            (see :mod:`formation_env.bench.report`)
``aggregate.json``          rliable's IQM, probabilities of improvement and
                            performance profile across scenarios
``aggregate.md``            the same as tables
``run.json``                how the last run went: command, provenance, machine, time
``errors.jsonl``            chunks whose controller raised (the run goes on)
``traces/``                 trajectories of the first episodes of each row (for plots)
``plots/``                  the figures (see :mod:`formation_env.bench.plots`)
``videos/``                 ``formation-bench --render`` output by default
``.formation-bench``        the marker: this folder was created by formation-bench
                            (JSON, ``{"layout": LAYOUT_VERSION}``)
``.formation-bench.lock``   held by the run that writes the folder
=========================== ==========================================================

Every file but the two appended ``.jsonl`` logs is written whole to a temporary file
and moved into place (``os.replace``), so a reader or a kill never sees half a file.

The benchmark deletes or replaces only these files (and their temporaries), and only
in a folder that carries the marker: a folder is judged by :meth:`ResultsLayout.kind` before
anything in it changes.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "EPISODES",
    "REJECTED",
    "CONFIG",
    "SUMMARY_JSON",
    "SUMMARY_MD",
    "MARL_EVAL",
    "AGGREGATE_JSON",
    "AGGREGATE_MD",
    "RUN",
    "ERRORS",
    "TRACES",
    "PLOTS",
    "VIDEOS",
    "LOCK",
    "MARKER",
    "RESULT_FILES",
    "LAYOUT_VERSION",
    "FIGURE_STEMS",
    "TRACE_KEYS",
    "MAX_LABEL_BYTES",
    "ResultsLayout",
    "trace_path",
    "safe_name",
    "label_problem",
]

EPISODES = "episodes.jsonl"
REJECTED = "episodes.rejected.jsonl"
CONFIG = "config.json"
SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
MARL_EVAL = "marl_eval.json"
AGGREGATE_JSON = "aggregate.json"
AGGREGATE_MD = "aggregate.md"
RUN = "run.json"
ERRORS = "errors.jsonl"
TRACES = "traces"
PLOTS = "plots"
VIDEOS = "videos"
LOCK = ".formation-bench.lock"
MARKER = ".formation-bench"
LAYOUT_VERSION = 1
"""Version of this layout, written in the marker (a later layout raises it)."""
FIGURE_STEMS = ("rates", "min_distance", "time_to_formation", "performance_profile")
"""Figures in ``plots/``: ``<stem>.png``, or pages ``<stem>_<k>.png``."""
TRACE_KEYS = (
    "time_s",
    "poses",
    "front_points",
    "min_distance",
    "formation_error",
    "offsets",
    "d",
)
"""Arrays of a trace file; one without all of them is torn and simulated again."""
MAX_LABEL_BYTES = 120
"""Longest controller label (UTF-8 bytes of its file-name form): every file name
built from it stays under the 255 bytes that file systems allow."""

RESULT_FILES = (
    EPISODES,
    REJECTED,
    CONFIG,
    SUMMARY_JSON,
    SUMMARY_MD,
    MARL_EVAL,
    AGGREGATE_JSON,
    AGGREGATE_MD,
    RUN,
    ERRORS,
)
# Names the benchmark gives traces and figures: only these are ever removed.
_TRACE_NAME = re.compile(r".+__.+__\d{4,}\.npz")
_FIGURE_NAME = re.compile(rf"(?:{'|'.join(FIGURE_STEMS)})(?:_\d+)?\.png")
# A temporary of atomic_writer: ``.NAME.PID.HEX.tmp``.
_TEMPORARY = re.compile(r"\.(?P<name>.+)\.\d+\.[0-9a-f]+\.tmp")
# What an older formation-bench wrote to run.json (before folders were marked).
_LEGACY_RUN_KEYS = frozenset({"command", "backend", "workers", "status", "provenance"})


def safe_name(text: str) -> str:
    """``text`` as a file-name part: only letters, digits and ``-_.`` are kept.

    Two labels that differ only in replaced characters (``a/b`` and ``a_b``) would
    share a name, so a short hash of the original text follows whenever a character
    was replaced.
    """
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text)
    if safe == text and not text.startswith("."):
        return safe
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:8]
    return f"{safe.lstrip('.')}-{digest}"


def label_problem(label: Any) -> str | None:
    """Why ``label`` cannot name a row (its files), or ``None`` if it can.

    A label must be a non-empty string without control characters (they would break
    ``summary.md``) and short enough that its trace and video file names fit.
    """
    if not isinstance(label, str) or not label.strip():
        return "must be a non-empty string"
    if any(not ch.isprintable() for ch in label):
        return "holds a control character; use printable characters"
    size = len(safe_name(label).encode("utf-8"))
    if size > MAX_LABEL_BYTES:
        return (
            f"is too long ({len(label)} characters, {size} bytes as a file name; at "
            f"most {MAX_LABEL_BYTES}); give a shorter LABEL=TARGET"
        )
    return None


@dataclass(frozen=True)
class ResultsLayout:
    """Paths of one results folder.

    Attributes:
        root: the folder (``--out``).
    """

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def episodes(self) -> Path:
        """``episodes.jsonl``."""
        return self.root / EPISODES

    @property
    def rejected(self) -> Path:
        """``episodes.rejected.jsonl``."""
        return self.root / REJECTED

    @property
    def config(self) -> Path:
        """``config.json``."""
        return self.root / CONFIG

    @property
    def summary_json(self) -> Path:
        """``summary.json``."""
        return self.root / SUMMARY_JSON

    @property
    def summary_md(self) -> Path:
        """``summary.md``."""
        return self.root / SUMMARY_MD

    @property
    def run(self) -> Path:
        """``run.json``."""
        return self.root / RUN

    @property
    def errors(self) -> Path:
        """``errors.jsonl``."""
        return self.root / ERRORS

    @property
    def traces(self) -> Path:
        """``traces/``."""
        return self.root / TRACES

    @property
    def plots(self) -> Path:
        """``plots/``."""
        return self.root / PLOTS

    @property
    def lock(self) -> Path:
        """The lock file."""
        return self.root / LOCK

    @property
    def marker(self) -> Path:
        """The marker file that says the folder is a formation-bench results folder."""
        return self.root / MARKER

    def marker_text(self) -> str:
        """The content of a new marker file."""
        return (
            json.dumps({"formation_bench": "results", "layout": LAYOUT_VERSION}) + "\n"
        )

    def marker_problem(self) -> str | None:
        """Why the marker is not a valid one of this layout (``None``: it is)."""
        try:
            value = json.loads(self.marker.read_bytes())
        except (OSError, ValueError, RecursionError) as error:
            return f"cannot be read ({type(error).__name__}: {error})"
        if not isinstance(value, dict) or value.get("formation_bench") != "results":
            return "is not a formation-bench marker"
        version = value.get("layout")
        if version != LAYOUT_VERSION:
            return (
                f"says layout {version!r}, this formation-bench writes layout "
                f"{LAYOUT_VERSION}; use the formation-bench that wrote it"
            )
        return None

    def kind(self) -> str:
        """What the folder is, judged without changing it.

        Returns:
            ``"missing"``, ``"file"`` (not a folder), ``"empty"`` (nothing but a
            marker and a lock, and in a marked folder the ``videos/`` of
            ``--render``), ``"marked"`` (a results folder with a valid marker),
            ``"bad_marker"``, ``"legacy"`` (no marker, but the ``run.json`` and
            ``episodes.jsonl`` of a run of an older formation-bench) or
            ``"foreign"`` (anything else).
        """
        if not self.root.exists():
            return "missing"
        if not self.root.is_dir():
            return "file"
        marked = self.marker.exists() or self.marker.is_symlink()
        if marked and self.marker_problem() is not None:
            return "bad_marker"
        entries = self.foreign_entries()
        if not entries or (marked and [p.name for p in entries] == [VIDEOS]):
            return "empty"
        if marked:
            return "marked"
        return "legacy" if self._looks_legacy() else "foreign"

    def _looks_legacy(self) -> bool:
        if not (self.episodes.is_file() and self.run.is_file()):
            return False
        try:
            value = json.loads(self.run.read_bytes())
        except (OSError, ValueError, RecursionError):
            return False
        return isinstance(value, dict) and _LEGACY_RUN_KEYS <= set(value)

    def trace(self, label: str, scenario: str, episode: int) -> Path:
        """The stored trajectory of one traced episode (``.npz``)."""
        return self.traces / f"{safe_name(label)}__{scenario}__{episode:04d}.npz"

    def trace_episode(self, path: Path) -> int:
        """The episode index in a trace file name (the inverse of :meth:`trace`)."""
        return int(Path(path).stem.rsplit("__", 1)[-1])

    def trajectory_plot(self, scenario: str) -> Path:
        """The figure of one scenario's traced paths."""
        return self.plots / "trajectories" / f"{scenario}.png"

    def video(self, label: str, scenario: str, seed: int) -> Path:
        """The default video file of ``formation-bench --render``."""
        return self.root / VIDEOS / f"{safe_name(label)}__{scenario}__seed{seed}.gif"

    def trace_complete(self, path: Path | str) -> bool:
        """Whether a trace file holds every array of :data:`TRACE_KEYS`, readable.

        A file cut short by a kill or a full disk (or damaged later) is not: its
        episode is simulated again by ``--resume``.
        """
        import numpy as np

        try:
            with np.load(path, allow_pickle=False) as data:
                if not set(TRACE_KEYS) <= set(data.files):
                    return False
                for key in TRACE_KEYS:  # reading each array checks its CRC
                    np.asarray(data[key])
        except Exception:  # noqa: BLE001 - whatever fails to read is torn
            return False
        return True

    def _owned(self, folder: Path, pattern: re.Pattern) -> list[Path]:
        if not folder.is_dir() or folder.is_symlink():
            return []
        return [p for p in folder.iterdir() if pattern.fullmatch(p.name)]

    def result_files(self) -> list[Path]:
        """Every file of this layout that a run wrote and that exists now.

        These, and only these, are what ``--overwrite`` removes: the fixed files,
        traces and figures by the names the benchmark gives them. Anything else in the
        folder (a file of yours, ``videos/``) stays.
        """
        files = [self.root / name for name in RESULT_FILES]
        files += self._owned(self.traces, _TRACE_NAME)
        files += self._owned(self.plots, _FIGURE_NAME)
        files += self._owned(self.plots / "trajectories", re.compile(r".+\.png"))
        return [path for path in files if path.is_file() and not path.is_symlink()]

    def temporaries(self) -> list[Path]:
        """Half-written files of a killed run: temporaries of the layout's own files.

        ``atomic_writer`` writes ``NAME`` through ``.NAME.PID.HEX.tmp``; only those of
        a ``NAME`` of this layout count, so a file of yours named like one stays.
        """
        wanted = [
            (self.root, lambda n: n in RESULT_FILES),
            (self.traces, _TRACE_NAME.fullmatch),
            (self.plots, _FIGURE_NAME.fullmatch),
            (self.plots / "trajectories", lambda n: n.endswith(".png")),
        ]
        found = []
        for folder, owned in wanted:
            for path in self._owned(folder, _TEMPORARY):
                if owned(_TEMPORARY.fullmatch(path.name)["name"]) and path.is_file():
                    found.append(path)
        return found

    def foreign_entries(self) -> list[Path]:
        """Entries other than the marker and the lock: what makes the folder non-empty."""
        if not self.root.is_dir():
            return []
        return sorted(p for p in self.root.iterdir() if p.name not in (LOCK, MARKER))


def trace_path(out: Path | str, label: str, scenario: str, episode: int) -> Path:
    """Where the trajectory of one traced episode is stored (see ``ResultsLayout.trace``).

    Args:
        out: the results folder.
        label: the controller's label.
        scenario: the scenario's name.
        episode: the episode's index.
    """
    return ResultsLayout(Path(out)).trace(label, scenario, episode)
