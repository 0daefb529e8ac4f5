"""The paper's braid measures (Figs. 4-5, Eqs. 3-7) from the contacts of a Jersey cell.

Thread (1) is the lower row's yarn and thread (2) the upper row's, where they meet in a braid; of the
two braids of a cell (mirror images of each other) the one on the left of the head, the paper's rod 1,
is measured.  In it the contacts form two clusters along thread (1), the points alpha (the upper one)
and beta.

- ``t_bar``: the braid direction, the normalised sum of the two threads' tangents (each oriented
  upwards, ``t . e_y > 0``) over the braid's contacts; ``tan_theta = t_bar_x / t_bar_y`` (the paper's
  ``t_bar . e_y = cos theta``, read as in ``knitrig.analysis.elastica``: tan theta = -(dx/dy) along strand 1, which
  runs downwards from 1b; positive when the left braid leans away from the head, as on the accessible
  branch of the curve).
- ``phi_xi``: the angle of the contact normal ``N_xi`` (on thread 1) in the plane normal to ``t_bar``,
  measured from ``v = t_bar x e_z`` towards ``e_z``.
- ``psi_xi``: the angle of the friction force on thread 1, ``T = cos psi t_bar + sin psi (t_bar x N)``.
- ``centreline_distance``: the distance between the two centre lines at O', the middle of the braid
  between alpha and beta, where the relative position of the threads (Fig. 4c) bulges out of the contact
  circle: the largest distance from thread (1) to thread (2) along thread (1) between the two contact
  points.
- ``f_c``: the resultant contact force on thread (1) in the braid [N].
- ``ratio_xi``: the tangential-to-normal force ratio ``|f_t| / f_n`` at each point; Eq. 6 assumes the friction
  fully mobilised (``ratio = mu``), which holds while the threads slide; a rest state reached after the
  cell size turned back (an overshoot of the relaxation) has unloaded springs, ``ratio < mu``.

Sign convention (checked by ``tests/sim/test_cell_paper.py``): with ``N = cos(phi) v + sin(phi) e_z'`` and
``T`` as above, ``t_bar x v = -e_z'``, so the two points' sum is the paper's Eq. 5 with ``n_bar = v`` and
``f_c . e_y = 0`` is exactly Eq. 6, ``tan(theta) = r cos(psi) / (cos(phi) + r sin(phi) sin(psi))``, for
``(phi, psi) = (phi_alpha, psi_alpha)`` or, equally, ``(-phi_alpha, -psi_alpha)`` (Eq. 6 is even in the pair)
with ``r`` the mobilised ratio.  :func:`paper_angles` returns the pair with ``phi > 0`` as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from knitrig.sim.contact.closest_points import closest_distances


@dataclass
class Braid:
    """Braid measures of one equilibrium (angles in rad, forces in N, lengths in m)."""

    t_bar: np.ndarray
    tan_theta: float
    phi_alpha: float
    phi_beta: float
    psi_alpha: float
    psi_beta: float
    normal_alpha: float
    normal_beta: float
    centreline_distance: float
    f_c: np.ndarray
    n_contacts: int
    ratio_alpha: float = float("nan")
    ratio_beta: float = float("nan")


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v * np.nan


def _nan_braid() -> Braid:
    nan = float("nan")
    return Braid(np.full(3, np.nan), nan, nan, nan, nan, nan, nan, nan, nan, np.full(3, np.nan), 0)


def braid_of(cell) -> Braid:
    """The braid measures of the cell's present state (NaN when the rows do not touch)."""
    x = cell.x
    geo = cell.geometry
    seg = geo.segments
    p0, p1 = seg.endpoints(x)
    apex_x = float(cell.yarn()[0, 0])
    items = []
    for rec in cell.contacts():
        a, b, shift = rec.key
        if shift[1] == 0:
            continue
        sv = geo.shift_vector(shift)
        if shift[1] > 0:  # a on the lower row
            s1, s2, pt1, pt2 = a, b, rec.point_a, rec.point_b - sv
            n1, ft1 = rec.normal, rec.tangential_force
            t2_shift = np.zeros(3)
            t2_origin = sv
        else:  # a on the upper row: thread 1 is the image b
            s1, s2, pt1, pt2 = b, a, rec.point_b - sv, rec.point_a - sv
            n1, ft1 = -rec.normal, -rec.tangential_force
            t2_shift = -sv
            t2_origin = -sv
        rel = (pt1[0] - apex_x + 0.5 * cell.lx) % cell.lx - 0.5 * cell.lx
        items.append({"seg1": s1, "seg2": s2, "p1": pt1, "p2": pt2, "rel": rel, "N": rec.normal_force,
                      "n": n1, "ft": ft1, "origin2": t2_origin, "shift2": t2_shift, "y": pt1[1]})
    left = [it for it in items if it["rel"] < 0]
    if not left:
        return _nan_braid()
    t_sum = np.zeros(3)
    for it in left:
        for s in (it["seg1"], it["seg2"]):
            t = _unit(p1[s] - p0[s])
            t_sum += t if t[1] >= 0 else -t
    t_bar = _unit(t_sum)
    tan_theta = float(t_bar[0] / t_bar[1])
    # Two contact points along thread 1 (cut at the largest gap in position along the braid).
    left.sort(key=lambda it: float(it["p1"] @ t_bar))
    pos = np.array([float(it["p1"] @ t_bar) for it in left])
    if len(left) >= 2:
        cut = int(np.argmax(np.diff(pos))) + 1
        groups = [left[:cut], left[cut:]]
    else:
        groups = [left, []]
    groups.sort(key=lambda g: -np.mean([it["y"] for it in g]) if g else np.inf)
    v = _unit(np.cross(t_bar, [0.0, 0.0, 1.0]))
    ez = _unit(np.array([0.0, 0.0, 1.0]) - t_bar[2] * t_bar)
    out = []
    for g in groups:
        if not g:
            out.append((float("nan"), float("nan"), 0.0, float("nan")))
            continue
        fn = sum(it["N"] for it in g)
        N = _unit(sum(it["N"] * it["n"] for it in g))
        ft = sum(it["ft"] for it in g)
        phi = float(np.arctan2(N @ ez, N @ v))
        if np.linalg.norm(ft) > 0:
            T = _unit(ft)
            psi = float(np.arctan2(T @ np.cross(t_bar, N), T @ t_bar))
        else:
            psi = float("nan")
        out.append((phi, psi, fn, float(np.linalg.norm(ft)) / fn if fn > 0 else float("nan")))
    f_c = sum(it["N"] * it["n"] + it["ft"] for it in left)
    return Braid(t_bar, tan_theta, out[0][0], out[1][0], out[0][1], out[1][1], out[0][2], out[1][2],
                 _distance_at_o_prime(cell, groups, t_bar, p0, p1), np.asarray(f_c, dtype=float), len(left),
                 out[0][3], out[1][3])


