"""Scale-out on Dask (issue 15) against a real `distributed.LocalCluster` of worker processes on loopback:
archive analysis and studies equal their local runs, a killed worker does not change the result, restarts skip
finished work; plus the executor choice and its one-line errors."""

from __future__ import annotations

import hashlib
import os
import signal
import sys
from concurrent.futures import Executor, Future
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from labrig.archive import prepare, run_archive
from labrig.cli.main import run
from labrig.errors import ConfigError
from labrig.executor import ClusterError, open_executor, parse_scheduler
from labrig.reanalysis import reanalyze
from labrig.session.store import Session
from labrig.study import StudySpec, Vary, read_table, run_study, summary_path

distributed = pytest.importorskip("distributed",
                                  reason="the cluster extra is not installed: pip install -e '.[cluster]'")

SHORT = ["--start", "30k", "--stop", "40k", "--step", "5k", "--repeats", "1", "--settle", "0.1s", "--record", "0.4s"]


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def archive(tmp_path_factory) -> Path:
    """Three short sim sessions (3 videos each) under one folder."""
    root = tmp_path_factory.mktemp("archive") / "sessions"
    for seed in range(3):
        assert run(["run-sweep", "--robot", "60deg", "--sessions-dir", str(root), "--yes", "--seed", str(seed),
                    *SHORT]) == 0
    assert len(list(root.iterdir())) == 3
    return root


def _tree(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "analysis.json"}


class Counting(Executor):
    """An executor that counts what is submitted to the one it wraps."""

    def __init__(self, inner: Executor) -> None:
        self.inner, self.submitted = inner, 0

    def submit(self, fn, /, *args, **kwargs) -> Future:  # noqa: ANN001
        self.submitted += 1
        return self.inner.submit(fn, *args, **kwargs)


def _sessions(root: Path) -> list[Session]:
    return [Session.open(p) for p in sorted(root.iterdir())]


def _local(session: Session) -> Path:
    """The one-session, in-process re-analysis `local` (made once), the reference for every other run."""
    root = session.path / "analyses" / "local"
    if not root.is_dir():
        reanalyze(session, dict(session.manifest.tracking), name="local")
    return root


def test_archive_analysis_on_the_cluster_equals_the_local_result(archive, client):
    sessions = _sessions(archive)
    jobs = [prepare(s, dict(s.manifest.tracking), "cluster") for s in sessions]
    done = run_archive(jobs, client.get_executor())
    assert [d.measured for d in done] == [3, 3, 3]
    for session in sessions:
        local, cluster = _tree(_local(session)), _tree(session.path / "analyses" / "cluster")
        assert local == cluster and "speeds.csv" in local and len(local) == 7  # 3 tracks × (csv, json) + speeds


def test_restarted_archive_run_tracks_only_what_is_missing(archive, client):
    sessions = _sessions(archive)
    jobs = [prepare(s, dict(s.manifest.tracking), "restart") for s in sessions]
    run_archive(jobs, client.get_executor())
    before = [_tree(s.path / "analyses" / "restart") for s in sessions]
    victim = sessions[1].path / "analyses" / "restart"
    lost = sorted((victim / "tracks").glob("*.json"))[0]
    lost.unlink()
    (victim / "speeds.csv").unlink()
    counting = Counting(client.get_executor())
    jobs = [prepare(s, dict(s.manifest.tracking), "restart") for s in sessions]
    run_archive(jobs, counting)
    assert counting.submitted == 1
    assert [_tree(s.path / "analyses" / "restart") for s in sessions] == before


def test_archive_refuses_to_continue_an_analysis_made_with_other_options(archive):
    session = _sessions(archive)[0]
    run_archive([prepare(session, dict(session.manifest.tracking), "other")])
    with pytest.raises(Exception, match="other tracking options"):
        prepare(session, {**session.manifest.tracking, "method": "template"}, "other")


def _spec(**extra) -> StudySpec:
    return StudySpec(robot="60deg", vary=[Vary(name="kappa", values=[22.0, 25.58, 29.0]),
                                          Vary(name="mu_k", values=[0.28, 0.34])],
                     freq_hz=list(np.arange(20e3, 62e3, 4e3)), volts=75.0, **extra)


