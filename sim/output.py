"""Run outputs shared by ``sim``, ``sitl`` and ``replay``: the CSV, the summary, the console text.

Files are written to a temporary name and renamed, so a reader never sees half a file:
:class:`AtomicFile` (and :func:`atomic_write`, its one-call form) is the one way the
project writes a file atomically: run outputs here, the bridge's checkpoint and
parameter file, a campaign's manifest, chunks and table. :func:`read_csv` is the one
reader of the numeric CSVs the project writes (run CSVs, the plant's truth, the
bridge's state CSV).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import IO, NamedTuple


class AtomicFile:
    """A file written under a temporary name beside ``path`` (``.NAME.tmpPID``) and renamed
    onto it by :meth:`commit` (after flush and fsync), or removed by :meth:`abort`: a
    reader sees the old file or the new one, never half of one. As a context manager it
    commits on success and aborts on an exception.

    Parameters: ``path`` the file to replace (its folder is created if missing);
    ``binary`` open the temporary file in binary mode (else UTF-8 text, ``newline=""``).
    """

    def __init__(self, path: str | os.PathLike, *, binary: bool = False):
        self.path = Path(path)
        if self.path.parent and not self.path.parent.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp{os.getpid()}")
        self.fh: IO = (open(self.tmp, "wb") if binary  # noqa: SIM115
                       else open(self.tmp, "w", newline="", encoding="utf-8"))  # noqa: SIM115

    def commit(self) -> None:
        """Flush, fsync, close and rename onto ``path``."""
        self.fh.flush()
        os.fsync(self.fh.fileno())
        self.fh.close()
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        """Close and remove the temporary file; ``path`` is left as it was."""
        if not self.fh.closed:
            self.fh.close()
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> IO:
        return self.fh

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            try:
                self.commit()
            finally:
                self.abort()  # a commit that failed leaves no temporary file
        else:
            self.abort()


def atomic_write(path: str | os.PathLike, content: str | bytes | Callable[[IO], None], *,
                 binary: bool = False) -> None:
    """Write ``path`` atomically (:class:`AtomicFile`).

    Parameters: ``content`` the text or bytes to write, or a function that writes to the
    open file; ``binary`` open it in binary mode (implied by bytes content).
    """
    with AtomicFile(path, binary=binary or isinstance(content, bytes)) as fh:
        if callable(content):
            content(fh)
        else:
            fh.write(content)


def replace_between(page: str | os.PathLike, begin: str, end: str, text: str) -> bool:
    """Replace what stands between the markers ``begin`` and ``end`` of ``page`` with
    ``text`` (atomically); False, and nothing written, if the page or a marker is missing."""
    try:
        old = Path(page).read_text(encoding="utf-8")
    except OSError:
        return False
    a, b = old.find(begin), old.find(end)
    if a < 0 or b < a:
        return False
    atomic_write(page, old[:a + len(begin)] + "\n\n" + text + "\n\n" + old[b:])
    return True


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):  # float(): a numpy float64 (a float) reprs as np.float64(…)
        return repr(float(v))
    return str(v)


def write_csv(path: str | os.PathLike, columns: Sequence[str], rows: Iterable[dict]) -> None:
    """One row per sample; empty cells for missing values (e.g. V4 without the truth)."""
    def write(fh):
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in columns])
    atomic_write(path, write)


class Table(NamedTuple):
    """A numeric CSV read back: its header and one dict per row."""

    columns: list[str]
    rows: list[dict]


def read_csv(path: str | os.PathLike, *, omit_empty: bool = False,
             skip_partial: bool = False, keep=None) -> Table:
    """Read a numeric CSV back (a run CSV, the plant's truth, the bridge's state CSV).

    Parameters: ``omit_empty`` leave empty cells out of their row's dict (else they are
    None); ``skip_partial`` leave out rows with fewer or more cells than the header (a
    child killed mid-write; a blank line is such a row), else such a row raises ValueError;
    ``keep`` a test of a row's raw cells (strings), before they are converted: rows it
    rejects are left out (None: every row).

    Returns: ``Table(columns, rows)``, the cells as floats. Raises ValueError (a cell that
    is not a number, a partial row) and StopIteration (an empty file).
    """
    with open(path, newline="", encoding="utf-8") as fh:
        rd = csv.reader(fh)
        cols = next(rd)
        rows = []
        for rec in rd:
            if skip_partial and len(rec) != len(cols):
                continue
            if keep is not None and not keep(rec):
                continue
            pairs = zip(cols, rec, strict=True)
            rows.append({c: float(v) for c, v in pairs if v != ""} if omit_empty else
                        {c: (float(v) if v != "" else None) for c, v in pairs})
    return Table(cols, rows)


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def write_json(path: str | os.PathLike, obj) -> None:
    atomic_write(path, lambda fh: json.dump(_json_safe(obj), fh, indent=2, sort_keys=False))


def human_summary(s: dict) -> str:
    """A few lines for the terminal."""
    def num(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    lines = [
        f"duration            {s['duration_s']:.1f} s of vehicle time, "
        f"{num(s.get('wall_s'), '.2f')} s wall",
        f"final path error    {s['final_pos_err_m']:.4f} m, heading "
        f"{math.degrees(s['final_heading_err_rad']):+.3f} deg",
        "converged (<0.1 m)  " + ("never" if s["t_converge_s"] is None
                                   else f"from t = {s['t_converge_s']:.0f} s"),
        _rms_line(s),
    ]
    if s.get("vc_hat") is not None:  # a baseline without estimates has none
        lines.append(
            f"current estimate    ({s['vc_hat'][0]:+.4f}, {s['vc_hat'][1]:+.4f}) m/s N,E"
            + ("" if s.get("vc_err_m_s") is None else f", error {s['vc_err_m_s']:.4f} m/s"))
    if s.get("phi_rel_err_pct"):
        lines.append("parameter error     " + ", ".join(
            f"{k} {num(v, '+.1f')} %" for k, v in s["phi_rel_err_pct"].items()))
    if s.get("V4_max_increase") is not None:
        lines.append(_v4_line(s["V4_max_increase"], s.get("mode")))
    tm = s["max_abs_tau"]
    lines.append(f"max |tau|           {tm[0]:.1f} N, {tm[1]:.1f} N, {tm[2]:.2f} N m; "
                 f"saturated {100 * s['saturated_fraction']:.1f} % of samples")
    return "\n".join(lines)


def _rms_line(s: dict) -> str:
    """The RMS error over the summary's window: "last 100 s", or the whole run if shorter."""
    rms = s["rms_pos_err_last_100s_m"]
    window = s.get("rms_window_s")
    if window is None or window >= 100.0 - 1e-9:
        return f"RMS error last 100 s {rms:.4f} m"
    return f"RMS error, whole run ({window:.4g} s) {rms:.4f} m"