def paper_angles(phi_alpha: float, phi_beta: float, psi_alpha: float, psi_beta: float) -> tuple[float, float]:
    """The braid's ``(phi, psi)`` [rad] in the paper's convention: ``phi > 0``, ``psi`` in [0, 2 pi).

    The two points' angles are averaged as ``phi = (phi_alpha - phi_beta) / 2`` (the paper's
    ``phi_alpha = -phi_beta``) and likewise ``psi``; the pair is negated when ``phi < 0`` (Eq. 6 is even in
    ``(phi, psi)``, so that changes nothing but the labels).
    """
    phi = 0.5 * (phi_alpha - phi_beta)
    psi = float(np.angle(np.exp(1j * psi_alpha) + np.exp(-1j * psi_beta)))  # mean on the circle
    if phi < 0:
        phi, psi = -phi, -psi
    return float(phi), float(np.mod(psi, 2 * np.pi))


def _distance_at_o_prime(cell, groups, t_bar, p0, p1) -> float:
    """Largest centre-line distance between the contact points alpha and beta, along thread 1 [m]."""
    if not groups[0] or not groups[1]:
        return float("nan")
    seg = cell.geometry.segments

    def centre(g):
        w = np.array([it["N"] for it in g])
        return (w[:, None] * np.array([it["p1"] for it in g])).sum(axis=0) / w.sum()

    ca, cb = centre(groups[0]), centre(groups[1])
    lo, hi = sorted((float(ca @ t_bar), float(cb @ t_bar)))
    s1 = [int(it["seg1"]) for g in groups for it in g]
    s2 = sorted({int(it["seg2"]) for g in groups for it in g})
    if seg.rod[min(s1)] != seg.rod[max(s1)]:
        return float("nan")
    first, last = min(s1), max(s1)
    origin = groups[0][0]["origin2"]
    lo2, hi2 = max(0, min(s2) - 4), min(len(seg) - 1, max(s2) + 4)
    q0, q1 = p0[lo2:hi2 + 1] + origin, p1[lo2:hi2 + 1] + origin
    best = float("nan")
    for i in range(first, last + 1):
        for u in np.linspace(0.0, 1.0, 21):
            pt = p0[i] + u * (p1[i] - p0[i])
            if not lo <= float(pt @ t_bar) <= hi:
                continue
            rep = np.repeat(pt[None], len(q0), axis=0)
            dist = float(closest_distances(rep, rep, q0, q1).min())
            best = dist if not np.isfinite(best) else max(best, dist)
    return best


def tan_theta_at_contact_points(cell) -> float:
    """tan(theta) of the left braid from the paper's definition, t_bar ~ t1(s1) + t2(s2) at the contact points.

    Each thread's tangent is taken at the contact point (interpolated between the vertex tangents, so it is
    continuous along the yarn) and weighted by the normal force: a second measure beside :func:`braid_of`, which
    reads t_bar from the chords of the segments in contact (each pair counted once) and leans off the tangents
    where segments are long (64 edges per stitch: 0.722 against 0.772 at T_num(0.5)).

    Parameters
    ----------
    cell : JerseyCell
        A state with contacts between the rows.

    Returns
    -------
    float
        tan(theta) = t_bar_x / t_bar_y (dimensionless).
    """
    seg = cell.geometry.segments
    p0, p1 = seg.endpoints(cell.x)
    apex_x = float(cell.yarn()[0, 0])

    def unit(v):
        return v / np.linalg.norm(v)

    def tangent(i: int, q: np.ndarray) -> np.ndarray:
        d = p1[i] - p0[i]
        u = float(np.clip((q - p0[i]) @ d / (d @ d), 0.0, 1.0))
        ta = unit(unit(p1[i - 1] - p0[i - 1]) + unit(d))
        tb = unit(unit(d) + unit(p1[i + 1] - p0[i + 1]))
        t = unit((1 - u) * ta + u * tb)
        return t if t[1] >= 0 else -t

    t_sum = np.zeros(3)
    for rec in cell.contacts():
        a, b, shift = rec.key
        if shift[1] == 0:
            continue
        sv = cell.geometry.shift_vector(shift)
        pa, pb = rec.point_a, rec.point_b - sv
        (s1, q1), (s2, q2) = ((a, pa), (b, pb)) if shift[1] > 0 else ((b, pb), (a, pa))
        if (q1[0] - apex_x + 0.5 * cell.lx) % cell.lx - 0.5 * cell.lx >= 0:
            continue  # the right braid (the mirror image)
        t_sum += rec.normal_force * (tangent(s1, q1) + tangent(s2, q2))
    return float(t_sum[0] / t_sum[1])