def test_study_on_the_cluster_equals_the_local_run_and_the_model(tmp_path, client):
    spec = _spec(chunk=2)
    local = run_study(spec, tmp_path / "local.csv")
    cluster = run_study(spec, tmp_path / "cluster.csv", client.get_executor())
    assert (tmp_path / "local.csv").read_bytes() == (tmp_path / "cluster.csv").read_bytes()
    assert summary_path(tmp_path / "local.csv").read_bytes() == summary_path(tmp_path / "cluster.csv").read_bytes()
    pd.testing.assert_frame_equal(read_table(tmp_path / "cluster.csv"), local.table, check_exact=True)
    assert list(local.table.columns) == ["set", "kappa", "mu_k", "freq_hz", "speed_mm_s", "status"]
    assert len(local.table) == 6 * len(spec.freq_hz) and cluster.ran == 3

    from labrig.analysis.model import sweep_details
    from labrig.robot import load_robot

    profile = load_robot("60deg", ["kappa=29.0", "mu_k=0.28"])
    direct = sweep_details(profile.params, np.asarray(spec.freq_hz), profile.amplitude_for(75.0)).speed * 1e3
    row = local.table[(local.table["kappa"] == 29.0) & (local.table["mu_k"] == 0.28)]
    np.testing.assert_allclose(row["speed_mm_s"].to_numpy(), direct, rtol=1e-12, atol=0)
    summary = local.summary.set_index("set").loc[4]
    assert summary["fwd_peak_mm_s"] == pytest.approx(np.nanmax(direct))
    assert summary["fwd_band_lo_hz"] <= summary["fwd_peak_hz"] <= summary["fwd_band_hi_hz"]


def test_a_worker_killed_mid_study_is_replaced_and_the_result_is_unchanged(tmp_path, client):
    spec = _spec(chunk=1)
    expected = run_study(spec, tmp_path / "local.csv").table
    pids = client.run(os.getpid)
    killed: list[tuple[int, int]] = []

    def kill_once(done: int, total: int) -> None:
        if done == 1 and not killed:
            victim = sorted(pids.values())[0]
            os.kill(victim, signal.SIGKILL)
            killed.append((victim, total - done))

    result = run_study(spec, tmp_path / "cluster.csv", client.get_executor(), on_chunk=kill_once)
    assert killed and killed[0][1] > 0, "the worker must die while chunks are still to come"
    pd.testing.assert_frame_equal(result.table, expected, check_exact=True)
    client.wait_for_workers(2, timeout=60)
    assert killed[0][0] not in client.run(os.getpid).values()  # the nanny started a new worker process


class Interrupt(Exception):
    pass


def test_a_restarted_study_runs_only_its_unfinished_chunks(tmp_path, client):
    spec = _spec(chunk=1)
    out = tmp_path / "study.csv"

    def stop_after_two(done: int, total: int) -> None:
        if done == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        run_study(spec, out, client.get_executor(), on_chunk=stop_after_two)
    assert len(list((tmp_path / "study.csv.parts").glob("chunk-*.csv"))) == 2 and not out.exists()
    counting = Counting(client.get_executor())
    result = run_study(spec, out, counting)
    assert counting.submitted == 4 and result.ran == 4 and result.chunks == 6
    pd.testing.assert_frame_equal(result.table, run_study(spec, tmp_path / "fresh.csv").table, check_exact=True)


def test_a_different_study_does_not_reuse_chunks(tmp_path):
    out = tmp_path / "study.csv"
    run_study(_spec(chunk=3), out)
    with pytest.raises(ConfigError, match="different study"):
        run_study(_spec(chunk=2), out)


# ---- the executor choice -------------------------------------------------------------------------------------

def test_scheduler_values_are_parsed_and_bad_ones_are_one_line(tmp_path):
    assert not parse_scheduler("local").is_cluster
    assert parse_scheduler("local:3").workers == 3
    assert parse_scheduler("tcp://10.0.0.5:8786").address == "tcp://10.0.0.5:8786"
    for bad, words in (("local:0", "no workers"), ("cluster", "not understood"), ("local:two", "not understood")):
        with pytest.raises(ConfigError, match=words):
            parse_scheduler(bad)
    with pytest.raises(ConfigError, match="does not exist"):
        parse_scheduler("local", tmp_path / "scheduler.json")
    with open_executor(parse_scheduler("local")) as executor:
        assert executor is None  # each command's own local behaviour