def _v4_line(increase: float, mode: str | None) -> str:
    """V4's largest increase between samples, or that it never increased."""
    if increase <= 0.0:
        return (f"V4 (22)             never increased between samples "
                f"(smallest decrease {-increase:.3g})")
    why = "" if mode == "continuous" else " (zero-order hold of the sampled loop)"
    return f"V4 (22)             largest increase between samples {increase:+.3g}{why}"


class CsvStream:
    """A CSV written row by row and flushed at least every ``flush_period_s``, so a crash
    loses at most that much (for logs of long runs, unlike :func:`write_csv`)."""

    def __init__(self, path: str | os.PathLike, columns: Sequence[str],
                 flush_period_s: float = 1.0, append: bool = False):
        """``append``: continue a file that starts with the same header (a run resumed
        after a crash: its rows are kept, a row cut short by the crash is ended with a
        newline so that it stays a line of its own); otherwise the file is replaced."""
        import time

        self._time = time.monotonic
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.columns = tuple(columns)
        self.appended = append and _starts_with_header(path, self.columns)
        self._fh = open(path, "a" if self.appended else "w", newline="",  # noqa: SIM115
                        encoding="utf-8")
        self._w = csv.writer(self._fh, lineterminator="\n")
        if self.appended:
            if not _ends_with_newline(path):
                self._fh.write("\n")
        else:
            self._w.writerow(self.columns)
        self.flush_period_s = flush_period_s
        self._next = self._time() + flush_period_s

    def write(self, row: dict) -> None:
        # csv writes floats with repr (full precision) and None as an empty cell
        self._w.writerow([row.get(c) for c in self.columns])
        now = self._time()
        if now >= self._next:
            self._fh.flush()
            self._next = now + self.flush_period_s

    def push(self) -> None:
        """Hand the buffered rows to the OS (no fsync): they survive a kill of this process,
        not a power cut (the periodic flush's fsync covers that)."""
        if not self._fh.closed:
            self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()


def _starts_with_header(path, columns: tuple[str, ...]) -> bool:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            return tuple(next(csv.reader(fh), ())) == columns
    except (OSError, UnicodeDecodeError, csv.Error):
        return False


def _ends_with_newline(path) -> bool:
    with open(path, "rb") as fh:
        fh.seek(0, os.SEEK_END)
        if fh.tell() == 0:
            return True
        fh.seek(-1, os.SEEK_END)
        return fh.read(1) == b"\n"


class CsvRowStream:
    """Rows written one at a time, as :func:`write_csv` formats them, to a temporary file
    renamed onto ``path`` by :meth:`close` (atomic, like write_csv, but without holding
    the rows); :meth:`abort` removes the temporary file."""

    def __init__(self, path: str | os.PathLike, columns: Sequence[str]):
        self._file = AtomicFile(path)
        self.path, self.tmp = self._file.path, self._file.tmp
        self._w = csv.writer(self._file.fh, lineterminator="\n")
        self.columns = tuple(columns)
        self._w.writerow(self.columns)

    def write(self, row: dict) -> None:
        self._w.writerow([_fmt(row.get(c)) for c in self.columns])

    def close(self) -> None:
        self._file.commit()

    def abort(self) -> None:
        self._file.abort()
