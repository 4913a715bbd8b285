"""The per-step tables of a run: ``steps.csv`` (scalars) and ``steps.jsonl`` (everything).

Every row is written, flushed and fsync'ed before :meth:`StepLog.append` returns, so a
crash loses at most the step in progress. The CSV holds the scalar columns (one row per
step, spreadsheet-friendly); the JSON-lines file holds the same rows plus the arrays
(tracked backbone, predicted shape, servo positions) that do not fit a CSV cell.
:func:`read_steps` reads the JSON-lines file back and tolerates a torn last line.
Also here: ``run.json``, the run's description, replaced atomically.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

STEPS_CSV = 'steps.csv'
STEPS_JSONL = 'steps.jsonl'
RUN_JSON = 'run.json'


def _plain(value: Any) -> Any:
    """numpy scalars/arrays and tuples -> JSON-friendly values; NaN -> None."""
    if hasattr(value, 'tolist'):
        value = value.tolist()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


class StepLog:
    """Appends one row per step to ``steps.csv`` and ``steps.jsonl`` in ``directory``."""

    def __init__(self, directory: str | os.PathLike, columns: Iterable[str]) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self.rows = 0
        csv_path = self.directory / STEPS_CSV
        new = not csv_path.exists() or csv_path.stat().st_size == 0
        self._csv = open(csv_path, 'a', newline='', encoding='utf-8')  # noqa: SIM115
        self._jsonl = open(self.directory / STEPS_JSONL, 'a', encoding='utf-8')  # noqa: SIM115
        self._writer = csv.DictWriter(self._csv, fieldnames=self.columns, extrasaction='ignore')
        if new:
            self._writer.writeheader()
            self._sync(self._csv)

    @staticmethod
    def _sync(stream) -> None:
        stream.flush()
        os.fsync(stream.fileno())

    def append(self, row: dict[str, Any]) -> None:
        """Write one step (scalars to the CSV, everything to the JSON lines) and fsync."""
        plain = _plain(row)
        cells = {}
        for key in self.columns:
            value = plain.get(key)
            if isinstance(value, float):
                cells[key] = repr(value)
            elif value is None:
                cells[key] = ''
            elif isinstance(value, (list, dict)):
                cells[key] = json.dumps(value)
            else:
                cells[key] = value
        self._jsonl.write(json.dumps(plain, separators=(',', ':')) + '\n')
        self._sync(self._jsonl)
        self._writer.writerow(cells)
        self._sync(self._csv)
        self.rows += 1

    def close(self) -> None:
        for stream in (self._csv, self._jsonl):
            if not stream.closed:
                stream.close()


def read_steps(directory: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of ``steps.jsonl``; a torn (partially written) last line is skipped."""
    path = Path(directory) / STEPS_JSONL
    if not path.exists():
        return []
    rows = []
    for line in path.read_text(encoding='utf-8').splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return rows


def write_run_info(directory: str | os.PathLike, info: dict[str, Any]) -> Path:
    """Write ``run.json`` atomically (temp file, fsync, rename)."""
    path = Path(directory) / RUN_JSON
    tmp = path.with_name(path.name + '.part')
    with open(tmp, 'w', encoding='utf-8') as stream:
        json.dump(_plain(info), stream, indent=2, sort_keys=True)
        stream.write('\n')
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, path)
    return path


def read_run_info(directory: str | os.PathLike) -> dict[str, Any]:
    """``run.json`` of a run ({} if missing or unreadable)."""
    path = Path(directory) / RUN_JSON
    try:
        return json.loads(path.read_text(encoding='utf-8'))
    except (OSError, json.JSONDecodeError):
        return {}
