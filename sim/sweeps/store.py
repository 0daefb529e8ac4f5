"""The results file of one sweep (HDF5): every input, the software version, one group per finished task.

Layout::

    /                 attrs: kind, inputs (JSON), fingerprint, software_version, created, n_tasks
    /                 attrs: ..., completion_marks (1: tasks carry the mark below)
    /tasks/<key>      attrs: params (JSON), seconds, worker, complete (written last); one dataset per result field
    /failed/<key>     attrs: params (JSON), error (one line), traceback, seconds, worker

Only the client process writes.  A task is written in two flushed steps: its group with every dataset, then
the ``complete`` mark; a task counts as done only once it carries the mark, so an interrupt (or a kill) between
the two leaves a partial group that a restart writes again instead of skipping it.  Failed tasks are retried
on a restart; finished ones are skipped.  Files written before the marks existed (no ``completion_marks``
attribute) count every group, as they did.
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from knitrig.sim.errors import SimInputError
from knitrig.sim.sweeps.spec import SweepSpec

COMPLETE = "complete"
"""Attribute of a task's group written after all its datasets: the task is finished."""
LOCK_WAIT_S = 30.0
"""How long an open waits for another process's HDF5 file lock [s] (a reader holds it for milliseconds)."""


def open_h5(path: str | Path, mode: str, wait: float = LOCK_WAIT_S) -> h5py.File:
    """``h5py.File(path, mode)``, waiting while another process holds the file's lock.

    HDF5 locks the file while it is open: a reader in another process (``read_sweep`` from a progress
    display, a test polling the file) makes the writer's open fail with ``BlockingIOError`` (errno 11), and an
    unguarded writer then ended the sweep (seen in CI: a result arrived while the file was being read).
    """
    deadline = time.monotonic() + wait
    while True:
        try:
            return h5py.File(path, mode)
        except BlockingIOError:
            if time.monotonic() >= deadline:
                raise BlockingIOError(f"{path}: another process has held this HDF5 file open for over {wait:.0f} s "
                                      "(another sweep writing it, or a reader of its results?); close it and run "
                                      "the same command again to resume") from None
            time.sleep(0.02)


def software_version() -> str:
    try:
        return metadata.version("knitrig")
    except metadata.PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown"


class SweepStore:
    """Open (or create) the results file for ``spec`` at ``path``."""

    def __init__(self, path: str | Path, spec: SweepSpec) -> None:
        self.path = Path(path)
        self.spec = spec
        if self.path.exists():
            self._check_same_sweep()
        else:
            self._create()

    def _create(self) -> None:
        if not self.path.parent.exists():
            raise SimInputError(f"--out {self.path}: folder {self.path.parent} does not exist; create it first")
        with open_h5(self.path, "w") as f:
            f.attrs["kind"] = self.spec.kind
            f.attrs["inputs"] = json.dumps(self.spec.inputs, sort_keys=True, default=float)
            f.attrs["fingerprint"] = self.spec.fingerprint()
            f.attrs["software_version"] = software_version()
            f.attrs["created"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
            f.attrs["n_tasks"] = len(self.spec.tasks)
            f.attrs["completion_marks"] = 1
            f.create_group("tasks")
            f.create_group("failed")

    def _check_same_sweep(self) -> None:
        try:
            with open_h5(self.path, "r") as f:
                kind, fp = str(f.attrs.get("kind", "")), str(f.attrs.get("fingerprint", ""))
                old_inputs = str(f.attrs.get("inputs", "{}"))
        except BlockingIOError:
            raise  # open_h5's own message: the file is held by another process, not unreadable
        except OSError as exc:
            raise SimInputError(f"--out {self.path}: exists but is not a readable sweep file ({exc}); "
                                f"give a new file name or remove it") from None
        if kind != self.spec.kind or fp != self.spec.fingerprint():
            raise SimInputError(
                f"--out {self.path}: holds a different sweep ({kind} with inputs {old_inputs}); restart with the "
                f"same command to resume it, or give a new --out file")

    def done_keys(self) -> set[str]:
        """Keys of the finished tasks: those whose group carries the completion mark."""
        with open_h5(self.path, "r") as f:
            return set(finished_tasks(f))

    def partial_keys(self) -> set[str]:
        """Keys of task groups left without their completion mark (a write that was interrupted)."""
        with open_h5(self.path, "r") as f:
            return set(f["tasks"].keys()) - set(finished_tasks(f))

    def failed_keys(self) -> set[str]:
        with open_h5(self.path, "r") as f:
            return set(f["failed"].keys())

    def write_result(self, key: str, params: dict[str, Any], result: dict[str, Any], seconds: float,
                     worker: str) -> None:
        with open_h5(self.path, "a") as f:
            if key in f["failed"]:
                del f["failed"][key]
            if key in f["tasks"]:
                del f["tasks"][key]
            g = f["tasks"].create_group(key)
            g.attrs["params"] = json.dumps(params, sort_keys=True, default=float)
            g.attrs["seconds"] = float(seconds)
            g.attrs["worker"] = worker
            for name, value in result.items():
                if isinstance(value, str):
                    g.attrs[name] = value
                else:
                    g.create_dataset(name, data=np.asarray(value))
            # The datasets reach the disk before the mark does: a task is never marked without its data.
            f.flush()
            self._mark_complete(g)
            f.flush()

    @staticmethod
    def _mark_complete(group: h5py.Group) -> None:
        group.attrs[COMPLETE] = True

    def write_failure(self, key: str, params: dict[str, Any], error: str, traceback: str, seconds: float,
                      worker: str) -> None:
        with open_h5(self.path, "a") as f:
            if key in f["failed"]:
                del f["failed"][key]
            g = f["failed"].create_group(key)
            g.attrs["params"] = json.dumps(params, sort_keys=True, default=float)
            g.attrs["error"] = error
            g.attrs["traceback"] = traceback
            g.attrs["seconds"] = float(seconds)
            g.attrs["worker"] = worker
            f.flush()


def finished_tasks(f: h5py.File) -> dict[str, h5py.Group]:
    """The task groups of an open results file that were written to the end (see the module docstring)."""
    tasks = f["tasks"]
    if "completion_marks" not in f.attrs:
        return dict(tasks.items())
    return {key: g for key, g in tasks.items() if bool(g.attrs.get(COMPLETE, False))}


def read_sweep(path: str | Path) -> dict[str, Any]:
    """Read a whole results file into plain Python: ``{"kind", "inputs", "tasks": {key: {...}}, "failed": {...},
    "partial": [keys]}``; a task whose write was interrupted is listed under ``partial``, not ``tasks``."""
    out: dict[str, Any] = {"tasks": {}, "failed": {}}
    with open_h5(path, "r") as f:
        out["kind"] = str(f.attrs["kind"])
        out["inputs"] = json.loads(f.attrs["inputs"])
        out["software_version"] = str(f.attrs["software_version"])
        out["n_tasks"] = int(f.attrs["n_tasks"])
        finished = finished_tasks(f)
        out["partial"] = sorted(set(f["tasks"].keys()) - set(finished))
        for key, g in finished.items():
            rec: dict[str, Any] = {"params": json.loads(g.attrs["params"]), "seconds": float(g.attrs["seconds"])}
            for name, ds in g.items():
                rec[name] = ds[()]
            for name, value in g.attrs.items():
                if name not in ("params", "seconds", "worker", COMPLETE):
                    rec[name] = value
            out["tasks"][key] = rec
        for key, g in f["failed"].items():
            out["failed"][key] = {"params": json.loads(g.attrs["params"]), "error": str(g.attrs["error"])}
    return out
