"""Initial centre line of the Jersey stitch: one period of an interlocked-loop curve.

The yarn of one row, over one stitch (``u`` in [0, 2 pi], ``x(2 pi) = x(0) + lx``)::

    x(u) = lx u / (2 pi) + a sin 2u - lx / 2
    y(u) = b (cos u + e cos 2u)
    z(u) = -c (cos 2u - k cos u)

``u = 0`` is the head (top of the loop, on the left cell boundary ``x = -lx/2``, where dy/ds = 0), ``u = pi``
the sinker (bottom).  ``a`` (the loop's bulge) and ``e`` (the neck low, near the sinker) are shape
constants; ``b`` is set so that the curve has the stitch length ``l``; ``c`` and ``k`` so that the heads
pass behind the legs of the row above and the legs' feet behind the heads, with the threads at least
``d`` apart where they cross in projection.  The rows are images of each other by ``ly e_y``: the head of one row is
interlocked with the legs of the next (the Jersey topology: each loop pulled through the one below).
"""

from __future__ import annotations

import numpy as np

from knitrig.sim.cache_location import cached_njit
from knitrig.sim.der.assembly_kernels import compiled_default
from knitrig.sim.errors import SimInputError

njit = cached_njit()


class CurveDoesNotFit(SimInputError):
    """No interlocked initial curve of the stitch length fits the cell (a property of the size and the thread)."""

BULGE = 0.12  # a / lx
NECK = 0.5  # e


def jersey_curve(u: np.ndarray, lx: float, b: float, c: float, k: float = 0.0) -> np.ndarray:
    """Points (m, 3) [m] of the curve at parameters ``u``."""
    a = BULGE * lx
    x = lx * u / (2 * np.pi) + a * np.sin(2 * u) - 0.5 * lx
    y = b * (np.cos(u) + NECK * np.cos(2 * u))
    z = -c * (np.cos(2 * u) - k * np.cos(u))
    return np.stack([x, y, z], axis=-1)


def _length(lx: float, b: float, c: float, k: float, m: int = 4001) -> float:
    u = np.linspace(0.0, 2 * np.pi, m)
    return float(np.linalg.norm(np.diff(jersey_curve(u, lx, b, c, k), axis=0), axis=1).sum())


def _crossings(p0, p1, shifts):
    """The loop form of :func:`_crossing_gaps` (same arithmetic, same order: shift, then i, then j)."""
    m = p0.shape[0]
    out = np.empty(shifts.shape[0] * m * m)
    count = 0
    for h in range(shifts.shape[0]):
        for i in range(m):
            d1x = p1[i, 0] - p0[i, 0]
            d1y = p1[i, 1] - p0[i, 1]
            for j in range(m):
                q0x, q0y, q0z = p0[j, 0] + shifts[h, 0], p0[j, 1] + shifts[h, 1], p0[j, 2] + shifts[h, 2]
                q1x, q1y, q1z = p1[j, 0] + shifts[h, 0], p1[j, 1] + shifts[h, 1], p1[j, 2] + shifts[h, 2]
                d2x, d2y = q1x - q0x, q1y - q0y
                rx, ry = q0x - p0[i, 0], q0y - p0[i, 1]
                den = d1x * d2y - d1y * d2x
                if den == 0.0:
                    continue  # numpy's 0/0 or x/0: NaN or inf, never inside [0, 1)
                s = (rx * d2y - ry * d2x) / den
                t = (rx * d1y - ry * d1x) / den
                if s >= 0 and s < 1 and t >= 0 and t < 1:
                    za = p0[i, 2] + s * (p1[i, 2] - p0[i, 2])
                    zb = q0z + t * (q1z - q0z)
                    out[count] = abs(za - zb)
                    count += 1
    return out[:count]


_crossings_kernel = njit(_crossings) if njit is not None else None


def _crossing_gaps(lx: float, ly: float, b: float, c: float, k: float, m: int = 300) -> np.ndarray:
    """Vertical separations |dz| [m] where the curve crosses its image by ly e_y (in the xy projection).

    A numba loop (:func:`_crossings`) unless ``$KNITRIG_KERNELS`` is "numpy"; the same values in the same order.
    """
    u = np.linspace(0.0, 2 * np.pi, m + 1)
    p = jersey_curve(u, lx, b, c, k)
    p0, p1 = p[:-1], p[1:]
    if _crossings_kernel is not None and compiled_default():
        shifts = np.array([[sx * lx, ly, 0.0] for sx in (-1, 0, 1)])
        return _crossings_kernel(np.ascontiguousarray(p0), np.ascontiguousarray(p1), shifts)
    gaps = []
    for sx in (-1, 0, 1):
        shift = np.array([sx * lx, ly, 0.0])
        q0, q1 = p0 + shift, p1 + shift
        d1 = (p1 - p0)[:, None, :2]
        d2 = (q1 - q0)[None, :, :2]
        r = q0[None, :, :2] - p0[:, None, :2]
        den = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (r[..., 0] * d2[..., 1] - r[..., 1] * d2[..., 0]) / den
            t = (r[..., 0] * d1[..., 1] - r[..., 1] * d1[..., 0]) / den
        i, j = np.nonzero((s >= 0) & (s < 1) & (t >= 0) & (t < 1))
        za = p0[i, 2] + s[i, j] * (p1[i, 2] - p0[i, 2])
        zb = q0[j, 2] + t[i, j] * (q1[j, 2] - q0[j, 2])
        gaps.extend(np.abs(za - zb))
    return np.array(gaps)


