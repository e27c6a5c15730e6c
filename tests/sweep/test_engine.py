"""Sweeps end to end on every backend: the same table in-process, on a LocalCluster and on a
real ``dask scheduler`` + ``dask worker`` cluster (127.0.0.1), a worker killed mid-sweep, an
interrupted sweep resumed, a failing trial recorded."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from pluto.sweep import engine, spec, table

PLUTO = [sys.executable, "-m", "pluto.cli"]
DASK = Path(sys.executable).parent / "dask"
LOOPBACK = "tcp://127.0.0.1:"


def stable(out: Path) -> tuple[str, str]:
    """results.csv and results.json without the columns that say how the sweep ran."""
    lines = (out / table.CSV_NAME).read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, c in enumerate(header) if c not in table.RUN_COLUMNS]
    csv_text = "\n".join(",".join(line.split(",")[i] for i in keep) for line in lines)
    doc = json.loads((out / table.JSON_NAME).read_text())
    for row in doc["rows"]:
        for c in table.RUN_COLUMNS:
            row.pop(c)
    return csv_text, json.dumps(doc, indent=1)


def rows(out: Path) -> list[dict[str, Any]]:
    path = out / table.JSON_NAME
    return json.loads(path.read_text())["rows"] if path.is_file() else []


def listening_hosts(pids: list[int]) -> set[str]:
    """The IP addresses that these processes and their children listen on."""
    import psutil  # a dependency of distributed

    procs = [psutil.Process(p) for p in pids]
    procs += [c for p in list(procs) for c in p.children(recursive=True)]
    return {c.laddr.ip for p in procs for c in p.net_connections("inet")
            if c.status == psutil.CONN_LISTEN}


def wait_for(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.fixture(scope="module")
def reference(otsu_spec: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "in_process"
    r = engine.run_sweep(spec.load(otsu_spec), out, workers=1)
    assert r.backend == "in-process" and r.ran == 8
    assert all(row.status == "ok" and row.worker == "in-process" for row in r.table.rows.values())
    return out


class Cluster:
    """A real ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1."""

    def __init__(self, folder: Path) -> None:
        self.folder, self.procs = folder, {}
        file = folder / "scheduler.json"
        # --dashboard-address: the HTTP server (health routes) binds 0.0.0.0 without it
        self._start("scheduler", [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                                  "--scheduler-file", file])
        wait_for(file.is_file, 60, "the scheduler file")
        wait_for(lambda: "address" in file.read_text(), 10, "the scheduler address")
        self.address: str = json.loads(file.read_text())["address"]
        assert self.address.startswith(LOOPBACK)

    def _start(self, name: str, cmd: list[Any]) -> subprocess.Popen[bytes]:
        log = (self.folder / f"{name}.log").open("wb")
        p = subprocess.Popen([str(c) for c in cmd], stdout=log, stderr=log,
                             start_new_session=True)
        self.procs[name] = p
        return p

    def worker(self, name: str) -> subprocess.Popen[bytes]:
        return self._start(name, [DASK, "worker", self.address, "--name", name, "--nthreads",
                                  "1", "--no-nanny", "--host", "127.0.0.1", "--no-dashboard",
                                  "--dashboard-address", "127.0.0.1:0"])

    def wait_workers(self, names: set[str]) -> None:
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            def there() -> bool:
                info = c.scheduler_info(n_workers=-1)["workers"]
                return {str(w["name"]) for w in info.values()} >= names
            wait_for(there, 60, f"workers {sorted(names)}")
            assert all(a.startswith(LOOPBACK) for a in c.scheduler_info(n_workers=-1)["workers"])
        assert listening_hosts([p.pid for p in self.procs.values()]) == {"127.0.0.1"}

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(3)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    try:
        c.worker("w1")
        c.worker("w2")
        c.wait_workers({"w1", "w2"})
        yield c
    finally:
        c.stop()


def test_same_table_in_process_local_cluster_and_real_cluster(
        reference: Path, otsu_spec: Path, cluster: Cluster, tmp_path: Path) -> None:
    local = tmp_path / "local"
    r = engine.run_sweep(spec.load(otsu_spec), local, workers=2, dashboard=True)
    assert r.backend.startswith(f"dask {LOOPBACK}")
    assert r.dashboard is not None and r.dashboard.startswith("http://127.0.0.1:")
    assert stable(local) == stable(reference)
    remote = tmp_path / "remote"
    done = subprocess.run([*PLUTO, "sweep", str(otsu_spec), "--out", str(remote),
                           "--scheduler", cluster.address], capture_output=True, text=True,
                          timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    assert f"on dask {cluster.address}" in done.stdout
    assert stable(remote) == stable(reference)
    assert {row["worker"] for row in rows(remote)} <= {"w1", "w2"}
    assert (remote / "best" / "labels.npz").is_file() and not (remote / "trials").exists()
    ref_best = json.loads((reference / "best" / "row.json").read_text())
    assert json.loads((remote / "best" / "row.json").read_text()) == ref_best
    assert ref_best["metrics"] == rows(reference)[ref_best["trial"]]["metrics"]


def test_local_cluster_listens_on_loopback_only() -> None:
    with engine.dask_client(None, 2, dashboard=False) as client:
        assert client.scheduler.address.startswith(LOOPBACK)
        assert listening_hosts([os.getpid()]) == {"127.0.0.1"}


def test_worker_killed_mid_sweep(reference: Path, otsu_spec: Path, cluster: Cluster,
                                 tmp_path: Path) -> None:
    victim = cluster.worker("w3")
    cluster.wait_workers({"w1", "w2", "w3"})
    out = tmp_path / "killed"
    sweep = subprocess.Popen([*PLUTO, "sweep", str(otsu_spec), "--out", str(out),
                              "--scheduler", cluster.address], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    from distributed import Client

    try:
        with Client(cluster.address, timeout="30s") as c:
            info = c.scheduler_info(n_workers=-1)["workers"]
            w3 = next(a for a, w in info.items() if str(w["name"]) == "w3")

            def w3_busy_after_a_finished_trial() -> bool:
                return bool(rows(out)) and bool(c.processing(workers=[w3]).get(w3))

            wait_for(lambda: sweep.poll() is not None or w3_busy_after_a_finished_trial(),
                     120, "a finished trial while w3 holds one")
        os.killpg(victim.pid, signal.SIGKILL)
        before = rows(out)
        assert sweep.poll() is None, "the sweep ended before the worker could be killed"
        assert len(before) < 8
        _, stderr = sweep.communicate(timeout=300)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    assert sweep.returncode == 0, stderr
    after = {r["trial"]: r for r in rows(out)}
    assert sorted(after) == list(range(8))
    for r in before:  # nothing finished is lost or re-run
        assert after[r["trial"]] == r
    ref = {r["trial"]: r for r in rows(reference)}
    for t, r in after.items():  # every trial retried (same result) or recorded as failed
        assert (r["status"] == "ok" and r["metrics"] == ref[t]["metrics"]) or (
            r["status"] == "failed" and r["error"])
    assert victim.poll() is not None


def test_resume_runs_only_the_missing_trials(reference: Path, otsu_spec: Path,
                                             tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    p = subprocess.Popen([*PLUTO, "sweep", str(otsu_spec), "--out", str(out), "--workers", "1"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: len(rows(out)) >= 3 or p.poll() is not None, 120,
                 "three finished trials")
    finally:
        p.kill()
        p.wait()
    before = rows(out)
    assert 3 <= len(before) < 8
    r = engine.run_sweep(spec.load(otsu_spec), out, workers=1, resume=True)
    assert (r.ran, r.resumed) == (8 - len(before), len(before))
    after = {row["trial"]: row for row in rows(out)}
    for row in before:
        assert after[row["trial"]] == row  # same wall time and worker: not run again
    assert stable(out) == stable(reference)
    again = engine.run_sweep(spec.load(otsu_spec), out, workers=1, resume=True)
    assert (again.ran, again.resumed) == (0, 8) and stable(out) == stable(reference)


def test_failed_trial_is_recorded_and_the_sweep_goes_on(
        small_set: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pluto.evaluation import detectors

    real = detectors.run_otsu

    def flaky(t_s: Any, accel: Any, settings: Any = None) -> Any:
        if settings is not None and settings.overflow == "last_bin":
            raise RuntimeError("injected\nfailure")
        return real(t_s, accel, settings)

    monkeypatch.setattr(detectors, "run_otsu", flaky)
    from pluto.sweep.detector_trials import _subjects

    _subjects.cache_clear()
    path = tmp_path / "spec.toml"
    path.write_text(f'kind = "detector"\ndata = "{small_set}"\nsplit = "all"\n[grid]\n'
                    '"otsu.overflow" = ["ignore", "last_bin"]\n"otsu.bins" = [64, 128]\n')
    out = tmp_path / "out"
    r = engine.run_sweep(spec.load(path), out, workers=1)
    assert _subjects.cache_info().misses == 1  # the recordings are read once, not per trial
    status = [row.status for row in r.table.sorted_rows()]
    assert status == ["ok", "ok", "failed", "failed"]
    assert r.table.rows[2].error == "RuntimeError: injected failure"
    assert r.best is not None and r.best.trial in (0, 1)
    assert sorted(p.name for p in (out / "best").iterdir()) == [
        "labels.npz", "row.json", "settings.json"]
    assert not (out / "trials").exists()
    assert "2 failed: trial 2: RuntimeError: injected failure" in r.summary
    assert (out / "metric_vs_settings.png").read_bytes()[:4] == b"\x89PNG"
    csv_rows = (out / "results.csv").read_text().splitlines()
    assert len(csv_rows) == 5 and csv_rows[3].split(",")[2] == "failed"
    # a resume re-runs only the failed trials
    monkeypatch.setattr(detectors, "run_otsu", real)
    again = engine.run_sweep(spec.load(path), out, workers=1, resume=True)
    assert (again.ran, again.resumed) == (2, 2)
    assert all(row.status == "ok" for row in again.table.rows.values())
