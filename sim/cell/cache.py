"""The on-disk cache of initial relaxed Jersey cells, content-addressed on their parameters and the code.

Building a cell relaxes its initial curve without friction (proximal rounds, seconds to tens of seconds);
the result depends only on the cell's size, thread and discretisation and on the code that computes it, not
on ``mu`` (friction is off during it, and the springs are anchored afterwards at zero elongation).  So it is
computed once per (lx, ly, l, d, E, edges per stitch, contact parameters, code version) and kept in
``$KNITRIG_CACHE`` (default ``~/.cache/knitrig``) as ``jersey-cell-<hash>.npz`` (or, where the initial curve
does not fit the cell, ``jersey-cell-<hash>.unfit.txt`` with the error's message); ``sim energy``, ``sim
relax``, the sweeps' tasks and the mock rig's DER fabric all build their cells through :func:`relaxed_cell`.

The code version is a hash of the source of the packages that compute the state (``sim.cell``,
``sim.contact``, ``sim.der``), so a change of the model or of the solvers never reuses a stale state.
Files are written to a temporary name and renamed, so that concurrent processes (sweep workers, test
workers) never read half a file; two that miss at once both compute the same state, and one rename wins.
"""

from __future__ import annotations

import hashlib
import logging
import os
from functools import lru_cache
from pathlib import Path

from knitrig.sim.cache_location import cache_dir
from knitrig.sim.cell.cell import DIAMETER, MU, STITCH_LENGTH, YOUNGS_MODULUS, JerseyCell
from knitrig.sim.cell.geometry import CurveDoesNotFit

log = logging.getLogger(__name__)

# Bump when the meaning of a cached file changes in a way the source hash cannot see.
FORMAT = 1


# Modules of sim.cell that never touch a built cell's state: the protocols run on a cell (relaxation
# laws, the command line, the braid measurement).  Leaving them out of the hash keeps a change of a
# relaxation law from throwing away every cached cell (a cold 64-edge build costs about a minute here).
NOT_STATE = frozenset({"relaxation.py", "gain_law.py", "commands.py", "braid.py"})


@lru_cache(maxsize=1)
def code_version() -> str:
    """A hash of the source files of ``sim.cell`` (but :data:`NOT_STATE`), ``sim.contact`` and ``sim.der``
    (16 hex digits)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for package in ("cell", "contact", "der"):
        for path in sorted((root / package).glob("*.py")):
            if package == "cell" and path.name in NOT_STATE:
                continue
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cell_key(lx: float, ly: float, stitch_length: float = STITCH_LENGTH, diameter: float = DIAMETER,
             youngs_modulus: float = YOUNGS_MODULUS, n_edges: int = 64, contact_force: float = 0.8,
             overlap_fraction: float = 0.01, tangential_stiffness: float | None = None) -> str:
    """The cache key of the relaxed cell with these parameters (lengths in m, E in Pa, forces in N)."""
    params = (FORMAT, code_version(), round(float(lx), 12), round(float(ly), 12), round(float(stitch_length), 12),
              round(float(diameter), 12), round(float(youngs_modulus), 3), int(n_edges), round(float(contact_force), 9),
              round(float(overlap_fraction), 9),
              None if tangential_stiffness is None else round(float(tangential_stiffness), 6))
    return hashlib.sha256(repr(params).encode()).hexdigest()[:20]


def cell_path(lx: float, ly: float, **kwargs) -> Path:
    """The cache file of the relaxed cell with these parameters (those of :func:`cell_key`); beside it,
    :func:`unfit_path` records a size where the initial curve does not fit."""
    return cache_dir() / f"jersey-cell-{cell_key(lx, ly, **kwargs)}.npz"


def unfit_path(lx: float, ly: float, **kwargs) -> Path:
    """The cache's record that the initial curve does not fit these parameters (the refusal's message)."""
    return cell_path(lx, ly, **kwargs).with_suffix(".unfit.txt")


def relaxed_cell(lx: float, ly: float, mu: float = MU, cache: bool = True, **kwargs) -> JerseyCell:
    """``JerseyCell(lx, ly, mu=mu, **kwargs)`` (relaxed initial curve, friction springs anchored), from the
    on-disk cache when it holds that state, else computed and stored there.

    Parameters
    ----------
    lx, ly : float
        Cell size [m] where the initial curve is built and relaxed.
    mu : float
        Friction coefficient of the returned cell (not part of the key: the initial relaxation is frictionless).
    cache : bool
        Read and write the cache (``False``: always compute, as ``JerseyCell(...)``).
    **kwargs
        The other parameters of :class:`knitrig.sim.cell.cell.JerseyCell` (``stitch_length``, ``diameter``,
        ``youngs_modulus``, ``n_edges``, ``contact_force``, ``overlap_fraction``, ``tangential_stiffness``).

    Raises
    ------
    SimInputError, SimConvergenceError
        As ``JerseyCell(...)``: the initial curve does not fit at (lx, ly), or its relaxation fails.
    """
    if kwargs.get("relax", True) is False:
        return JerseyCell(lx, ly, mu=mu, **kwargs)
    kwargs.pop("relax", None)
    if not cache:
        return JerseyCell(lx, ly, mu=mu, **kwargs)
    path = cell_path(lx, ly, **kwargs)
    if path.is_file():
        try:
            cell = JerseyCell.load(path)
        except Exception as exc:  # noqa: BLE001 - a broken entry is recomputed, never fatal
            log.warning("cell cache %s unusable (%s); relaxing a new cell", path, exc)
        else:
            return _with_friction(cell, mu)
    # A size where the initial curve does not fit is remembered too: finding that out takes a cached start
    # (which tries the requested size first) ~0.3 s per size.
    unfit = unfit_path(lx, ly, **kwargs)
    if unfit.is_file():
        try:
            message = unfit.read_text(encoding="utf-8")
        except OSError:
            message = ""
        if message:
            raise CurveDoesNotFit(message)
    try:
        cell = JerseyCell(lx, ly, mu=0.0, **kwargs)
    except CurveDoesNotFit as exc:  # not a bad parameter: those are refused before any curve is tried
        _write_unfit(unfit, str(exc))
        raise
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        cell.save(tmp)
        os.replace(tmp, path)
        # Hand out the state as stored, like a hit: a save and load is exact (JerseyCell.load_state), and this
        # keeps it so should a field ever not be; a frictional relaxation's stick-slip end point follows even
        # an ulp (T_num by ~0.009 l, measured), so a result must not depend on whether the cache was warm.
        cell = JerseyCell.load(path)
    except OSError as exc:
        log.warning("cell cache %s not written (%s)", path, exc)
    return _with_friction(cell, mu)


def _write_unfit(path: Path, message: str) -> None:
    """Record that the initial curve does not fit these parameters (the error's message), atomically."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(message, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        log.warning("cell cache %s not written (%s)", path, exc)


def _with_friction(cell: JerseyCell, mu: float) -> JerseyCell:
    """The cell at friction ``mu`` with its springs anchored afresh at the present state, as the constructor
    leaves it (its work counters are those of the computation that made the state)."""
    cell.mu = mu
    cell.friction.state = {}
    cell.friction.commit(cell.x)
    return cell
