"""Sweeps on a real dask LocalCluster: results stored, restart skips what was done, failures recorded."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from knitrig.sim.errors import SimInputError
from knitrig.sim.sweeps.builders import build_spec, parse_starts
from knitrig.sim.sweeps.engine import run_sweep
from knitrig.sim.sweeps.spec import SweepSpec, TaskSpec
from knitrig.sim.sweeps.store import read_sweep

pytestmark = pytest.mark.slow  # a LocalCluster takes a few seconds to start


@pytest.fixture(scope="module")
def client():
    from knitrig.sim.sweeps.engine import dask_client

    with dask_client(workers=2) as c:
        yield c


def _cantilever_spec(loads: str = "1,2", edges: str = "20") -> SweepSpec:
    return build_spec("cantilever", argparse.Namespace(loads=loads, edges=edges))


def test_sweep_on_two_workers_stores_every_task_with_inputs_and_version(tmp_path: Path, client) -> None:
    assert len(client.scheduler_info()["workers"]) == 2
    out = tmp_path / "cant.h5"
    report = run_sweep(_cantilever_spec("1,2,5", "30"), out, client=client, progress=False)
    assert (report.done, report.skipped, report.failed) == (3, 0, 0)
    data = read_sweep(out)
    assert data["kind"] == "cantilever"
    assert data["inputs"] == {"loads": [1.0, 2.0, 5.0], "edges": [30]}
    assert data["software_version"]
    assert set(data["tasks"]) == {"load1-edges30", "load2-edges30", "load5-edges30"}
    # the tasks ran real physics: the elastica tip drop to within the coarse mesh's error
    assert abs(data["tasks"]["load2-edges30"]["tip_drop_over_L"] - 0.493457) < 3e-3
    workers = set()
    with h5py.File(out) as f:
        for g in f["tasks"].values():
            workers.add(g.attrs["worker"])
    # Both workers ran tasks (three tasks submitted at once to two idle workers), each a process of its own:
    # the recorded worker is host:pid of the process that computed the task.
    pids = {int(w.rsplit(":", 1)[1]) for w in workers}
    assert len(workers) == 2 and os.getpid() not in pids
    assert pids <= set(client.run(os.getpid).values())


def test_restart_skips_what_was_done(tmp_path: Path, client) -> None:
    out = tmp_path / "cant.h5"
    run_sweep(_cantilever_spec("1", "20"), out, client=client, progress=False)
    # a different sweep in the same file is refused, not mixed in
    with pytest.raises(SimInputError, match="holds a different sweep"):
        run_sweep(_cantilever_spec("1,2", "20"), out, client=client, progress=False)
    again = run_sweep(_cantilever_spec("1", "20"), out, client=client, progress=False)
    assert (again.done, again.skipped) == (0, 1)


def test_a_failing_task_is_recorded_and_the_others_finish(tmp_path: Path, client) -> None:
    spec = SweepSpec("cantilever", {"case": "one bad load"}, (
        TaskSpec("good", "cantilever", {"load": 1.0, "edges": 20}),
        TaskSpec("bad", "cantilever", {"load": 500.0, "edges": 20}),
    ))
    out = tmp_path / "mixed.h5"
    report = run_sweep(spec, out, client=client, progress=False)
    assert (report.done, report.failed) == (1, 1)
    assert "PL2_OVER_EI" in report.failures["bad"]
    data = read_sweep(out)
    assert "good" in data["tasks"] and "bad" in data["failed"]
    assert data["failed"]["bad"]["error"].startswith("SimInputError")


def test_interrupted_sweep_resumes_with_the_same_command(tmp_path: Path) -> None:
    out = tmp_path / "long.h5"
    cmd = [sys.executable, "-m", "knitrig.rig.cli.main", "sim", "sweep", "cantilever", "--loads",
           "1,2,3,4,5,6,7,8,9,10", "--edges", "100,200,400", "--workers", "1", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 600
    done_before = 0
    while time.monotonic() < deadline:
        time.sleep(0.2)
        if out.exists():
            try:
                done_before = len(read_sweep(out)["tasks"])
            except (OSError, KeyError):
                continue
            if done_before >= 2:
                break
    assert done_before >= 2, "the sweep never stored two tasks"
    os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C at a terminal: the client and its worker processes
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    # the workers leave the interrupt to the client, which shuts them down (when they took it themselves they
    # died under their nannies, and the close waited out the nannies' timeouts: over a minute under load)
    assert "died unexpectedly" not in err and "Traceback" not in err, err
    stored = len(read_sweep(out)["tasks"])
    assert stored < 30, "the sweep finished before it could be interrupted; make it longer"
    again = subprocess.run([*cmd, "--json"], capture_output=True, text=True, timeout=1200)
    assert again.returncode == 0, again.stderr
    import json

    report = json.loads(again.stdout)
    assert report["tasks_skipped"] == stored
    assert report["tasks_done"] == 30 - stored
    assert len(read_sweep(out)["tasks"]) == 30


def test_bad_starts_are_named() -> None:
    with pytest.raises(SimInputError, match="--starts '4.0': each start is LX,LY"):
        parse_starts("4.0")
    assert parse_starts("4,3;3.5,3.9") == [(4e-3, 3e-3), (3.5e-3, 3.9e-3)]
