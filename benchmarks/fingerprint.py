"""Fingerprints of the deterministic runs, for refactors that must not change behaviour.

    python -m benchmarks.fingerprint [--out FILE]

Runs, through the command line as a user would: ``sim`` sampled and continuous (120 s),
``sim --velocity-source observer`` (120 s), lockstep ``sitl`` (60 s) with and without the
observer, ``replay --check`` of the first SITL run's tlog, and a 20-run campaign of
every controller (vectorised where it can be). Prints one sha256 per output (CSV rows,
the summary without its wall-clock keys, the campaign's per-run table); two trees that
print the same lines behave the same. About 20 s.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Summary keys that measure the machine, not the run (and replay's message counts: a
#: SITL tlog holds one heartbeat a wall-clock second, so one more or less from run to run).
WALL_KEYS = ("wall", "elapsed", "steps_per_s", "speed", "rate", "version", "path", "file",
             "started", "host", "pid", "dir", "log", "per_s", "span",
             "messages", "skipped")


CAMPAIGN = """
[campaign]
base = "{base}"
seed = 3
controllers = ["adaptive", "oracle", "fixed", "pid", "los"]
duration_s = 60.0
[grid]
current_speed_m_s = [0.3, 1.2]
current_direction_deg = [0.0, 135.0]
estimate_error_pct = [30.0]
"""


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in sorted(obj.items())
                if not any(w in k.lower() for w in WALL_KEYS)}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    return obj


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def _csv_sha(path: Path) -> str:
    with path.open(newline="") as f:
        rows = [r for r in csv.reader(f)]
    return _sha(json.dumps(rows).encode())


def _json_sha(path: Path) -> str:
    return _sha(json.dumps(_clean(json.loads(path.read_text())), sort_keys=True).encode())


def _table_sha(cdir: Path) -> str:
    """The campaign's per-run table (Parquet, or CSV without pyarrow), read by the
    campaign's own reader, wall-clock columns dropped, rows in run order."""
    from bridge.analysis.campaign import read_table
    parquet = cdir / "runs.parquet"
    table = read_table(parquet if parquet.exists() else cdir / "runs.csv")
    rows = sorted(json.dumps(_clean(r), sort_keys=True, default=str) for r in table)
    if not rows:
        raise SystemExit(f"campaign wrote no runs in {cdir}")
    return _sha("\n".join(rows).encode())


def _vg(*args: str, cwd: Path) -> None:
    cmd = [sys.executable, "-m", "bridge.cli", *args]
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({r.returncode}):\n{r.stderr[-2000:]}")


def fingerprints(work: Path) -> dict[str, str]:
    # the configs copied into the work folder and named relative to it: a summary records
    # its config's path, and the fingerprint must not depend on where the checkout is
    shutil.copytree(ROOT / "configs", work / "configs")
    paper = "configs/paper.toml"
    out: dict[str, str] = {}
    runs = {
        "sim-sampled": ["sim", paper, "--duration", "120"],
        "sim-continuous": ["sim", paper, "--duration", "120", "--mode", "continuous"],
        "sim-observer": ["sim", paper, "--duration", "120", "--velocity-source", "observer"],
        "sitl": ["sitl", paper, "--duration", "60", "--log", "sitl.tlog"],
        "sitl-observer": ["sitl", paper, "--duration", "60", "--velocity-source", "observer",
                          "--log", "sitl-observer.tlog"],
    }
    for name, args in runs.items():
        csv_p, js = work / f"{name}.csv", work / f"{name}.json"
        _vg(*args, "--out", csv_p.name, "--summary", js.name, cwd=work)
        out[f"{name} csv"] = _csv_sha(csv_p)
        out[f"{name} summary"] = _json_sha(js)
    rcsv, rjs = work / "replay.csv", work / "replay.json"
    _vg("replay", "sitl.tlog", paper, "--check",
        "--out", rcsv.name, "--summary", rjs.name, cwd=work)
    out["replay csv"] = _csv_sha(rcsv)
    out["replay summary"] = _json_sha(rjs)
    cdir = work / "campaign"
    spec = work / "campaign.toml"
    spec.write_text(CAMPAIGN.format(base="configs/paper.toml"))
    _vg("campaign", spec.name, "--workers", "1", "--no-report", "--quiet", "--out-dir", cdir.name,
        cwd=work)
    out["campaign runs"] = _table_sha(cdir)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="also write the fingerprints to this JSON file")
    ap.add_argument("--keep", metavar="DIR",
                    help="run in DIR (created; must not exist) and keep the outputs there")
    a = ap.parse_args(argv)
    if a.keep:
        Path(a.keep).mkdir(parents=True)
        fp = fingerprints(Path(a.keep))
    else:
        with tempfile.TemporaryDirectory(prefix="vg-fp-") as d:
            fp = fingerprints(Path(d))
    for k, v in fp.items():
        print(f"{k:32s} {v}")
    if a.out:
        Path(a.out).write_text(json.dumps(fp, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
