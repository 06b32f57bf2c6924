"""A campaign's table: runs.parquet (pyarrow) or runs.csv, written atomically and read back."""

from __future__ import annotations

import os
from pathlib import Path

from sim.output import atomic_write


def _columns(records: list[dict]) -> list[str]:
    cols: list[str] = []
    seen = set()
    for rec in records:
        for k in rec:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    return cols


def write_table(records: list[dict], out: Path) -> Path:
    """runs.parquet (pyarrow) or runs.csv (without it), atomically; returns its path."""
    cols = _columns(records)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pa = None
    if pa is not None:
        table = pa.Table.from_pylist([{c: rec.get(c) for c in cols} for rec in records])
        path = out / "runs.parquet"
        atomic_write(path, lambda fh: pq.write_table(table, fh), binary=True)
        return path
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for rec in records:
        w.writerow(["" if rec.get(c) is None else
                    (repr(rec[c]) if isinstance(rec[c], float) else rec[c]) for c in cols])
    path = out / "runs.csv"
    atomic_write(path, buf.getvalue())
    return path


def read_table(path: str | os.PathLike) -> list[dict]:
    """The rows of runs.parquet or runs.csv (numbers as floats, empty as None)."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq
        return pq.read_table(path).to_pylist()
    import csv

    out = []
    with open(path, encoding="utf-8", newline="") as fh:
        for row in csv.DictReader(fh):
            rec = {}
            for k, v in row.items():
                if v == "":
                    rec[k] = None
                elif v in ("True", "False"):
                    rec[k] = v == "True"
                else:
                    try:
                        rec[k] = float(v) if k not in ("run_id", "case", "seed") else int(v)
                    except ValueError:
                        rec[k] = v
            out.append(rec)
    return out
