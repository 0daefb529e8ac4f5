"""The DER-backed fabric of the mock rig: a frictional Jersey unit cell driven along the stage's path.

The clamped fabric is N x N identical cells: at spacings (dx, dy) each cell has the size lx = dx / N,
ly = dy / N, and the sensor totals are Fx = N fx, Fy = N fy with (fx, fy) the cell's boundary forces per
row/column.  The cell is driven quasi-statically, in size increments no larger than ``max_substep``, along the
path the stage takes, so that its friction memory (stuck contacts, slipped contacts) follows the real
history.  The sensor emulator adds noise and drift; the camera emulator renders :meth:`DerFabric.centrelines`.

Solving a cell increment takes real time, so by default a worker thread catches the cell up with the
stage while the emulators keep answering.  While it is behind, :meth:`DerFabric.forces` is the last solved
force plus the cell's last measured stiffness (per axis, from its own consecutive solves) times the lag:
the fabric's elastic response follows the bars at once, and relaxes to the cell's frictional equilibrium as
the solves land, which a controller's force-settle wait sees as a force still changing.  A constant stale
force would look settled to a controller and send it past the state it is after.

The cell is :class:`knitrig.sim.cell.JerseyCell` (``set_size(lx, ly)``, ``forces() -> (fx, fy)``, ``centrelines()``);
any object with those three methods can stand in for it.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import pickle
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

log = logging.getLogger("knitrig.emulators.der_fabric")


class DerFabric:
    """A :class:`knitrig.rig.emulators.world.FabricModel` backed by a frictional unit cell.

    Parameters
    ----------
    cell : object
        ``set_size(lx, ly)`` (m, quasi-static, friction carried), ``forces() -> (fx, fy)`` (N per row/column,
        tension positive), ``centrelines()``.
    lx0, ly0 : float
        The cell's size as given, m (the fabric starts there: dx = N lx0).
    stitches : int
        N.
    max_substep : float
        Largest change of lx or ly per cell solve, m.
    threaded : bool
        Catch up in a worker thread (the emulators never wait for a solve); False solves inside
        :meth:`set_spacing` (deterministic, for tests and benchmarks).
    max_stiffness : float
        Bound of the per-row stiffness used for the elastic response while catching up, N/m.
    """

    def __init__(self, cell: Any, lx0: float, ly0: float, stitches: int = 50, max_substep: float = 20e-6,
                 threaded: bool = True, max_stiffness: float = 1e4) -> None:
        if not (lx0 > 0 and ly0 > 0):
            raise ValueError(f"initial cell size ({lx0}, {ly0}) m must be positive")
        if not max_substep > 0:
            raise ValueError(f"max_substep = {max_substep} m must be positive")
        self.cell = cell
        self.stitches = int(stitches)
        self.max_substep = float(max_substep)
        self.threaded = threaded
        self.error: BaseException | None = None
        self.solves = 0
        self._cv = threading.Condition()
        self._target = (float(lx0), float(ly0))
        self._solved = self._target
        self._forces = tuple(float(v) for v in cell.forces())
        self._centrelines = cell.centrelines()
        self._stop = False
        self._thread: threading.Thread | None = None
        # N/m per row, d f_i / d l_i: the median of the last secants (a stuck contact's one tiny increment can
        # read ten times stiffer than the cell's response to the whole lag)
        self._secants: list[collections.deque[float]] = [collections.deque(maxlen=5), collections.deque(maxlen=5)]
        self.max_stiffness = max_stiffness
        if callable(getattr(cell, "save_state", None)) and callable(getattr(cell, "load_state", None)):
            self._probe_stiffness()

    def _probe_stiffness(self) -> None:
        """The first elastic response: a small stretch of each axis, undone by restoring the saved state."""
        f0 = self._forces
        here = self._solved
        delta = 0.2 * self.max_substep
        for i in range(2):
            state = self.cell.save_state()
            try:
                probe = (here[0] + delta, here[1]) if i == 0 else (here[0], here[1] + delta)
                self.cell.set_size(*probe)
                k = (float(self.cell.forces()[i]) - f0[i]) / delta
                if 0 < k <= self.max_stiffness:
                    self._secants[i].append(k)
            except Exception as exc:  # no probe: the response is learnt from the first solves instead
                log.warning("DER cell stiffness probe along %s failed: %s", "xy"[i], exc)
            finally:
                self.cell.load_state(state)

    # -- FabricModel --------------------------------------------------------------------------------
    def set_spacing(self, dx: float, dy: float) -> None:
        target = (float(dx) / self.stitches, float(dy) / self.stitches)
        if not self.threaded:
            with self._cv:
                self._target = target
            self._catch_up(target)
            return
        with self._cv:
            self._target = target
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="DerFabric", daemon=True)
                self._thread.start()
            self._cv.notify_all()

    def forces(self) -> tuple[float, float]:
        """Sensor totals, N: the cell's, plus its elastic response to the lag while it catches up."""
        with self._cv:
            f = list(self._forces)
            if self._solved != self._target and self.error is None:
                for i in range(2):
                    k = self.stiffness(i)
                    if math.isfinite(k):
                        f[i] += k * (self._target[i] - self._solved[i])
        return self.stitches * f[0], self.stitches * f[1]

    def periods(self) -> tuple[float, float]:
        with self._cv:
            return self._solved

    # -- more -------------------------------------------------------------------------------------
    def stiffness(self, axis: int) -> float:
        """The per-row stiffness used for the elastic response along ``axis`` (0: x, 1: y), N/m (NaN: none)."""
        ks = self._secants[axis]
        return float(statistics.median(ks)) if ks else math.nan

    def centrelines(self) -> Any:
        """The cell's centrelines at the last solved size (as :meth:`JerseyCell.centrelines` gives them)."""
        with self._cv:
            return self._centrelines

    def settled(self) -> bool:
        """True when the cell has caught up with the last spacing set (or stopped on an error)."""
        with self._cv:
            return self._solved == self._target or self.error is not None

    def wait_settled(self, timeout: float) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: self._solved == self._target or self.error is not None, timeout)

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        close = getattr(self.cell, "close", None)
        if callable(close):
            close()

    # -- the path ---------------------------------------------------------------------------------
    def _next(self, here: tuple[float, float], target: tuple[float, float]) -> tuple[float, float]:
        ddx, ddy = target[0] - here[0], target[1] - here[1]
        n = max(1, math.ceil(max(abs(ddx), abs(ddy)) / self.max_substep - 1e-9))
        return (target if n == 1 else (here[0] + ddx / n, here[1] + ddy / n))

    def _solve(self, size: tuple[float, float]) -> None:
        self.cell.set_size(size[0], size[1])
        forces = tuple(float(v) for v in self.cell.forces())
        lines = self.cell.centrelines()
        with self._cv:
            for i in range(2):
                dl = size[i] - self._solved[i]
                if abs(dl) > 1e-9:
                    k = (forces[i] - self._forces[i]) / dl
                    # a slipping contact can make the secant negative: the response is then the last good one
                    if 0 < k <= self.max_stiffness:
                        self._secants[i].append(k)
            self._solved = size
            self._forces = forces
            self._centrelines = lines
            self.solves += 1
            self._cv.notify_all()

    def _catch_up(self, target: tuple[float, float]) -> None:
        if self.error is not None:
            return
        here = self._solved
        while here != target:
            nxt = self._next(here, target)
            try:
                self._solve(nxt)
            except Exception as exc:  # the cell failed: keep the last state, say so, stop following
                log.error("DER cell failed at size (%.6g, %.6g) m: %s", nxt[0], nxt[1], exc)
                with self._cv:
                    self.error = exc
                    self._cv.notify_all()
                return
            here = nxt

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._stop or (self._solved != self._target and self.error is None))
                if self._stop:
                    return
                here, target = self._solved, self._target
            nxt = self._next(here, target)
            try:
                self._solve(nxt)
            except Exception as exc:
                log.error("DER cell failed at size (%.6g, %.6g) m: %s", nxt[0], nxt[1], exc)
                with self._cv:
                    self.error = exc
                    self._cv.notify_all()


