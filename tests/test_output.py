"""The terminal summary says what the figures mean, without contradicting itself."""

from sim.metrics import summarize
from sim.output import human_summary


def _summary(paper, rows, **extra):
    s = summarize(rows, paper.model.unknown_names, current_ned=paper.current_ned,
                  phi_u_true=paper.phi_u_true)
    s.update(extra)
    return s


def test_the_V4_line_says_increase_only_when_there_was_one(paper, sampled_run):
    rows = sampled_run.rows
    s = _summary(paper, rows, mode="sampled")
    assert s["V4_max_increase"] > 0  # the zero-order hold of the sampled loop
    line = next(x for x in human_summary(s).splitlines() if x.startswith("V4"))
    assert f"largest increase between samples {s['V4_max_increase']:+.3g}" in line
    assert "zero-order hold" in line and "decreas" not in line
    s["V4_max_increase"] = -2.5e-7
    line = next(x for x in human_summary(s).splitlines() if x.startswith("V4"))
    assert "never increased" in line and "+" not in line


def test_the_rms_window_is_the_run_when_it_is_shorter_than_100_s(paper, sampled_run):
    rows = sampled_run.rows
    full = _summary(paper, rows)
    assert full["rms_window_s"] == 100.0
    assert "RMS error last 100 s" in human_summary(full)
    short = _summary(paper, rows[:31])  # t = 0 … 30 s
    assert short["rms_window_s"] == 30.0
    text = human_summary(short)
    assert "last 100" not in text and "whole run (30 s)" in text
    pos = [r["pos_err"] for r in rows[:31]]
    assert short["rms_pos_err_last_100s_m"] == (sum(e * e for e in pos) / 31) ** 0.5


# ---- the one atomic writer and the one numeric CSV reader ---------------------------------

def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


def test_atomic_write_takes_text_bytes_or_a_writer_and_leaves_no_temporary_file(tmp_path):
    from sim.output import atomic_write

    atomic_write(tmp_path / "a" / "t.txt", "text\n")   # the folder is created
    atomic_write(tmp_path / "b.bin", b"\x00\x01")
    atomic_write(tmp_path / "c.txt", lambda fh: fh.write("from a writer"))
    assert (tmp_path / "a" / "t.txt").read_text() == "text\n"
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "c.txt").read_text() == "from a writer"
    assert _leftovers(tmp_path) == [] and _leftovers(tmp_path / "a") == []


def test_a_failed_atomic_write_keeps_the_old_file_and_removes_the_temporary_one(tmp_path):
    import pytest

    from sim.output import AtomicFile, atomic_write

    path = tmp_path / "keep.txt"
    atomic_write(path, "old")

    def fail(fh):
        fh.write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(path, fail)
    f = AtomicFile(path)
    f.fh.write("new")
    assert _leftovers(tmp_path) == [f.tmp.name]  # beside it, hidden, until commit or abort
    f.abort()
    assert path.read_text() == "old" and _leftovers(tmp_path) == []


def test_the_row_stream_is_the_atomic_file_written_row_by_row(tmp_path):
    from sim.output import CsvRowStream, read_csv

    s = CsvRowStream(tmp_path / "r.csv", ("t", "x"))
    s.write({"t": 0.1, "x": None})
    assert not (tmp_path / "r.csv").exists()
    s.close()
    assert read_csv(tmp_path / "r.csv") == (["t", "x"], [{"t": 0.1, "x": None}])
    s = CsvRowStream(tmp_path / "r.csv", ("t",))
    s.write({"t": 2.0})
    s.abort()
    assert read_csv(tmp_path / "r.csv").rows == [{"t": 0.1, "x": None}]
    assert _leftovers(tmp_path) == []


def test_read_csv_reads_empty_cells_and_cut_rows_as_asked(tmp_path):
    import pytest

    from sim.output import read_csv

    f = tmp_path / "s.csv"
    f.write_text("t_ms,a,b\n0,1.5,\n10,2.5,3\n20,7\n")  # the last row cut short
    with pytest.raises(ValueError):
        read_csv(f)
    t = read_csv(f, skip_partial=True)
    assert t.columns == ["t_ms", "a", "b"]
    assert t.rows == [{"t_ms": 0.0, "a": 1.5, "b": None}, {"t_ms": 10.0, "a": 2.5, "b": 3.0}]
    assert read_csv(f, omit_empty=True, skip_partial=True).rows == [
        {"t_ms": 0.0, "a": 1.5}, {"t_ms": 10.0, "a": 2.5, "b": 3.0}]
    f.write_text("t_ms,a\n0,x\n")
    with pytest.raises(ValueError):
        read_csv(f)


def test_numpy_floats_are_written_as_numbers(tmp_path):
    """A numpy float64 is a float whose repr is np.float64(…) under numpy 2 (the LOS
    baseline's wrench made the plant state numpy): the CSV holds the number."""
    import numpy as np

    from sim.output import read_csv, write_csv
    path = tmp_path / "r.csv"
    write_csv(path, ("a", "b"), [{"a": np.float64(0.1), "b": 0.25}])
    assert "np." not in path.read_text()
    assert read_csv(path)[1][0]["a"] == 0.1
