"""Reading large input files (issue 16): the measurement CSV at 20 000 to 400 000 rows.

The reader converts whole columns with numpy and checks duplicate pose ids with a counter, so
its time grows linearly with the rows (it was quadratic: 20 000 rows took 5.7 s, 40 000 24.5 s).
"""

from __future__ import annotations

import tempfile
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from bench_timing import Table, measure

from katanad.arm.coding import STOCK_LIMITS_DEG
from katanad.calibration.problem import Measurements
from katanad.interchange.csv import read_measurements, write_measurements

CSV_ROWS = (20_000, 40_000, 400_000)


def _measurements(rows: int) -> Measurements:
    rng = np.random.default_rng(rows)
    q = rng.uniform(STOCK_LIMITS_DEG[:, 0], STOCK_LIMITS_DEG[:, 1], (rows, 5))
    position = rng.uniform(-400.0, 400.0, (rows, 3))
    return Measurements(q, position, None, tuple(f"p{i}" for i in range(rows)))


def csv_read_table(repeat: int) -> tuple[Table, dict[str, Any]]:
    table = Table(
        "read_measurements: a measurement CSV with pose ids",
        ["rows", "file MiB", "read median s", "spread s", "per row us"],
    )
    headline: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rows in CSV_ROWS:
            path = Path(tmp) / f"poses-{rows}.csv"
            write_measurements(path, _measurements(rows))
            timing = measure(partial(read_measurements, path), repeat)
            table.add(
                f"{rows:,}".replace(",", " "),
                f"{path.stat().st_size / 2**20:.1f}",
                f"{timing.median:.2f}",
                f"{timing.low:.2f}..{timing.high:.2f}",
                timing.per(rows),
            )
            headline[f"csv {rows}"] = timing
    return table, headline


if __name__ == "__main__":
    print(csv_read_table(3)[0].text())
