"""The sweep results file: a task counts as done only when it was written to the end.

The interrupt is made to fall between the task's datasets reaching the disk and the end of the write: a child
process writes a task and stops right after the first flush of the file (the datasets are on disk), where it is
killed (SIGKILL: nothing of Python runs after it) or raises KeyboardInterrupt.
"""

from __future__ import annotations

import argparse
import select
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from knitrig.sim.sweeps.builders import build_spec
from knitrig.sim.sweeps.store import SweepStore, read_sweep

KEY = "load1-edges20"

CHILD = textwrap.dedent("""
    import argparse, sys, time
    import h5py, numpy as np
    from knitrig.sim.sweeps.builders import build_spec
    from knitrig.sim.sweeps.store import SweepStore

    spec = build_spec("cantilever", argparse.Namespace(loads="1", edges="20"))
    store = SweepStore(sys.argv[1], spec)
    real_flush = h5py.File.flush
    mode = sys.argv[2]

    def flush_then_stop(self):
        real_flush(self)  # the datasets written so far are on disk
        print("flushed", flush=True)
        if mode == "kill":
            time.sleep(300)  # the parent kills us here
        raise KeyboardInterrupt

    h5py.File.flush = flush_then_stop
    try:
        store.write_result(sys.argv[3], {"load": 1.0, "edges": 20},
                           {"tip_drop_over_L": 0.3017, "shape": np.linspace(0.0, 1.0, 5000)}, 1.5, "w0")
    except KeyboardInterrupt:
        sys.exit(130)
""")


def _spec():
    return build_spec("cantilever", argparse.Namespace(loads="1", edges="20"))


def _interrupt_between_data_and_mark(path: Path, mode: str) -> int:
    SweepStore(path, _spec())  # the file exists before the child opens it
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path), mode, KEY], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        line = ""
        while time.monotonic() < deadline and not line:
            ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
            if ready:
                line = proc.stdout.readline()
        assert line.strip() == "flushed", f"the child never reached the flush: {proc.stderr.read()[-2000:]}"
        if mode == "kill":
            proc.kill()
        return proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=60)


@pytest.mark.parametrize("mode", ["kill", "keyboard"])
def test_a_task_interrupted_after_its_datasets_is_not_counted_done(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "sweep.h5"
    status = _interrupt_between_data_and_mark(path, mode)
    assert status == (-9 if mode == "kill" else 130)
    # The interrupt came while the task was being written: its group and datasets are in the file...
    with h5py.File(path, "r") as f:
        assert KEY in f["tasks"]
        assert f["tasks"][KEY]["shape"].shape == (5000,)
    store = SweepStore(path, _spec())
    # ... yet it is not done: a restart runs it again instead of skipping it.
    assert store.done_keys() == set()
    assert store.partial_keys() == {KEY}
    data = read_sweep(path)
    assert data["tasks"] == {} and data["partial"] == [KEY]
    # The rerun replaces the partial group and marks it.
    store.write_result(KEY, {"load": 1.0, "edges": 20}, {"tip_drop_over_L": 0.3017, "shape": np.zeros(3)}, 1.0, "w1")
    assert store.done_keys() == {KEY} and store.partial_keys() == set()
    data = read_sweep(path)
    assert data["partial"] == [] and data["tasks"][KEY]["shape"].shape == (3,)
    assert data["tasks"][KEY]["tip_drop_over_L"] == pytest.approx(0.3017)


def test_files_without_completion_marks_count_every_group(tmp_path: Path) -> None:
    """A results file written before the marks existed keeps its finished tasks."""
    path = tmp_path / "old.h5"
    store = SweepStore(path, _spec())
    store.write_result(KEY, {"load": 1.0, "edges": 20}, {"tip_drop_over_L": 0.3017}, 1.0, "w0")
    with h5py.File(path, "a") as f:
        del f.attrs["completion_marks"]
        del f["tasks"][KEY].attrs["complete"]
    assert SweepStore(path, _spec()).done_keys() == {KEY}
    assert set(read_sweep(path)["tasks"]) == {KEY}


@pytest.mark.slow
def test_resume_reruns_a_task_whose_write_was_killed(tmp_path: Path) -> None:
    path = tmp_path / "sweep.h5"
    _interrupt_between_data_and_mark(path, "kill")
    proc = subprocess.run([sys.executable, "-m", "knitrig.rig.cli.main", "sim", "sweep", "cantilever", "--loads", "1",
                           "--edges", "20", "--workers", "1", "--out", str(path), "--no-progress", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json

    report = json.loads(proc.stdout)
    assert (report["tasks_done"], report["tasks_skipped"]) == (1, 0)
    data = read_sweep(path)
    assert data["partial"] == []
    # the rerun stored the real result over the partial one (the elastica tip drop at PL^2/EI = 1 is 0.3017 L)
    assert data["tasks"][KEY]["tip_drop_over_L"] == pytest.approx(0.3017, abs=5e-3)
    assert "shape" not in data["tasks"][KEY]


READER = textwrap.dedent("""
    import sys, time
    import h5py
    f = h5py.File(sys.argv[1], "r")
    print("open", flush=True)
    time.sleep(float(sys.argv[2]))
    print(time.monotonic(), flush=True)  # the system-wide monotonic clock, read just before the lock goes
    f.close()
    time.sleep(30)  # stays alive: the writer must not need the process gone, only the file closed
""")


def test_a_result_waits_for_a_reader_in_another_process_instead_of_ending_the_sweep(tmp_path: Path) -> None:
    """HDF5 locks an open file: a result written while another process reads the file (CI: the interrupted-sweep
    test's poll) failed with BlockingIOError and ended the sweep; the store waits for the lock instead."""
    path = tmp_path / "s.h5"
    store = SweepStore(path, _spec())
    reader = subprocess.Popen([sys.executable, "-c", READER, str(path), "1.0"], stdout=subprocess.PIPE, text=True)
    try:
        assert reader.stdout.readline().strip() == "open"
        with pytest.raises(BlockingIOError):  # the lock is real: a plain open fails while the reader holds it
            h5py.File(path, "a")
        store.write_result(KEY, {"load": 1.0, "edges": 20}, {"tip_drop_over_L": 0.3017}, 1.5, "w0")
        written = time.monotonic()
        closing = float(reader.stdout.readline())
        assert written > closing  # the write went through only once the reader let go of the file
    finally:
        reader.kill()
        reader.wait(timeout=60)
    assert read_sweep(path)["tasks"][KEY]["tip_drop_over_L"] == pytest.approx(0.3017)
