"""The log of a training run: RUN/log.csv, and TensorBoard events where the package is installed.

Where it sits: `graphmoglow.train` opens a `RunLog` for its steps (only rank 0 writes) and,
on ``--resume``, cuts the CSV back to the resumed checkpoint's step with `trim_log`;
`graphmoglow.figures` draws the training curves from the CSV.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from .atomic import save_with


LOG_FIELDS = ["step", "lr", "train_nll", "val_nll", "val_bits_per_frame", "steps_per_s", "wall_s"]


def trim_log(path: Path, upto: int) -> None:
    """Keep the CSV rows of steps <= `upto` (rows past the resumed checkpoint were lost)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("step", "").isdigit() and int(r["step"]) <= upto]

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, LOG_FIELDS)
            w.writeheader()
            w.writerows(rows)

    save_with(path, write)


class RunLog:
    """CSV (always) and TensorBoard (if installed) logs of rank 0."""

    def __init__(self, run: Path, enabled: bool):
        self.enabled = enabled
        self.path = run / "log.csv"
        self.tb = None
        if not enabled:
            return
        if not self.path.exists():
            with open(self.path, "w", newline="") as f:
                csv.DictWriter(f, LOG_FIELDS).writeheader()
        try:
            from torch.utils.tensorboard import SummaryWriter  # needs the optional package

            self.tb = SummaryWriter(str(run / "tb"))
        except Exception:
            self.tb = None

    def row(self, **values: Any) -> None:
        if not self.enabled:
            return
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writerow({k: values.get(k, "") for k in LOG_FIELDS})
        if self.tb is not None:
            for k in ("lr", "train_nll", "val_nll", "val_bits_per_frame", "steps_per_s"):
                if values.get(k) not in (None, ""):
                    self.tb.add_scalar(k, float(values[k]), int(values["step"]))

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
