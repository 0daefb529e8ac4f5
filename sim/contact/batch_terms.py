"""The compiled path of :mod:`knitrig.sim.contact.terms`: all pairs of a configuration in one kernel call.

:class:`knitrig.sim.contact.terms.ContactGeometry`, :class:`~knitrig.sim.contact.terms.NormalContact` and
:class:`~knitrig.sim.contact.terms.CoulombFriction` call these when their geometry is ``compiled`` (the
default with numba; ``ContactGeometry(..., compiled=False)`` or ``$KNITRIG_KERNELS=numpy`` selects their
per-pair numpy reference).  The pairs' data structures (:class:`PairGeometry`, the friction state) are the
same on both paths; only the arithmetic moves into :mod:`knitrig.sim.contact.pair_kernels`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from knitrig.sim.cache_location import cached_njit
from knitrig.sim.contact.broad_phase import image_shifts
from knitrig.sim.contact.candidate_arrays import candidate_arrays, excluded_mask, listed_pairs, segment_table
from knitrig.sim.contact.closest_points import ClosestPoints, closest_distances
from knitrig.sim.contact.pair_kernels import (
    closest_points_gathered,
    distance_derivatives_gathered,
    friction_local,
    normal_local,
    scatter_gradient,
    scatter_hessian,
)


@dataclass
class ActiveBatch:
    """The kept, overlapping pairs of one configuration as arrays (in the order of the geometry's dict)."""

    dofs: np.ndarray  # (n, 12)
    gap: np.ndarray  # (n,) [m]
    grad: np.ndarray  # (n, 12)
    hess: np.ndarray  # (n, 12, 12) [1/m]


# Up to this many segment images (segments x 3^lattice vectors) the broad phase checks every pair in one compiled
# pass (candidate_arrays.listed_pairs); beyond, a k-d tree finds the candidates.
DIRECT_PAIRS = 2000

# Pair codes: one int64 per (a, b, shift) key, ordered as the keys; shifts must lie in (-CODE_BASE / 2, CODE_BASE / 2).
CODE_BASE = 1024


def pair_codes(a: np.ndarray, b: np.ndarray, shift: np.ndarray, m: int) -> np.ndarray:
    """Integer codes (n,) of the pair keys ``(a, b, shift)`` of a set of ``m`` segments (as :func:`_duplicates`)."""
    codes = np.asarray(a, dtype=np.int64) * m + np.asarray(b, dtype=np.int64)
    for i in range(shift.shape[1]):
        codes = codes * CODE_BASE + (shift[:, i].astype(np.int64) + CODE_BASE // 2)
    return codes


@dataclass
class CandidateList:
    """The broad-phase list of :meth:`ContactGeometry._candidates` on the compiled path, as arrays.

    Pair ``i`` is segment ``ia[i]`` against segment ``ib[i]`` in image ``shifts[i]`` (translated by ``sv[i]``
    [m]); ``dofs[i]`` are the DOFs of its four endpoints, ``ra[i]``, ``rb[i]`` the two radii [m], ``codes[i]`` its
    key.
    """

    ia: np.ndarray
    ib: np.ndarray
    shifts: np.ndarray
    sv: np.ndarray
    dofs: np.ndarray
    ra: np.ndarray
    rb: np.ndarray
    codes: np.ndarray

    def key(self, i: int) -> tuple[int, int, tuple[int, ...]]:
        return int(self.ia[i]), int(self.ib[i]), tuple(int(v) for v in self.shifts[i])


def pair_dofs(seg, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """DOF indices (n, 12) of ``[p0, p1, q0, q1]`` of the segment pairs (ia, ib)."""
    return np.concatenate([seg.dofs0[ia], seg.dofs1[ia], seg.dofs0[ib], seg.dofs1[ib]], axis=1)


def candidate_list(geometry, p0: np.ndarray, p1: np.ndarray, reach: float) -> CandidateList:
    """The broad-phase list of ContactGeometry._candidates, from arrays.

    Pairs of thread neighbours are dropped, then those farther apart than ``reach - 2 rmax`` (the screen by
    the true segment distance of the list form).  The screen is what fixes the list: a pair can reach the
    midpoints' bound of the tree query only at the screen's edge (collinear segments of the longest length end
    to end), where the two forms may differ by that pair; either list holds every pair that can come within
    the cutoff before it is rebuilt, and the pairs near the cutoff come out the same, in the same order.
    """
    seg = geometry.segments
    lattice = geometry.lattice
    screen = geometry.cutoff + 2.0 * geometry.margin
    if listed_pairs is not None and len(seg) * 3 ** len(lattice) <= DIRECT_PAIRS:
        table = getattr(geometry, "_segment_table", None)
        if table is None or table[0] is not seg or table[1] != len(lattice):
            table = geometry._segment_table = (seg, len(lattice), *segment_table(seg, len(lattice)))
        images = image_shifts(len(lattice))
        table_shifts = np.array(images, dtype=np.int64).reshape(len(images), len(lattice))
        vecs = table_shifts.astype(float) @ lattice if len(lattice) else np.zeros((1, 3))
        half = 0.5 * np.linalg.norm(p1 - p0, axis=1)
        radius = 2.0 * float(half.max(initial=0.0)) + reach
        zero = (len(table_shifts) - 1) // 2 if len(lattice) else 0
        ia, ib, img = listed_pairs(np.ascontiguousarray(p0), np.ascontiguousarray(p1), np.ascontiguousarray(vecs),
                                   table_shifts, zero, radius, *table[2:], int(seg.exclude), seg.radius, screen)
        shifts, sv = table_shifts[img], vecs[img].reshape(-1, 3)
    else:
        ia, ib, shifts = candidate_arrays(p0, p1, lattice, reach)
        keep = ~excluded_mask(seg, ia, ib, shifts)
        ia, ib, shifts = ia[keep], ib[keep], shifts[keep]
        sv = shifts.astype(float) @ lattice if len(lattice) else np.zeros((len(ia), 3))
        sv = sv.reshape(-1, 3)
        if len(ia):
            dist = closest_distances(p0[ia], p1[ia], p0[ib] + sv, p1[ib] + sv)
            near = dist - seg.radius[ia] - seg.radius[ib] < screen
            ia, ib, sv, shifts = ia[near], ib[near], sv[near], shifts[near]
    shifts = shifts.reshape(len(ia), len(lattice))  # images in {-1, 0, 1}: within the pair codes' range
    return CandidateList(ia, ib, shifts, np.ascontiguousarray(sv), pair_dofs(seg, ia, ib),
                         seg.radius[ia], seg.radius[ib], pair_codes(ia, ib, shifts, len(seg)))


@dataclass
class PairArrays:
    """The candidate pairs of one configuration whose gap is below the cutoff (compiled path), list order.

    ``rows`` index the :class:`CandidateList`; ``s, t, free, w, dist`` are their closest points, ``gap`` [m]
    the distance less the radii, ``kept`` False for a duplicate (after the held counted set), ``active`` the
    positions (into ``rows``) of the kept, overlapping pairs.  The derivatives of the active pairs
    (:meth:`ContactGeometry.active_batch`) and the dict of :class:`PairGeometry` are made on demand: the line
    search needs only the gaps.
    """

    cands: CandidateList
    rows: np.ndarray
    s: np.ndarray
    t: np.ndarray
    free: np.ndarray
    w: np.ndarray
    dist: np.ndarray
    gap: np.ndarray
    kept: np.ndarray | None = None
    active: np.ndarray | None = None
    batch: ActiveBatch | None = None
    pairs: dict | None = None
    energy_memo: tuple | None = None

    @property
    def codes(self) -> np.ndarray:
        return self.cands.codes[self.rows]


def near_pairs(x: np.ndarray, cands: CandidateList, cutoff: float) -> PairArrays:
    """Closest points of every listed pair in configuration ``x``; those with a gap below ``cutoff`` [m]."""
    s, t, free, w, dist = closest_points_gathered(np.ascontiguousarray(x, dtype=float), cands.dofs, cands.sv)
    gap = dist - cands.ra - cands.rb  # in this order: the gaps of the reference path, bit for bit
    rows = np.flatnonzero(gap < cutoff)
    return PairArrays(cands, rows, s[rows], t[rows], free[rows], w[rows], dist[rows], gap[rows])


def active_batch(x: np.ndarray, arr: PairArrays) -> ActiveBatch:
    """Closest points, distance gradient and Hessian of the active pairs of ``arr`` in configuration ``x``."""
    rows = arr.rows[arr.active]
    cands = arr.cands
    dofs = cands.dofs[rows]
    if not len(rows):
        return ActiveBatch(dofs, np.zeros(0), np.zeros((0, 12)), np.zeros((0, 12, 12)))
    _, _, _, _, dist, grad, hess = distance_derivatives_gathered(np.ascontiguousarray(x, dtype=float), dofs,
                                                                 cands.sv[rows])
    return ActiveBatch(dofs, dist - cands.ra[rows] - cands.rb[rows], grad, hess)


def pair_dict(x: np.ndarray, arr: PairArrays, batch: ActiveBatch) -> dict:
    """The pairs of ``arr`` as :class:`PairGeometry` keyed ``(a, b, shift)``, with the derivatives of ``batch``
    on the active ones (the form of the numpy reference path)."""
    from knitrig.sim.contact.terms import PairGeometry

    cands = arr.cands
    out = {}
    position = {int(k): i for i, k in enumerate(arr.active.tolist())}
    rows = zip(arr.rows.tolist(), arr.s.tolist(), arr.t.tolist(), arr.free.tolist(), arr.dist.tolist(),
               arr.gap.tolist(), arr.kept.tolist(), strict=True)
    for k, (row, sk, tk, fk, dk, gk, kept) in enumerate(rows):
        key = cands.key(row)
        pg = PairGeometry(key, cands.dofs[row], cands.sv[row], ClosestPoints(sk, tk, fk[0], fk[1], arr.w[k], dk),
                          gk, kept=kept)
        i = position.get(k)
        if i is not None:
            pg.grad, pg.hess = batch.grad[i], batch.hess[i]
        out[key] = pg
    return out


def neighbour_table(seg) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`SegmentSet.neighbour` of every segment and step as arrays: ``nb[a, 0 | 1]`` the segment before /
    after ``a`` (-1 past a free end) and ``inc[a, 0 | 1]`` the lattice shift that step adds (a periodic seam)."""
    m = len(seg)
    dim = len(next(iter(seg.periodic_rods.values()), ()))
    nb = np.full((m, 2), -1, dtype=np.int64)
    inc = np.zeros((m, 2, dim), dtype=np.int64)
    for a in range(m):
        for col, step in enumerate((-1, 1)):
            r = seg.neighbour(a, step, (0,) * dim)
            if r is not None:
                nb[a, col] = r[0]
                inc[a, col] = r[1]
    return nb, inc


def _duplicates(a, b, shift, s, t, nb, inc, m):
    """The rule of ``ContactGeometry._mark_duplicates`` on arrays (pairs in dict order): True where marked."""
    n, dim = shift.shape
    big = CODE_BASE
    codes = np.empty(n, dtype=np.int64)
    for k in range(n):
        c = a[k] * m + b[k]
        for i in range(dim):
            c = c * big + (shift[k, i] + big // 2)
        codes[k] = c
    order = np.argsort(codes)
    sorted_codes = codes[order]
    marked = np.zeros(n, dtype=np.bool_)
    osh = np.empty(dim, dtype=np.int64)
    for k in range(n):
        for side in range(2):
            par = s[k] if side == 0 else t[k]
            if 0.0 < par < 1.0:
                continue
            col = 1 if par >= 1.0 else 0
            step = 1 if col == 1 else -1
            if side == 0:
                oa, ob = nb[a[k], col], b[k]
                for i in range(dim):
                    osh[i] = shift[k, i] - inc[a[k], col, i]
            else:
                oa, ob = a[k], nb[b[k], col]
                for i in range(dim):
                    osh[i] = shift[k, i] + inc[b[k], col, i]
            if oa < 0 or ob < 0:
                continue
            # canonical(): listed as is when a < b, or a == b with the shift lexicographically > 0.
            positive = False
            for i in range(dim):
                if osh[i] != 0:
                    positive = osh[i] > 0
                    break
            swapped = not (oa < ob or (oa == ob and positive))
            if swapped:
                oa, ob = ob, oa
                for i in range(dim):
                    osh[i] = -osh[i]
            c = oa * m + ob
            for i in range(dim):
                c = c * big + (osh[i] + big // 2)
            pos = np.searchsorted(sorted_codes, c)
            if pos >= n or sorted_codes[pos] != c:
                continue
            other = order[pos]
            own_first = (side == 0) != swapped
            opar = s[other] if own_first else t[other]
            if (0.0 < opar < 1.0) or step < 0:
                marked[k] = True
                break
    return marked


_duplicates_kernel = cached_njit()(_duplicates) if cached_njit() is not None else None


def duplicate_marks(geometry, arr: PairArrays) -> np.ndarray:
    """Which pairs of ``arr`` :meth:`ContactGeometry._mark_duplicates` marks as duplicates (True), with the
    numba loop :func:`_duplicates`."""
    seg = geometry.segments
    table = getattr(geometry, "_neighbour_table", None)
    if table is None or table[0] is not seg:
        table = geometry._neighbour_table = (seg, *neighbour_table(seg))
    _, nb, inc = table
    n = len(arr.rows)
    dim = len(geometry.lattice)
    if n == 0:
        return np.zeros(0, dtype=bool)
    if inc.shape[2] != dim:
        inc = np.zeros((len(seg), 2, dim), dtype=np.int64)
    cands = arr.cands
    return _duplicates_kernel(cands.ia[arr.rows], cands.ib[arr.rows], cands.shifts[arr.rows], arr.s, arr.t, nb, inc,
                              len(seg))


class NormalBatch:
    """Penalty energy, gradient and Hessian of a batch of active pairs; the sums over the DOFs on demand.

    The line search asks for the energy many times per Hessian: the local terms come from one kernel call,
    and the gradient vector and the sparse Hessian are assembled only when asked for.
    """

    def __init__(self, batch: ActiveBatch, stiffness: float, ndof: int) -> None:
        self.batch, self.stiffness, self.ndof = batch, float(stiffness), int(ndof)
        energy, self._g, self._h = normal_local(batch.gap, batch.grad, batch.hess, self.stiffness)
        self.energy = float(energy)
        self._gradient = self._hessian = None

    def gradient(self) -> np.ndarray:
        """dE/dx [N] (a fresh copy)."""
        if self._gradient is None:
            self._gradient = scatter_gradient(self.ndof, self.batch.dofs, self._g)
        return self._gradient.copy()

    def hessian(self) -> sp.csr_matrix:
        """d2E/dx2 [N/m] (a fresh copy)."""
        if self._hessian is None:
            self._hessian = scatter_hessian(self.ndof, self.batch.dofs, self._h)
        return self._hessian.copy()

    def hessian_entries(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`hessian` as unsummed COO entries ``(rows, cols, values)`` (fresh arrays)."""
        dofs = self.batch.dofs
        return (np.repeat(dofs, 12, axis=1).ravel(), np.tile(dofs, (1, 12)).ravel(),
                np.array(self._h, dtype=float).ravel())


def _spring_arrays(friction):
    """The springs that carry a force, as the arrays of :func:`friction_local` (None when there are none);
    kept while the state, mu and the lattice stay the same (the line search asks many times per increment)."""
    geo = friction.geometry
    memo = getattr(friction, "_spring_memo", None)
    if (memo is not None and memo[0] is friction.state and memo[1] == len(friction.state) and memo[2] == friction.mu
            and np.array_equal(memo[3], geo.lattice)):
        return memo[4]
    items = [] if friction.mu == 0.0 else [(key, st) for key, st in friction.state.items() if st.N > 0.0]
    arrays = None
    if items:
        ia = np.array([key[0] for key, _ in items])
        ib = np.array([key[1] for key, _ in items])
        dofs = pair_dofs(geo.segments, ia, ib)
        if len(geo.lattice):
            shifts = np.array([key[2] for key, _ in items], dtype=float).reshape(len(items), len(geo.lattice))
            sv = shifts @ geo.lattice
        else:
            sv = np.zeros((len(items), 3))
        arrays = (dofs, np.ascontiguousarray(sv), np.array([st.s for _, st in items], dtype=float),
                  np.array([st.t for _, st in items], dtype=float), np.array([st.c0 for _, st in items], dtype=float),
                  np.array([st.u0 for _, st in items], dtype=float), np.array([st.n for _, st in items], dtype=float),
                  np.array([st.N for _, st in items], dtype=float))
    friction._spring_memo = (friction.state, len(friction.state), friction.mu, geo.lattice.copy(), arrays)
    return arrays


def friction_terms(friction, x: np.ndarray, order: int):
    """Friction potential [J], gradient [N] (order >= 1) and consistent tangent [N/m] (order >= 2)."""
    ndof = friction.ndof
    arrays = _spring_arrays(friction)
    if arrays is None:
        return 0.0, np.zeros(ndof) if order >= 1 else None, sp.csr_matrix((ndof, ndof)) if order >= 2 else None
    dofs = arrays[0]
    psi, g, h = friction_local(np.ascontiguousarray(x, dtype=float), *arrays, float(friction.mu), float(friction.kt),
                               order)
    grad = scatter_gradient(ndof, dofs, g) if order >= 1 else None
    hess = scatter_hessian(ndof, dofs, h) if order >= 2 else None
    return float(psi), grad, hess
