"""Running (or resuming) a campaign: chunks over local processes or a Dask cluster.

:func:`run_campaign` writes each finished chunk atomically to ``DIR/chunks/`` (a chunk
already there is skipped), records a failing chunk instead of stopping, and combines the
chunks into ``DIR/runs.parquet`` (``runs.csv`` without pyarrow) once all are done.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sim.output import atomic_write

from .chunk import run_chunk
from .spec import Spec, SpecError, rerun_command
from .table import write_table


def chunk_tasks(spec: Spec) -> list[dict]:
    runs = spec.runs
    out = []
    for i in range(0, len(runs), spec.chunk_size):
        out.append({
            "index": i // spec.chunk_size, "base_text": spec.base_text,
            "base_path": spec.base_path, "duration_s": spec.duration_s,
            "diverged_pos_err_m": spec.diverged_pos_err_m,
            "runs": [{"run_id": r.run_id, "controller": r.controller,
                      "overrides": list(r.overrides)} for r in runs[i:i + spec.chunk_size]],
        })
    return out


class Progress:
    """tqdm when installed (runs, rate, time left on stderr), else plain lines.

    It moves per run, and within a batch per slice of simulated time (:meth:`partial`,
    what :func:`run_chunk` reports as it goes), not per chunk; a finished chunk
    (:meth:`update`) counts what its partial reports had not."""

    def __init__(self, total: int, done: int, enabled: bool = True):
        import threading

        self.total, self.done, self.t0, self.start = total, done, time.monotonic(), done
        self.bar = None
        self.enabled = enabled
        self._last = 0.0
        self._lock = threading.Lock()
        self._partial: dict[int, float] = {}  # chunk index -> runs reported so far
        self._shown = float(done)
        self._finished: set[int] = set()  # chunks counted whole: late partials are dropped
        if not enabled:
            return
        try:
            from tqdm import tqdm
        except ImportError:
            return
        self.bar = tqdm(total=total, initial=done, unit="run", file=sys.stderr,
                        desc="campaign", dynamic_ncols=True, smoothing=0.1)

    def partial(self, chunk: int, runs: float) -> None:
        """``runs`` more (fractions of) runs of chunk ``chunk`` done."""
        with self._lock:
            if chunk in self._finished:
                return
            self._partial[chunk] = self._partial.get(chunk, 0.0) + runs
            self._show(self._shown + runs)

    def update(self, n: int, chunk: int | None = None) -> None:
        """Chunk ``chunk`` finished with ``n`` runs (what its partials said is not counted
        twice)."""
        with self._lock:
            self.done += n
            said = self._partial.pop(chunk, 0.0) if chunk is not None else 0.0
            self._finished.add(chunk)
            self._show(self._shown + n - said)

    def _show(self, shown: float) -> None:
        before, self._shown = self._shown, shown
        if not self.enabled:
            return
        if self.bar is not None:
            step = int(shown) - int(before)  # whole runs: the bar counts runs
            if step > 0:
                self.bar.update(step)
            return
        now = time.monotonic()
        if now - self._last < 2.0 and int(shown) < self.total:
            return
        self._last = now
        rate = (shown - self.start) / max(now - self.t0, 1e-9)
        left = (self.total - shown) / rate if rate > 0 else math.inf
        print(f"campaign: {int(shown)}/{self.total} runs, {rate:.1f} runs/s, "
              f"{left:.0f} s left", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@dataclass
class Outcome:
    out_dir: Path
    table: Path | None
    records: list[dict]
    chunks_total: int
    chunks_done: int
    chunks_skipped: int
    wall_s: float
    errors: list[str]


def _manifest(spec: Spec) -> dict:
    return {"spec": spec.path, "base": spec.base_path, "digest": spec.digest,
            "runs": len(spec.runs), "chunk_size": spec.chunk_size,
            "controllers": list(spec.controllers), "seed": spec.seed}


def run_campaign(spec: Spec, out_dir: str | os.PathLike, *, workers: int | None = None,
                 scheduler: str | None = None, client=None, progress: bool = True,
                 executor_factory: Callable | None = None) -> Outcome:
    """Run (or resume) a campaign into ``out_dir``; see the module docstring.

    Parameters
    ----------
    spec:
        From :func:`~bridge.analysis.campaign.plan.load_spec`.
    out_dir:
        The campaign's directory (``campaign.json``, ``chunks/``, the table).
    scheduler, client:
        A Dask scheduler address (``tcp://host:8786``) or ``"local"`` for a LocalCluster;
        a dask.distributed Client to use as is. Otherwise ``workers`` local processes
        (default: the CPU count), or ``executor_factory()``'s executor.

    Returns
    -------
    An :class:`Outcome` (records, table path or None while chunks are missing, errors).
    """
    out = Path(out_dir)
    chunks_dir = out / "chunks"
    chunks_dir.mkdir(parents=True, exist_ok=True)
    man_path = out / "campaign.json"
    manifest = _manifest(spec)
    if man_path.exists():
        try:
            old = json.loads(man_path.read_text(encoding="utf-8"))
        except ValueError:
            old = {}
        if old.get("digest") != spec.digest:
            raise SpecError(f"{out}: holds another campaign (spec digest {old.get('digest')}, "
                            f"this one {spec.digest}); use another --out")
    else:
        atomic_write(man_path, json.dumps(manifest, indent=2) + "\n")
    tasks = chunk_tasks(spec)
    todo = [t for t in tasks if not (chunks_dir / f"chunk-{t['index']:06d}.json").exists()]
    skipped = len(tasks) - len(todo)
    done_runs = sum(len(t["runs"]) for t in tasks) - sum(len(t["runs"]) for t in todo)
    bar = Progress(len(spec.runs), done_runs, progress)
    errors: list[str] = []
    t0 = time.perf_counter()

    def store(task, records):
        path = chunks_dir / f"chunk-{task['index']:06d}.json"
        atomic_write(path, json.dumps({"digest": spec.digest, "records": records}) + "\n")
        bar.update(len(records), task["index"])

    try:
        if todo:
            if client is not None or scheduler:  # Dask: the bar moves per chunk
                _run_dask(todo, store, errors, client, scheduler, workers)
            else:
                _run_local(todo, store, errors, workers, executor_factory,
                           bar.partial if progress else None)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    records = _collect(spec, chunks_dir, len(tasks))
    table = None
    written = sum(1 for t in tasks if (chunks_dir / f"chunk-{t['index']:06d}.json").exists())
    if written == len(tasks):
        table = write_table(records, out)
    return Outcome(out, table, records, len(tasks), written - skipped, skipped, wall, errors)


def _reporting_chunk(task: dict, queue) -> list[dict]:
    """run_chunk in a worker, its progress put on ``queue`` as (chunk index, runs)."""
    return run_chunk(task, progress=lambda runs: queue.put((task["index"], runs)))


def _drain(queue, partial) -> None:
    """Hand the workers' progress to ``partial`` until a None arrives."""
    while (item := queue.get()) is not None:
        partial(*item)


def _run_local(todo, store, errors, workers, executor_factory, partial=None) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    n = workers or os.cpu_count() or 1
    if n == 1 and executor_factory is None:
        for task in todo:
            store(task, run_chunk(task, None if partial is None else
                                  lambda runs, i=task["index"]: partial(i, runs)))
        return
    factory = executor_factory or (lambda: ProcessPoolExecutor(max_workers=n))
    ex = factory()
    manager = drainer = queue = None
    if partial is not None and executor_factory is None:  # progress within chunks
        import multiprocessing
        import threading

        manager = multiprocessing.Manager()
        queue = manager.Queue()
        drainer = threading.Thread(target=_drain, args=(queue, partial), daemon=True)
        drainer.start()
    try:
        futs = ({ex.submit(_reporting_chunk, t, queue): t for t in todo} if queue is not None
                else {ex.submit(run_chunk, t): t for t in todo})
        for f in as_completed(futs):
            task = futs[f]
            try:
                store(task, f.result())
            except BrokenProcessPool as exc:
                errors.append(f"chunk {task['index']}: worker lost ({exc})")
            except Exception as exc:  # noqa: BLE001  record, keep the others going
                errors.append(f"chunk {task['index']}: {type(exc).__name__}: {exc}")
    except KeyboardInterrupt:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        if queue is not None:
            queue.put(None)
            drainer.join(timeout=5.0)
            manager.shutdown()
    ex.shutdown(wait=True)


def _run_dask(todo, store, errors, client, scheduler, workers) -> None:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SpecError("--scheduler needs dask.distributed (pip install "
                        "'vesselguide[campaign]')") from None
    own = []
    if client is None:
        if scheduler == "local":
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                   threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            own.append(cluster)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout=30)
            except (OSError, TimeoutError, ValueError) as exc:
                raise SpecError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        own.insert(0, client)
    try:
        futs = client.map(run_chunk, todo, key=[f"vesselguide-chunk-{t['index']}-"
                                                f"{hashlib.sha1(json.dumps(t['runs']).encode()).hexdigest()[:12]}"
                                                for t in todo], pure=False)
        by_key = {f.key: t for f, t in zip(futs, todo, strict=True)}
        for f in as_completed(futs):
            task = by_key[f.key]
            try:
                store(task, f.result())
            except Exception as exc:  # noqa: BLE001
                errors.append(f"chunk {task['index']}: {type(exc).__name__}: {exc}")
    finally:
        for o in own:
            o.close()