# The clamped fabric's first state, as fractions of the stitch length (lx / l, ly / l), in order of
# preference: near the frictionless rest of the cell; the first one where the cell's initial curve
# interlocks is taken.
START_FRACTIONS = ((0.361, 0.206), (0.361, 0.19), (0.35, 0.18), (0.34, 0.17), (0.33, 0.16), (0.32, 0.15))


def der_fabric_from_profile(profile: Any, threaded: bool = True, cache: bool = True,
                            separate_process: bool = True) -> DerFabric:
    """The DER fabric of a profile: a :class:`knitrig.sim.cell.JerseyCell` of the profile's thread, N stitches.

    The cell starts relaxed (frictionless equilibrium, then friction anchored) at the first size of
    ``START_FRACTIONS`` that its initial curve fits; that relaxation takes a while, so the relaxed cell is kept in
    ``$KNITRIG_CACHE`` (default ``~/.cache/knitrig``), content-addressed on its parameters and the code
    (:func:`knitrig.sim.cell.cache.relaxed_cell`, shared with ``sim energy``, ``sim relax`` and the sweeps),
    and loaded from there next time.

    With ``separate_process`` (and ``threaded``) the cell is then solved in a :class:`CellProcess`.

    Raises
    ------
    ImportError
        ``knitrig.sim.cell`` is not available.
    """
    from knitrig.sim.cell.cache import cache_dir, cell_path, relaxed_cell
    from knitrig.sim.errors import SimConvergenceError, SimInputError

    th = profile.thread
    ell, d, E, mu = th.stitch_length_mm * 1e-3, th.diameter_mm * 1e-3, th.youngs_modulus_GPa * 1e9, th.mu
    say = logging.getLogger("knitrig.progress").info  # shown on stderr by the command line
    t0 = time.monotonic()
    # A size whose cell is cached is taken first (in START_FRACTIONS order): the sizes before it did not fit
    # when it was built, and trying them again costs tens of seconds on every command.
    def cached_at(fraction: tuple[float, float]) -> bool:
        return cell_path(fraction[0] * ell, fraction[1] * ell, stitch_length=ell, diameter=d,
                         youngs_modulus=E).is_file()

    hit = next((fr for fr in START_FRACTIONS if cached_at(fr)), None) if cache else None
    cached = hit is not None
    sizes = ([hit] if cached else []) + [fr for fr in START_FRACTIONS if fr != hit]
    if not cached:
        say("building the simulated fabric (a relaxed Jersey cell; first time only, then cached in %s; "
            "measured 85 s on a loaded 2-core Xeon @ 2.00GHz) ...", cache_dir() if cache else "memory")
    cell = None
    errors = []
    for fx_, fy_ in sizes:
        try:
            # the relaxed cell comes from the on-disk cache of knitrig.sim.cell.cache when it is there
            cell = relaxed_cell(fx_ * ell, fy_ * ell, mu=mu, cache=cache, stitch_length=ell, diameter=d,
                                youngs_modulus=E)
            break
        except (SimInputError, SimConvergenceError) as exc:  # does not fit or relax there: the next size
            errors.append(str(exc))
    if cell is None:
        raise SimConvergenceError(f"no starting size of the Jersey cell fits the thread (l = {ell * 1e3} mm, "
                                  f"d = {d * 1e3} mm): {errors[-1]}")
    say("simulated fabric %s in %.1f s", "read from the cache" if cached else "built", time.monotonic() - t0)
    lx0, ly0 = cell.lx, cell.ly
    if separate_process and threaded:
        say("starting the simulated fabric's solver process (loads the solver's compiled kernels) ...")
        t1 = time.monotonic()
        folder = Path(tempfile.mkdtemp(prefix="knitrig-cell-"))
        try:
            cell.save(folder / "cell.npz")
            cell = CellProcess(folder / "cell.npz")  # the child has loaded the file when this returns
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        say("solver process ready in %.1f s", time.monotonic() - t1)
    return DerFabric(cell, lx0, ly0, stitches=profile.sample.stitches, max_substep=0.005 * ell, threaded=threaded)


