"""A study gives the same numbers on every backend, and a worker killed mid-study costs only its task.

Backends: this process, local worker processes (``--jobs``), a local Dask
cluster (``--scheduler local``). The kill tests SIGKILL a worker process
while it is solving a task (known from the task log every task appends to
when it starts, and from the results received so far) and check that every
variant is still computed, equal to the uninterrupted run, and that only the
killed task was started twice.
"""
from __future__ import annotations

import os
import signal
import sys
import textwrap
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from bushframe.design import DaskBackend, ProcessBackend, SerialBackend, load_study, run_study

from conftest import MODEL_DEFS

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

STUDY = f"""
sweep: 1
name: backends
model: {MODEL_DEFS / "IV-1.yaml"}
parameters:
  k_r: {{tolerance: 10 %}}
  I_i: {{tolerance: 10 %}}
  eta_c: {{tolerance: 10 %}}
  A_x: {{tolerance: 5 %}}
sampling: {{method: saltelli, samples: 2, seed: 5}}
amplitudes: [0.1 mm, 2 mm]
frequencies: {{start: 2 Hz, stop: 40 Hz, step: 2 Hz}}
solver: {{method: hb, settings: {{k_tol: 1.0e-4}}}}
merit: {{frequencies: [10 Hz]}}
execution: {{variants_per_task: 2}}
"""


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    p = tmp_path_factory.mktemp("study") / "study.yaml"
    p.write_text(textwrap.dedent(STUDY).lstrip())
    return load_study(p)


@pytest.fixture(scope="module")
def serial(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    run_study(study[0], study[1], out, backend=SerialBackend())
    return out


def _same_outputs(a: Path, b: Path) -> None:
    for name in ("variants.parquet", "points.parquet"):
        ta, tb = pq.read_table(a / name), pq.read_table(b / name)
        assert ta.equals(tb), name
    assert (a / "variants.parquet").read_bytes() == (b / "variants.parquet").read_bytes()
    assert (a / "sensitivity.csv").read_text() == (b / "sensitivity.csv").read_text()


def test_local_dask_cluster_and_processes_give_identical_variants(study, serial, tmp_path):
    run_study(*study, tmp_path / "dask", backend=DaskBackend("local", jobs=2))
    run_study(*study, tmp_path / "proc", backend=ProcessBackend(2))
    _same_outputs(tmp_path / "dask", tmp_path / "proc")
    _same_outputs(tmp_path / "dask", serial)
    assert pq.read_table(serial / "variants.parquet").num_rows == 12   # 2 x (4 + 2) Saltelli variants


def _killer(log: Path, state: dict):
    """``on_task`` hook: once, SIGKILL a worker whose last started task has not finished (it is solving it)."""
    finished: set = set()

    def on_task(res, backend):
        finished.add(res["task"])
        if state.get("victim"):
            return
        starts = [line.split() for line in log.read_text().splitlines()]
        last_by_pid = {int(pid): int(task) for task, pid, _ in starts}
        busy = {pid: task for pid, task in last_by_pid.items() if task not in finished}
        if busy:
            pid, task = next(iter(busy.items()))
            os.kill(pid, signal.SIGKILL)
            state.update(victim=pid, task=task, received=set(finished))
    return on_task


def _run_with_a_kill(study, out: Path, kind: str):
    """One study run in which the hook SIGKILLs a busy worker; (result, kill state, starts per task)."""
    log = out.with_suffix(".log")
    state: dict = {}
    backend = ProcessBackend(2) if kind == "processes" else DaskBackend("local", jobs=2)
    res = run_study(*study, out, backend=backend, on_task=_killer(log, state), task_log=str(log))
    count: dict = {}
    for task, _pid, _ in (line.split() for line in log.read_text().splitlines()):
        count[int(task)] = count.get(int(task), 0) + 1
    return res, state, count


#: Runs tried until the kill lands while the victim is solving: the hook sees a task as unfinished until the
#: parent has *received* its result, so now and then the victim had already sent it (about 1 run in 3 on a
#: loaded machine). Such a run still must lose nothing; it just cannot show the recomputation.
_KILL_ATTEMPTS = 5


@pytest.mark.parametrize("kind", ["processes", pytest.param("dask", marks=pytest.mark.slow)])
def test_killed_worker_costs_only_its_task(study, serial, tmp_path, kind):
    n_tasks = 6
    for attempt in range(_KILL_ATTEMPTS):
        out = tmp_path / f"out{attempt}"
        res, state, count = _run_with_a_kill(study, out, kind)
        assert state.get("victim"), "no worker was solving a task when the first results came in"
        assert sorted(count) == list(range(n_tasks))
        assert (res.status == "ok").all()
        _same_outputs(out, serial)   # every variant equal to the uninterrupted run, whenever the kill landed
        if count[state["task"]] == 2:   # killed while solving: started on the victim, recomputed elsewhere
            break
    else:
        pytest.fail(f"in {_KILL_ATTEMPTS} runs the kill never landed while the victim was solving")
    # nothing the parent had received (and written) was recomputed; a task the victim had finished but not yet
    # sent (its result lived on the dead worker: with Dask, results wait on the worker until gathered) may be
    recomputed = {t for t, c in count.items() if c > 1}
    assert state["task"] in recomputed and not recomputed & state["received"], (recomputed, state)
    if kind == "processes":
        assert [loss["pid"] for loss in res.record["worker_losses"]] == [state["victim"]]


@pytest.mark.slow
def test_running_scheduler_by_address_gives_the_same_variants(study, serial, tmp_path):
    """--scheduler ADDRESS: a scheduler that runs already (here a local one started by the test)."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        backend = DaskBackend(cluster.scheduler_address, jobs=1)
        res = run_study(*study, tmp_path / "remote", backend=backend)
        assert res.record["scheduler"] == cluster.scheduler_address
    _same_outputs(tmp_path / "remote", serial)


def test_unreachable_scheduler_is_a_clear_error():
    from bushframe.errors import InputError

    with pytest.raises(InputError, match="cannot reach the Dask scheduler"):
        DaskBackend("tcp://127.0.0.1:9", jobs=1, timeout=2).start()