def test_without_dask_a_cluster_scheduler_says_what_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ClusterError, match=r"pip install -e '\.\[cluster\]'"):
        with open_executor(parse_scheduler("tcp://127.0.0.1:8786")):
            pass
    argv = ["study", "--vary", "kappa=20,25", "--start", "30k", "--stop", "35k", "--step", "5k",
            "--out", str(tmp_path / "s.csv"), "--scheduler", "tcp://127.0.0.1:8786"]
    assert run(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install -e '.[cluster]'" in err and len(err.splitlines()) == 1


def test_scheduler_file_joins_the_scheduler_it_names(tmp_path, client):
    import json

    path = tmp_path / "scheduler.json"
    path.write_text(json.dumps({"type": "Scheduler", "address": client.scheduler.address}))
    with open_executor(parse_scheduler("local", path)) as executor:
        assert executor.submit(sum, [1, 2, 3]).result() == 6


@pytest.mark.parametrize("argv, words", [
    (["--vary", "kappa"], "cannot read --vary"),
    (["--vary", "legs=1:4:4"], "not a numeric robot field"),
    (["--vary", "kappa=20:30:0"], "COUNT must be at least 1"),
    (["--vary", "kappa=20,25", "--vary", "kappa=21,26"], "varied twice"),
    (["--vary", "kappa=-1,25"], "kappa"),
])
def test_study_user_errors_are_one_line(tmp_path, capsys, argv, words):
    assert run(["study", *argv, "--start", "30k", "--stop", "35k", "--step", "5k",
                "--out", str(tmp_path / "s.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_study_cli_writes_table_summary_and_maps(tmp_path):
    out = tmp_path / "study.csv"
    argv = ["study", "--vary", "kappa=22:29:3", "--vary", "theta0=58deg:62deg:2", "--start", "20k", "--stop",
            "60k", "--step", "10k", "--chunk", "2", "--scheduler", "local:1", "--out", str(out),
            "--plot", str(tmp_path / "maps.png")]
    assert run(argv) == 0
    table, summary = read_table(out), pd.read_csv(summary_path(out))
    assert len(table) == 6 * 5 and set(table["status"]) <= {"ok", "breakdown", "chatter"}
    assert np.allclose(sorted(table["theta0"].unique()), np.radians([58, 62]))
    assert len(summary) == 6 and {"fwd_peak_hz", "bwd_peak_mm_s", "fwd_band_lo_hz"} <= set(summary.columns)
    assert (tmp_path / "maps.png").read_bytes()[:4] == b"\x89PNG"


def test_fit_on_the_cluster_equals_the_local_fit(archive, client):
    from labrig.report import fit_session

    session = _sessions(archive)[2]
    local = fit_session(session, ["kappa"], name="fit-local", command="test")
    cluster = fit_session(session, ["kappa"], name="fit-cluster", command="test", executor=client.get_executor())
    assert local.result.model_dump() == cluster.result.model_dump()
    assert ((session.path / "analyses" / "fit-local" / "predictions.csv").read_bytes()
            == (session.path / "analyses" / "fit-cluster" / "predictions.csv").read_bytes())


def test_predict_and_analyze_take_the_scheduler(archive, tmp_path):
    argv = ["predict", "--start", "20k", "--stop", "50k", "--step", "10k", "--out"]
    assert run([*argv, str(tmp_path / "local.csv")]) == 0
    assert run([*argv, str(tmp_path / "cluster.csv"), "--scheduler", "local:1"]) == 0
    assert (tmp_path / "local.csv").read_bytes() == (tmp_path / "cluster.csv").read_bytes()
    assert run(["analyze", "--all", str(archive), "--scheduler", "local:1", "--name", "cli"]) == 0
    assert run(["analyze", "--all", str(archive), "--scheduler", "local:1", "--name", "cli"]) == 0  # all done
    for session in _sessions(archive):
        assert _tree(session.path / "analyses" / "cli") == _tree(_local(session))
