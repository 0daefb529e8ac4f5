"""Run a sweep's pending tasks on dask.distributed and store each result as it arrives."""

from __future__ import annotations

import logging
import os
import signal
import threading
import uuid
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path

from knitrig.sim.progress import Progress, say
from knitrig.sim.sweeps.spec import SweepSpec
from knitrig.sim.sweeps.store import SweepStore
from knitrig.sim.sweeps.task_progress import TOPIC
from knitrig.sim.sweeps.tasks import TaskOutcome, execute_task

CLOSE_TIMEOUT = 30.0  # [s] for the client and for the cluster to close (each); normally well under a second


@dataclass
class SweepReport:
    """What a call to :func:`run_sweep` did."""

    path: str
    total: int
    skipped: int = 0
    done: int = 0
    failed: int = 0
    interrupted: bool = False
    failures: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {"out": self.path, "tasks_total": self.total, "tasks_skipped": self.skipped,
                "tasks_done": self.done, "tasks_failed": self.failed, "interrupted": self.interrupted,
                "failures": self.failures}


@contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[object]:
    """A ``distributed.Client``: on an existing scheduler at ``scheduler``, else a LocalCluster.

    The LocalCluster has ``workers`` single-threaded worker processes (default: all cores), so that each
    simulation has a core of its own and numpy/numba do not oversubscribe.
    """
    from distributed import Client, LocalCluster

    if scheduler:
        client = Client(scheduler, timeout="20s")
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    # A Ctrl-C at the terminal reaches the whole process group: worker processes that took it died under
    # their nannies, and closing the cluster then waited out the nannies' timeouts at exit (10 s on a quiet
    # machine, over a minute under load).  Started with SIGINT ignored (an ignored signal stays ignored in a
    # child, across exec), the workers leave the interrupt to this process, which shuts them down.
    with sigint_ignored():
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    client = Client(cluster)
    try:
        yield client
    finally:
        shut_down(client, cluster)


def shut_down(client, cluster) -> None:
    """Close the client and its LocalCluster, a second Ctrl-C notwithstanding (bounded by the timeouts)."""
    with sigint_ignored():
        client.close(timeout=CLOSE_TIMEOUT)
        cluster.close(timeout=CLOSE_TIMEOUT)


@contextmanager
def sigint_ignored() -> Iterator[None]:
    """SIGINT ignored inside the block, the previous handler back after it (only the main thread can set it)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run_sweep(spec: SweepSpec, out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, client: object | None = None) -> SweepReport:
    """Run every task of ``spec`` not already stored in ``out``.

    Parameters
    ----------
    spec : SweepSpec
        The sweep; its inputs are checked against an existing ``out`` file (same sweep or refused).
    out : path
        The results file (HDF5), created when absent.
    workers : int, optional
        Worker processes of the LocalCluster (default: all cores). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:8786``), e.g. one started by dask-jobqueue.
    progress : bool
        Draw the progress bar on stderr.
    client : distributed.Client, optional
        Use this client (and its cluster) instead of making one; it is left open.
    """
    return run_sweeps([(spec, out)], workers=workers, scheduler=scheduler, progress=progress, client=client)[0]


def run_sweeps(jobs: list[tuple[SweepSpec, str | Path]], *, workers: int | None = None, scheduler: str | None = None,
               progress: bool = True, client: object | None = None) -> list[SweepReport]:
    """Run several sweeps at once: every pending task of every sweep is submitted together.

    Run one after another, a sweep with fewer tasks than workers leaves workers idle until its slowest task
    ends; submitted together, the workers take the next task of any sweep.  Tasks are submitted with the
    sweeps' order as dask priority (earlier sweeps first) and, within a sweep, in their own order.  Each
    result is stored in its own sweep's file as it arrives (only this client writes).

    Parameters
    ----------
    jobs : list of (SweepSpec, path)
        The sweeps and their results files (see :func:`run_sweep`).
    workers, scheduler, progress, client
        As for :func:`run_sweep`; one progress bar counts the tasks of all sweeps.

    Returns
    -------
    list of SweepReport
        One per sweep, in the order of ``jobs``.
    """
    stores = [SweepStore(out, spec) for spec, out in jobs]
    reports, pending = [], []
    for i, ((spec, out), store) in enumerate(zip(jobs, stores, strict=True)):
        done = store.done_keys()
        todo = [t for t in spec.tasks if t.key not in done]
        reports.append(SweepReport(path=str(out), total=len(spec.tasks), skipped=len(spec.tasks) - len(todo)))
        pending += [(i, t) for t in todo]
    total = sum(r.total for r in reports)
    label = f"sweep {jobs[0][0].kind}" if len(jobs) == 1 else f"{len(jobs)} sweeps"
    bar = Progress(label, total=total, unit="tasks") if progress else None

    def counts() -> tuple[int, int]:
        return sum(r.skipped + r.done + r.failed for r in reports), sum(r.failed for r in reports)

    if bar:
        bar.update(done=counts()[0])
    if not pending:
        if bar:
            bar.close()
        return reports
    from distributed import as_completed

    running: dict[str, tuple[float, str]] = {}  # dask key -> (share done, what it does), from task_progress
    names: dict[str, str] = {}
    finished: set[str] = set()

    def on_task_progress(event: tuple[float, dict]) -> None:
        msg = event[1]
        if bar is None or msg.get("key") not in names or msg["key"] in finished:  # a late event of a done task
            return
        running[msg["key"]] = (float(msg.get("fraction", 0.0)), str(msg.get("text", "")))
        bar.update(partial=sum(f for f, _ in list(running.values())), text=f"{names[msg['key']]} {msg.get('text', '')}")

    try:
        if bar and client is None:
            say(f"starting {'the dask client' if scheduler else 'the worker processes'} for {len(pending)} "
                "task(s) ...")
        with (nullcontext(client) if client is not None else dask_client(workers, scheduler)) as client:
            if bar:
                client.subscribe_topic(TOPIC, on_task_progress)
            owner, futures = {}, []
            for rank, (i, t) in enumerate(pending):
                fut = client.submit(execute_task, t, key=f"knitrig-{t.key}-{uuid.uuid4().hex[:8]}", pure=False,
                                    priority=len(pending) - rank)
                owner[fut.key] = i
                names[fut.key] = f"{Path(jobs[i][1]).stem} {t.key}"
                futures.append(fut)
            for fut in as_completed(futures):
                i = owner[fut.key]
                finished.add(fut.key)
                running.pop(fut.key, None)
                outcome: TaskOutcome = fut.result()
                store, report = stores[i], reports[i]
                if outcome.ok:
                    store.write_result(outcome.key, outcome.params, outcome.result, outcome.seconds, outcome.worker)
                    report.done += 1
                else:
                    store.write_failure(outcome.key, outcome.params, outcome.error, outcome.traceback,
                                        outcome.seconds, outcome.worker)
                    report.failed += 1
                    report.failures[outcome.key] = outcome.error
                if bar:
                    done_n, failed_n = counts()
                    bar.update(done=done_n, failed=failed_n, partial=sum(f for f, _ in list(running.values())),
                               text=f"{names[fut.key]} {'done' if outcome.ok else 'failed'}", force=True)
            if bar:
                client.unsubscribe_topic(TOPIC)
    except KeyboardInterrupt:
        for r in reports:
            r.interrupted = True
    finally:
        if bar:
            bar.close()
    return reports
