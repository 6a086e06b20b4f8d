"""The training logs' CSV writer (train_log.csv, distill_log.csv, eval_log.csv)."""

from __future__ import annotations

import csv
from pathlib import Path


class CsvLog:
    """Append rows to a CSV, floats to 6 significant digits. A row with new columns (episode terms appear once
    episodes end) rewrites the file with the wider header, earlier rows left blank there; a resumed run keeps the
    file's columns."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fields: list[str] | None = None
        if path.exists():
            with open(path, newline="") as f:
                self.fields = next(csv.reader(f), None)

    def write(self, row: dict) -> None:
        row = {k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()}
        if self.fields is not None and not set(row) <= set(self.fields):
            with open(self.path, newline="") as f:
                rows = list(csv.DictReader(f))
            self.fields = self.fields + [k for k in row if k not in self.fields]
            tmp = self.path.with_name(f".{self.path.name}.tmp")
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=self.fields, restval="")
                w.writeheader()
                w.writerows(rows)
            tmp.replace(self.path)
        new = self.fields is None
        self.fields = self.fields or list(row)
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields, restval="")
            if new:
                w.writeheader()
            w.writerow(row)
