"""A study's directory: what was asked, each finished task's record, and the study's table.

Layout of ``DIR``:

- ``study.json``: the study's settings (kind, problem, parameters, seeds, options ...), written
  first; ``--resume`` compares a resumed call's settings with it and refuses other settings;
- ``tasks/KEY.json``: one finished task's row of the table (written last, so its presence means
  the task is done), and beside it the task's own files (``tasks/KEY.npz``, a ring result);
- ``study.parquet`` and ``study.csv``: the table, one row per task, rewritten from the rows
  whenever the study ends (finished or not);
- ``progress.json``: how many tasks this run computed and how many it found done (``reused``).

Every file is written to a temporary name and renamed into place
(:func:`periodic_ocp.outputs.write_atomically`), so a study stopped at any instant (Ctrl-C, a
killed process, a full disk) leaves whole files only, and ``--resume`` recomputes exactly the
tasks that have no row.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InputError
from ..outputs import make_out_dir, write_atomically

SETTINGS = "study.json"
TABLE_STEM = "study"
PROGRESS = "progress.json"
TASKS = "tasks"


class StudyDirectory:
    """The directory of one study (module docstring), opened for a new study or to resume one.

    ``settings`` (JSON-able) says what the study is; a new study needs an empty or missing
    ``path``; ``resume=True`` needs a study there with the same settings (an InputError naming
    ``resume`` says which setting differs)."""

    def __init__(self, path, settings: dict, resume: bool = False, field: str = "out"):
        self.path = Path(path)
        self.field, self.resume = field, resume
        self.settings = json.loads(json.dumps(settings))  # what a reload would give (tuples as lists)
        existing = self.path / SETTINGS
        if resume:
            if not existing.is_file():
                raise InputError("resume", f"{self.path} holds no study to resume (no {SETTINGS}); "
                                           "drop --resume to start one there")
            _same_settings(json.loads(existing.read_text()), self.settings, self.path)
        elif self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise InputError(field, f"{self.path} is not an empty directory; give --resume (resume=True) to "
                                    "complete the study in it, or another directory")
        self.opened = False

    def open(self) -> "StudyDirectory":
        """Create the directory (and its parents) and write the settings of a new study: once the
        study's engine runs, so that a study refused before any work leaves nothing behind."""
        if not self.opened:
            make_out_dir(self.path, self.field)
            (self.path / TASKS).mkdir(exist_ok=True)
            if not self.resume:
                self._write_json(self.path / SETTINGS, self.settings)
            self.opened = True
        return self

    # ---- tasks -------------------------------------------------------------------------------
    def row_path(self, key: str) -> Path:
        return self.path / TASKS / f"{key}.json"

    def file_path(self, key: str, suffix: str) -> Path:
        """Where task ``key`` keeps a file of its own (``suffix``: ``".npz"``)."""
        return self.path / TASKS / f"{key}{suffix}"

    def done(self, key: str) -> bool:
        """Whether task ``key`` finished in an earlier run (its row is there)."""
        return self.row_path(key).is_file()

    def row(self, key: str) -> dict:
        """The row of a finished task."""
        return json.loads(self.row_path(key).read_text())

    def record(self, key: str, row: dict) -> None:
        """Write task ``key``'s row (its files must be written before: the row marks it done)."""
        self._write_json(self.row_path(key), row)

    # ---- the study's table -------------------------------------------------------------------
    def table_paths(self, stem: str = TABLE_STEM) -> tuple[Path, Path]:
        """Where :meth:`write_table` writes table ``stem``: its Parquet and CSV files."""
        return self.path / f"{stem}.parquet", self.path / f"{stem}.csv"

    def write_table(self, rows: list[dict], computed: int, reused: int, stem: str = TABLE_STEM) -> tuple[Path, Path]:
        """The table of ``rows`` as ``STEM.parquet`` and ``STEM.csv`` (nested values as JSON
        text), and for the study's own table ``progress.json`` (``computed``, ``reused``: this
        run's tasks computed and found done); returns the two table paths."""
        import pandas as pd  # lazy: 0.5 s to import, only the end of a study needs it

        frame = pd.DataFrame([{k: _cell(v) for k, v in row.items()} for row in rows])
        parquet, csv = self.table_paths(stem)
        write_atomically(parquet, lambda tmp: frame.to_parquet(tmp, index=False), self.field)
        write_atomically(csv, lambda tmp: frame.to_csv(tmp, index=False), self.field)
        if stem == TABLE_STEM:
            self._write_json(self.path / PROGRESS, dict(tasks=len(rows), computed=computed, reused=reused))
        return parquet, csv

    def _write_json(self, path: Path, value) -> None:
        text = json.dumps(value, indent=1, allow_nan=True)
        write_atomically(path, lambda tmp: tmp.write_text(text), self.field)


def _cell(value):
    """A table cell: numbers and text as they are, anything nested as JSON text."""
    if isinstance(value, (dict, list, tuple)):
        return json.dumps(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def _same_settings(old: dict, new: dict, path: Path) -> None:
    """InputError ``resume`` naming the first setting in which ``new`` differs from ``old``."""
    for name in sorted(set(old) | set(new)):
        a, b = old.get(name), new.get(name)
        if not _equal(a, b):
            raise InputError("resume", f"the study in {path} was started with {name} = {json.dumps(a)}, "
                                       f"this call has {json.dumps(b)}; resume with the same settings, or start "
                                       "a new study in another directory")


def _equal(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def read_table(path) -> "object":
    """A study's table (a pandas DataFrame) from its directory or its ``.parquet`` file."""
    import pandas as pd

    path = Path(path)
    if path.is_dir():
        path = path / f"{TABLE_STEM}.parquet"
    return pd.read_parquet(path)


def study_progress(path) -> Optional[dict]:
    """A study directory's ``progress.json`` (tasks, computed, reused), None when it has none."""
    target = Path(path) / PROGRESS
    return json.loads(target.read_text()) if target.is_file() else None
