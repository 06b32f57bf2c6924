"""vesselguide campaign: spec errors, identical results locally / in processes / on Dask,
re-run commands that reproduce a run, resume after a lost chunk, failed runs recorded,
the CSV fallback without pyarrow."""

import json
import shlex
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import pytest
from conftest import ROOT

from bridge.analysis import campaign as cp
from bridge.cli.main import main

PAPER = ROOT / "configs" / "paper.toml"

SPEC = f"""
[campaign]
base = "{PAPER}"
seed = 11
controllers = ["adaptive", "oracle", "pid"]
duration_s = 6.0
chunk_size = 4

[grid]
current_speed_m_s = [0.0, 1.5]
current_direction_deg = {{start = 0.0, stop = 360.0, num = 2, endpoint = false}}
estimate_error_pct = [30.0]

[random]
"initial.x_m" = {{uniform = [25.0, 35.0]}}
"damping_scale.Y_|v|v" = {{normal = [1.0, 0.1]}}
"""


def _spec(tmp_path, text=SPEC, name="spec.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _metrics(records):
    skip = {"command"}
    return [{k: v for k, v in r.items() if k not in skip} for r in records]


@pytest.fixture(scope="module")
def inline(tmp_path_factory):
    """The small campaign run in this process (workers=1): the reference."""
    tmp = tmp_path_factory.mktemp("inline")
    spec = cp.load_spec(_spec(tmp))
    res = cp.run_campaign(spec, tmp / "out", workers=1, progress=False)
    return spec, res


@pytest.mark.slow
def test_the_plan_records_every_draw_and_seed(inline):
    spec, res = inline
    assert len(res.records) == 12 and res.table is not None and res.table.exists()
    assert all(r["status"] == "ok" for r in res.records)
    # paired: the three controllers of a case share its draws and seed
    for case in range(4):
        rows = [r for r in res.records if r["case"] == case]
        assert {r["controller"] for r in rows} == {"adaptive", "oracle", "pid"}
        assert len({(r["seed"], r["draw.initial.x_m"], r["draw.damping_scale.Y_|v|v"])
                    for r in rows}) == 1
    assert len({r["seed"] for r in res.records}) == 4
    speeds = sorted({round(r["current_speed_m_s"], 12) for r in res.records})
    assert speeds == [0.0, 1.5]
    engines = {(r["controller"], r["engine"]) for r in res.records}
    assert engines == {("adaptive", "batch"), ("oracle", "batch"), ("pid", "scalar")}
    oracle = [r for r in res.records if r["controller"] == "oracle"]
    assert all(r["vc_err_m_s"] == 0.0 for r in oracle)  # given the truth, not adapting


@pytest.mark.parametrize("pick", ["adaptive", "pid"])
def test_the_printed_command_reproduces_a_run(inline, tmp_path, pick, capsys):
    _, res = inline
    rec = next(r for r in res.records if r["controller"] == pick and r["case"] == 3)
    argv = shlex.split(rec["command"])
    assert argv[:2] == ["vesselguide", "sim"]
    out = tmp_path / "s.json"
    assert main(argv[1:] + ["--out", str(tmp_path / "r.csv"), "--summary", str(out)]) == 0
    s = cp.flat_summary(json.loads(out.read_text()))
    for k, v in s.items():
        if k == "duration_s":
            continue
        if v is None:
            assert rec[k] is None, k
        else:
            assert rec[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k


def test_process_pool_gives_identical_records(inline, tmp_path):
    spec, res = inline
    spec2 = cp.load_spec(_spec(tmp_path))
    res2 = cp.run_campaign(spec2, tmp_path / "out", workers=2, progress=False)
    assert _metrics(res2.records) == _metrics(res.records)


@pytest.mark.slow
def test_a_dask_local_cluster_gives_identical_records(inline, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    spec, res = inline
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        res2 = cp.run_campaign(cp.load_spec(_spec(tmp_path)), tmp_path / "out",
                               client=client, progress=False)
    assert res2.table is not None
    assert _metrics(res2.records) == _metrics(res.records)


class _LosesChunk(ThreadPoolExecutor):
    """A pool whose worker dies on one chunk (as a killed process would)."""

    def __init__(self, lose):
        super().__init__(max_workers=2)
        self.lose, self.submitted = lose, []

    def submit(self, fn, task):
        self.submitted.append(task["index"])
        if task["index"] == self.lose:
            f = Future()
            f.set_exception(BrokenProcessPool("a worker died"))
            return f
        return super().submit(fn, task)


@pytest.mark.slow
def test_a_lost_chunk_is_reported_and_the_rerun_resumes_from_the_written_ones(inline,
                                                                              tmp_path):
    spec, res = inline
    first = _LosesChunk(lose=1)
    out = tmp_path / "out"
    r1 = cp.run_campaign(cp.load_spec(_spec(tmp_path)), out, progress=False,
                         executor_factory=lambda: first)
    assert r1.table is None and len(r1.errors) == 1 and "worker lost" in r1.errors[0]
    assert sorted(p.name for p in (out / "chunks").iterdir()) == \
        ["chunk-000000.json", "chunk-000002.json"]
    assert [r["status"] for r in r1.records[4:8]] == ["pending"] * 4
    second = _LosesChunk(lose=-1)
    r2 = cp.run_campaign(cp.load_spec(_spec(tmp_path)), out, progress=False,
                         executor_factory=lambda: second)
    assert second.submitted == [1] and r2.chunks_skipped == 2
    assert _metrics(r2.records) == _metrics(res.records)


@pytest.mark.slow
def test_another_spec_into_the_same_directory_is_refused(inline, tmp_path):
    out = tmp_path / "out"
    cp.run_campaign(cp.load_spec(_spec(tmp_path)), out, workers=1, progress=False)
    other = cp.load_spec(_spec(tmp_path, SPEC.replace("seed = 11", "seed = 12"), "o.toml"))
    with pytest.raises(cp.SpecError, match="another campaign"):
        cp.run_campaign(other, out, workers=1, progress=False)


def test_a_failing_run_is_recorded_and_the_others_run(tmp_path):
    text = f"""
[campaign]
base = "{PAPER}"
duration_s = 3.0
[grid]
"controller.lambda" = [0.05, -1.0, 0.1]
"""
    res = cp.run_campaign(cp.load_spec(_spec(tmp_path, text)), tmp_path / "out", workers=1,
                          progress=False)
    status = [r["status"] for r in res.records]
    assert status == ["ok", "failed", "ok"]
    assert "controller.lambda" in res.records[1]["error"]
    assert res.records[2]["final_pos_err_m"] is not None


def test_without_pyarrow_the_table_is_csv_with_the_same_numbers(inline, tmp_path,
                                                                monkeypatch):
    _, res = inline
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # `import pyarrow` raises ImportError
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    path = cp.write_table(res.records, tmp_path)
    assert path.name == "runs.csv"
    back = cp.read_table(path)
    assert len(back) == len(res.records)
    for a, b in zip(back, res.records, strict=True):
        for k, v in b.items():
            if isinstance(v, float):
                assert a[k] == v, k
            elif v is None:
                assert a[k] is None, k


def test_the_parquet_table_reads_back(inline):
    _, res = inline
    back = cp.read_table(res.table)
    assert [r["run_id"] for r in back] == list(range(12))
    assert back[5]["rms_pos_err_last_100s_m"] == res.records[5]["rms_pos_err_last_100s_m"]


@pytest.mark.parametrize("old, new, key", [
    ("seed = 11", "seed = -1", "campaign.seed"),
    ("seed = 11", "seed = 11\ncolour = 1", "campaign.colour"),
    ('controllers = ["adaptive", "oracle", "pid"]', 'controllers = ["adaptive", "lqr"]',
     "campaign.controllers"),
    ("current_speed_m_s = [0.0, 1.5]", "current_speed_m_s = []", "grid.current_speed_m_s"),
    ("current_speed_m_s = [0.0, 1.5]", '"plant.position_std_m" = [0.1]',
     "grid.plant.position_std_m"),
    ("current_speed_m_s = [0.0, 1.5]", '"initial.z_m" = [0.1]', "grid.initial.z_m"),
    ('"initial.x_m" = {uniform', '"initial.x_m" = {triangular', "random.initial.x_m"),
    ('"damping_scale.Y_|v|v"', '"damping_scale.Y_|v|w"', "random.damping_scale.Y_|v|w"),
])
def test_a_bad_spec_is_one_line_naming_the_key_and_exit_2(tmp_path, capsys, old, new, key):
    assert old in SPEC
    p = _spec(tmp_path, SPEC.replace(old, new))
    assert main(["campaign", str(p), "--out-dir", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err, err


def test_a_base_value_out_of_range_is_a_spec_error(tmp_path, capsys):
    p = _spec(tmp_path, SPEC.replace('current_speed_m_s = [0.0, 1.5]',
                                     'current_speed_m_s = [0.0, 1.5]\n"controller.beta" = [-1.0]'))
    assert main(["campaign", str(p), "--out-dir", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller.beta" in err


def test_the_benchmark_runs_at_a_tiny_size(tmp_path, capsys):
    from benchmarks.campaign import main as bench

    out = tmp_path / "b.json"
    assert bench(["--runs", "4", "--workers", "1", "--chunk-size", "2", "--duration", "2",
                  "--scalar-runs", "1", "--json", str(out)]) == 0
    fig = json.loads(out.read_text())
    assert fig["ok_runs"] == 4 and fig["engines"] == ["batch"] and fig["runs_per_s"] > 0
    assert "speed-up" in capsys.readouterr().out


def test_the_benchmark_skips_the_scalar_comparison_at_zero_and_refuses_bad_counts(tmp_path,
                                                                                  capsys):
    from benchmarks.campaign import main as bench

    out = tmp_path / "b.json"
    assert bench(["--runs", "2", "--workers", "1", "--chunk-size", "2", "--duration", "1",
                  "--scalar-runs", "0", "--json", str(out)]) == 0
    fig = json.loads(out.read_text())
    assert fig["ok_runs"] == 2 and "speedup_vs_scalar" not in fig
    assert "comparison skipped" in capsys.readouterr().out
    for bad, said in ((["--scalar-runs", "-1"], "must be at least 0"),
                      (["--runs", "0"], "must be at least 1"),
                      (["--chunk-size", "x"], "not a whole number")):
        with pytest.raises(SystemExit) as e:
            bench(bad)
        assert e.value.code == 2 and said in capsys.readouterr().err


@pytest.mark.slow
def test_ctrl_c_keeps_the_written_chunks_and_the_same_command_resumes(tmp_path):
    import os
    import signal
    import subprocess
    import time

    text = SPEC.replace("chunk_size = 4", "chunk_size = 1").replace("duration_s = 6.0",
                                                                    "duration_s = 20.0")
    spec = _spec(tmp_path, text)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "bridge.cli", "campaign", str(spec), "--out-dir", str(out),
           "--workers", "1", "--quiet", "--no-report"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    first = out / "chunks" / "chunk-000000.json"
    deadline = time.monotonic() + 120
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.exists()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0:  # finished before the signal landed: nothing to resume
        pytest.skip("the campaign ended before SIGINT")
    assert proc.returncode == 130 and "resume" in err
    written = {p.name for p in (out / "chunks").glob("chunk-*.json")}
    assert "chunk-000000.json" in written and len(written) < 12
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"({len(written)} already done" in done.stdout
    assert len(cp.read_table(out / "runs.parquet")) == 12


@pytest.mark.slow
def test_the_report_has_the_success_table_and_figures(inline, tmp_path, monkeypatch):
    from bridge.analysis.campaign_report import summary_table, write_report

    spec, res = inline
    table = {s["controller"]: s for s in summary_table(res.records)}
    assert set(table) == {"adaptive", "oracle", "pid"}
    for c, s in table.items():
        mine = [r for r in res.records if r["controller"] == c]
        assert s["runs"] == len(mine) == 4
        assert s["success"] == sum(r["t_converge_s"] is not None for r in mine)
    paths = write_report(res.records, tmp_path, spec, worst=2)
    text = paths["report"].read_text()
    assert "| adaptive | 4 | 0 | 0 |" in text and "vesselguide sim" in text
    worst = text.partition("## Worst runs of each controller")[2].partition("##")[0]
    for c in ("adaptive", "oracle", "pid"):  # each controller's own worst, not one's
        assert worst.count(f"- {c}: run ") == 2
    for name in ("map_rms.png", "hist.png", "worst.png"):
        assert paths[name].stat().st_size > 1000
    # a map of convergence times only when some run converged (none does in 6 s)
    assert ("map_converge.png" in paths) == any(r["converged"] for r in res.records)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    (tmp_path / "bare").mkdir()
    bare = write_report(res.records, tmp_path / "bare", spec)
    assert list(bare) == ["report"] and "need matplotlib" in bare["report"].read_text()


def test_the_controllers_and_their_engine_come_from_the_registry(tmp_path, capsys):
    """Every registry name is a campaign controller; those with a vectorised form run on
    the batch engine; the spec's error and ``campaign --help`` list the registry's names;
    a variant's overrides follow its AdaptiveVariant (fixed: held, configured estimates)."""
    from controller.registry import names, vectorised_names

    assert tuple(cp.CONTROLLERS) == names()
    assert tuple(n for n, e in cp.CONTROLLERS.items() if e == "batch") == vectorised_names()
    p = _spec(tmp_path, SPEC.replace('controllers = ["adaptive", "oracle", "pid"]',
                                     'controllers = ["adaptive", "lqr"]'))
    assert main(["campaign", str(p), "--out-dir", str(tmp_path / "o"), "--quiet"]) == 2
    assert f"(one of {', '.join(names())})" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["campaign", "--help"])
    helptext = " ".join(capsys.readouterr().out.split())
    assert f"controllers {', '.join(names())}" in helptext
    base = {"current": {"north_m_s": 0.5, "east_m_s": 0.0},
            "vessel": {"damping": [{"name": "X_|u|u", "coefficient": -0.5},
                                   {"name": "N_|r|r", "coefficient": -2.0, "known": True}]}}
    vals = {"estimate_error_pct": 50.0}
    fixed = cp.case_overrides(vals, base, "fixed")
    oracle = cp.case_overrides(vals, base, "oracle")
    adaptive = cp.case_overrides(vals, base, "adaptive")
    held = ["controller.Sigma1=[0.0, 0.0]", 'controller.Gamma."X_|u|u"=0.0']
    assert fixed == adaptive + held
    assert "initial.estimates.vc_hat_north_m_s=0.25" in fixed
    assert "initial.estimates.vc_hat_north_m_s=0.5" in oracle and oracle[-2:] == held
    assert cp.case_overrides(vals, base, "pid") == adaptive
    tiny = SPEC.replace('controllers = ["adaptive", "oracle", "pid"]',
                        'controllers = ["fixed"]').replace("[0.0, 1.5]", "[1.5]")
    spec = cp.load_spec(_spec(tmp_path, tiny, "tiny.toml"))
    res = cp.run_campaign(spec, tmp_path / "tiny", workers=1, progress=False)
    assert [r["engine"] for r in res.records] == ["batch"] * 2
    for r in res.records:  # held at 70 % of the truth (estimate_error_pct = 30)
        assert r["vc_hat_n_m_s"] == pytest.approx(0.7 * r["current_north_m_s"], rel=1e-12)


def test_a_small_spec_ships_and_duration_and_set_apply_to_every_run(tmp_path):
    from bridge.analysis.campaign.cli import _apply_overrides
    spec = cp.load_spec(ROOT / "configs" / "campaign-small.toml")
    assert len(spec.runs) == 12 and spec.duration_s == 120.0
    digest = spec.digest
    _apply_overrides(spec, 30.0, ["controller.beta=0.02"])
    cp.load_spec_digest(spec)
    assert spec.duration_s == 30.0 and spec.digest != digest
    assert all(r.overrides[0] == "controller.beta=0.02" for r in spec.runs)
    assert all("--duration 30.0 " in cp.rerun_command(spec, r) for r in spec.runs)
    with pytest.raises(cp.SpecError, match=r"--set controller\.beta"):
        _apply_overrides(spec, None, ["controller.beta=oops"])
    with pytest.raises(cp.SpecError, match="--duration"):
        _apply_overrides(spec, -1.0, [])


def test_progress_moves_within_a_chunk_and_counts_each_run_once():
    spec = cp.load_spec(ROOT / "configs" / "campaign-small.toml")
    spec.duration_s = 2.0
    task = cp.chunk_tasks(spec)[0]  # 4 runs: a batch of the adaptive law and its oracle
    told = []
    records = cp.run_chunk(task, progress=told.append)
    assert len(told) > len(task["runs"]) and sum(told) == pytest.approx(len(task["runs"]))
    assert records == cp.run_chunk(task)  # reporting changes nothing
    bar = cp.Progress(10, 0, enabled=False)
    bar.partial(0, 1.5)
    bar.update(4, 0)
    bar.partial(0, 0.5)  # late: the chunk was counted whole
    assert bar._shown == 4.0 and bar.done == 4
