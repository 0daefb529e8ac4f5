"""The far end shared by one rig's emulators: one fabric, one clock, the stage position, the faults.

The stage emulator writes the spacings into the world as its axes move; the force-sensor emulators read
the fabric's forces; the camera emulator renders the fabric.  Emulators of one rig find their world by
name (``emu://grbl?world=mock`` and ``emu://hx711?world=mock`` share ``get_world("mock")``), so that the
drivers above cannot tell the mock rig from a real one.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class FabricModel(Protocol):
    """A fabric clamped between the rig's bars.  SI units: spacings in m, forces in N."""

    def set_spacing(self, dx: float, dy: float) -> None:
        """Drive the fabric quasi-statically to the spacings (dx, dy), m (history matters: keep it)."""

    def forces(self) -> tuple[float, float]:
        """Sensor totals (Fx, Fy), N, at the present spacing (tension positive)."""

    def periods(self) -> tuple[float, float]:
        """The true stitch periods (lx, ly), m, that a camera should measure."""


@dataclass
class ElasticFabric:
    """A frictionless, history-free fabric: per-row tension linear in the stitch strain, zero when slack.

    ``fx = k (lx - lx_rest)`` for ``lx > lx_rest`` (likewise y), ``Fx = N fx``, with ``lx = dx / N``.
    Enough to exercise the drivers; the DER-backed fabric of the mock rig replaces it for the science.

    Parameters
    ----------
    stitches : int
        N, the number of stitches between the bars along each axis.
    lx_rest, ly_rest : float
        Rest periods, m.
    stiffness : float
        k, N per m of period change, per row.
    """

    stitches: int = 50
    lx_rest: float = 3.4e-3
    ly_rest: float = 3.0e-3
    stiffness: float = 20.0
    _dx: float = field(default=0.0, init=False)
    _dy: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        self._dx = self.stitches * self.lx_rest
        self._dy = self.stitches * self.ly_rest

    def set_spacing(self, dx: float, dy: float) -> None:
        self._dx, self._dy = float(dx), float(dy)

    def forces(self) -> tuple[float, float]:
        lx, ly = self.periods()
        fx = self.stiffness * max(lx - self.lx_rest, 0.0)
        fy = self.stiffness * max(ly - self.ly_rest, 0.0)
        return self.stitches * fx, self.stitches * fy

    def periods(self) -> tuple[float, float]:
        return self._dx / self.stitches, self._dy / self.stitches


class FaultBoard:
    """Faults injected on demand, by name, with parameters; emulators ask ``active(name)`` as they run.

    Names used by the emulators (each emulator documents its own): ``no_reply``, ``garbled``,
    ``partial_line``, ``disconnect``, ``alarm``, ``error_reply``, ``saturate``, ``stale``, ``drop_frames``.
    """

    def __init__(self) -> None:
        self._faults: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()

    def inject(self, name: str, **params: Any) -> None:
        with self._lock:
            self._faults[name] = dict(params)

    def clear(self, name: str | None = None) -> None:
        with self._lock:
            if name is None:
                self._faults.clear()
            else:
                self._faults.pop(name, None)

    def active(self, name: str) -> dict[str, Any] | None:
        """The parameters of fault ``name`` if it is injected, else None."""
        with self._lock:
            params = self._faults.get(name)
            return None if params is None else dict(params)

    def take(self, name: str) -> dict[str, Any] | None:
        """Use fault ``name`` once: its parameters, or None if it is not injected.

        A fault injected with ``count=n`` fires n times in all, whichever emulators of the world use it
        (two meters on one world share the n), and is cleared by the use after its last; without
        ``count`` it fires until cleared.  Atomic, so concurrent emulators never over-use a count.
        """
        with self._lock:
            params = self._faults.get(name)
            if params is None:
                return None
            if "count" in params:
                left = int(params["count"])
                if left <= 0:
                    del self._faults[name]
                    return None
                if left == 1:
                    del self._faults[name]
                else:
                    self._faults[name] = {**params, "count": left - 1}
            return dict(params)


class World:
    """One rig's shared far end.

    Parameters
    ----------
    fabric : FabricModel
        What the bars stretch.
    time_scale : float
        Emulated seconds per real second (>1 makes moves and settling faster in tests).
    """

    def __init__(self, fabric: FabricModel | None = None, time_scale: float = 1.0) -> None:
        self.fabric: FabricModel = fabric if fabric is not None else ElasticFabric()
        self.time_scale = float(time_scale)
        self.faults = FaultBoard()
        self.lock = threading.RLock()
        self._t0 = time.monotonic()
        dx, dy = (p * getattr(self.fabric, "stitches", 50) for p in self.fabric.periods())
        self._spacing = (dx, dy)

    def now(self) -> float:
        """Emulated time since the world was made, s (scaled by ``time_scale``)."""
        return (time.monotonic() - self._t0) * self.time_scale

    def set_spacing(self, dx: float, dy: float) -> None:
        """Called by the stage emulator as its axes move (m)."""
        with self.lock:
            self._spacing = (float(dx), float(dy))
            self.fabric.set_spacing(dx, dy)

    def spacing(self) -> tuple[float, float]:
        with self.lock:
            return self._spacing

    def forces(self) -> tuple[float, float]:
        with self.lock:
            return self.fabric.forces()

    def periods(self) -> tuple[float, float]:
        with self.lock:
            return self.fabric.periods()


_WORLDS: dict[str, World] = {}
_WORLDS_LOCK = threading.Lock()


def get_world(name: str = "default") -> World:
    """The world registered under ``name``, made with an :class:`ElasticFabric` on first use."""
    with _WORLDS_LOCK:
        world = _WORLDS.get(name)
        if world is None:
            world = _WORLDS[name] = World()
        return world


def register_world(name: str, world: World) -> World:
    """Make ``world`` the one that ``emu://...?world=name`` URLs reach (replacing any earlier one)."""
    with _WORLDS_LOCK:
        _WORLDS[name] = world
    return world


def forget_world(name: str) -> None:
    with _WORLDS_LOCK:
        _WORLDS.pop(name, None)