def _solve_b(lx: float, c: float, k: float, stitch_length: float) -> float:
    lo, hi = 1e-3 * stitch_length, 2 * stitch_length
    if _length(lx, lo, c, k) > stitch_length or _length(lx, hi, c, k) < stitch_length:
        raise CurveDoesNotFit(
            f"cell size lx={lx * 1e3:.3f} mm: a stitch of length {stitch_length * 1e3:.3f} mm cannot span it "
            "as interlocked loops; use lx between about 0.2 and 0.45 of the stitch length"
        )
    from scipy.optimize import brentq  # here: importing scipy.optimize costs a cached cell's start ~0.2 s

    return brentq(lambda bb: _length(lx, bb, c, k) - stitch_length, lo, hi, xtol=1e-12)


def jersey_parameters(lx: float, ly: float, stitch_length: float, diameter: float
                      ) -> tuple[float, float, float]:
    """``(b, c, k)`` of the initial curve for a cell ``lx`` x ``ly`` [m] and the given thread.

    Raises
    ------
    CurveDoesNotFit
        When no interlocked curve of that length fits the cell (a SimInputError).
    """
    best = None
    for k in np.linspace(0.0, 1.0, 11):
        b = _solve_b(lx, diameter, k, stitch_length)
        gaps = _crossing_gaps(lx, ly, b, diameter, k)
        if gaps.size and (best is None or gaps.min() > best[0]):
            best = (gaps.min(), k)
    if best is None or best[0] <= 0.05 * diameter:
        raise CurveDoesNotFit(
            f"cell size ly={ly * 1e3:.3f} mm: the loops of successive rows do not interlock at lx="
            f"{lx * 1e3:.3f} mm; use a smaller ly (about 0.15-0.25 of the stitch length)"
        )
    k = float(best[1])
    c = diameter * 1.1 * diameter / best[0]
    for _ in range(10):
        b = _solve_b(lx, c, k, stitch_length)
        gaps = _crossing_gaps(lx, ly, b, c, k)
        if gaps.size == 0:
            raise CurveDoesNotFit(
                f"cell size ly={ly * 1e3:.3f} mm: the loops of successive rows do not interlock at lx="
                f"{lx * 1e3:.3f} mm; use a smaller ly (about 0.15-0.25 of the stitch length)"
            )
        if gaps.min() >= 1.05 * diameter:
            return b, c, k
        c *= 1.1 * diameter / gaps.min()
    raise CurveDoesNotFit(f"cell {lx * 1e3:.3f} x {ly * 1e3:.3f} mm: no initial curve keeps the threads apart")


def jersey_nodes(lx: float, ly: float, stitch_length: float, diameter: float, n_edges: int) -> np.ndarray:
    """Nodes (n_edges + 2, 3) [m] of one stitch at equal arc length, with two closing images.

    Node ``n_edges`` is node 0 shifted by ``lx e_x`` and node ``n_edges + 1`` is node 1 shifted by it: the
    ghosts that carry the periodicity (bending and twist continuous across the seam).  Node 0 is the head
    apex; the nodes are symmetric about it (``x -> -x``), so the reference frames close up without
    holonomy.
    """
    if n_edges < 16 or n_edges % 4:
        raise SimInputError(f"n_edges={n_edges}: need a multiple of 4, at least 16 (4 per quarter stitch)")
    b, c, k = jersey_parameters(lx, ly, stitch_length, diameter)
    u = np.linspace(0.0, 2 * np.pi, 20001)

    def polyline(bb: float) -> np.ndarray:
        p = jersey_curve(u, lx, bb, c, k)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        ut = np.interp(np.linspace(0.0, s[-1], n_edges + 1), s, u)
        return jersey_curve(ut, lx, bb, c, k)

    def excess(bb: float) -> float:
        return float(np.linalg.norm(np.diff(polyline(bb), axis=0), axis=1).sum()) - stitch_length

    # The polyline (not the smooth curve) has the stitch length, so the rod starts unstretched.
    from scipy.optimize import brentq

    b = brentq(excess, 0.9 * b, 1.2 * b, xtol=1e-13)
    nodes = polyline(b)
    nodes[-1] = nodes[0] + np.array([lx, 0.0, 0.0])
    return np.vstack([nodes, nodes[1] + np.array([lx, 0.0, 0.0])])