class CellProcess:
    """A Jersey cell solved in a process of its own, with the cell's methods forwarded over a pipe.

    A solve holds Python's interpreter lock for long stretches (numerical kernels, a first JIT compile);
    in a thread of the emulators' process that would freeze the emulated amplifier's stream and trip the
    drivers' staleness watchdogs.  In its own process it only costs a core.

    Parameters
    ----------
    path : path
        A cell saved with ``JerseyCell.save``; the child loads it.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._lock = threading.Lock()
        self._proc = subprocess.Popen([sys.executable, "-m", "knitrig.rig.emulators.der_fabric", str(path)],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        ok, value = self._receive()
        if not ok:
            self.close()
            raise value
        self.lx, self.ly = value

    def _receive(self) -> tuple[bool, Any]:
        assert self._proc.stdout is not None
        head = self._proc.stdout.read(8)
        if len(head) < 8:
            raise RuntimeError(f"the DER cell process ended (exit status {self._proc.poll()})")
        return pickle.loads(self._proc.stdout.read(int.from_bytes(head, "little")))

    def _call(self, name: str, *args: Any) -> Any:
        with self._lock:
            assert self._proc.stdin is not None
            data = pickle.dumps((name, args))
            self._proc.stdin.write(len(data).to_bytes(8, "little") + data)
            self._proc.stdin.flush()
            ok, value = self._receive()
        if not ok:
            raise value
        return value

    def set_size(self, lx: float, ly: float) -> None:
        self._call("set_size", lx, ly)
        self.lx, self.ly = lx, ly

    def forces(self) -> tuple[float, float]:
        return self._call("forces")

    def centrelines(self) -> Any:
        return self._call("centrelines")

    def save_state(self) -> Any:
        return self._call("save_state")

    def load_state(self, state: Any) -> None:
        self._call("load_state", state)

    def close(self) -> None:
        if self._proc.poll() is None:
            try:
                self._call("close")
            except (OSError, RuntimeError, ValueError):
                pass
            try:
                self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        for stream in (self._proc.stdin, self._proc.stdout):
            if stream is not None:
                stream.close()


def _serve_cell(path: str) -> int:
    """The child's side of :class:`CellProcess`: load the cell, answer calls until ``close``.

    Ctrl-C at the terminal goes to the whole process group: the child ignores it (no traceback of its own,
    no answer cut in half) and is ended by its parent (``close``, or the end of its stdin when the parent dies).
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # a stray print must not end up in the answers

    def send(ok: bool, value: Any) -> None:
        try:
            data = pickle.dumps((ok, value))
        except Exception:  # an exception that does not pickle: its text does
            data = pickle.dumps((False, RuntimeError(f"{type(value).__name__}: {value}")))
        out.write(len(data).to_bytes(8, "little") + data)
        out.flush()

    try:
        try:
            from knitrig.sim.cell import JerseyCell
        except ImportError:
            from knitrig.sim.cell.cell import JerseyCell
        cell = JerseyCell.load(path)
    except Exception as exc:
        send(False, RuntimeError(f"DER cell process: cannot load {path}: {type(exc).__name__}: {exc}"))
        return 1
    send(True, (cell.lx, cell.ly))
    while True:
        head = inp.read(8)
        if len(head) < 8:
            return 0
        name, args = pickle.loads(inp.read(int.from_bytes(head, "little")))
        if name == "close":
            send(True, None)
            return 0
        try:
            value = getattr(cell, name)(*args)
            send(True, None if name in ("set_size", "load_state") else value)
        except Exception as exc:  # the parent decides what a failed solve means
            send(False, exc)


if __name__ == "__main__":
    sys.exit(_serve_cell(sys.argv[1]))