def _collect(spec: Spec, chunks_dir: Path, n_chunks: int) -> list[dict]:
    """Every run's row: its plan (draws, seed, command) and, where done, its record."""
    done: dict[int, dict] = {}
    for i in range(n_chunks):
        path = chunks_dir / f"chunk-{i:06d}.json"
        if path.exists():
            for rec in json.loads(path.read_text(encoding="utf-8"))["records"]:
                done[rec["run_id"]] = rec
    rows = []
    for r in spec.runs:
        row = {"run_id": r.run_id, "case": r.case, "controller": r.controller, "seed": r.seed}
        for k, v in r.draws.items():
            row[f"draw.{k}"] = json.dumps(v) if isinstance(v, list) else float(v)
        rec = done.get(r.run_id)
        if rec is None:
            row["status"] = "pending"
        else:
            row.update(rec)
        cn, ce = row.get("current_north_m_s"), row.get("current_east_m_s")
        if cn is not None:
            row["current_speed_m_s"] = math.hypot(cn, ce)
            row["current_direction_deg"] = math.degrees(math.atan2(ce, cn)) % 360.0
        t = row.get("t_converge_s")
        row["converged"] = (row.get("status") == "ok" and not row.get("diverged")
                            and t is not None)
        row["command"] = rerun_command(spec, r)
        rows.append(row)
    return rows
