"""Contact and dry friction between rod segments, as Terms of the DER core's static solver.

``ContactGeometry`` holds the narrow phase of one configuration (closest points, distances and their
derivatives for every candidate pair), shared by the two terms:

- :class:`NormalContact`: the conservative cubic penalty on the gaps (``energy`` is a number);
- :class:`CoulombFriction`: Cundall-Strack elastic-plastic tangential springs with a return mapping to
  the Coulomb cone (``energy`` is None: friction is not conservative).

Duplicates: a contact sitting at a node shared by two segments of a thread would be counted by both
segments.  A pair whose closest point is at an end of a segment is dropped when the neighbouring segment
across that node reaches the same contact (its own closest point there is interior, or it is the one of
the two kept by index), so that each contact is counted once and the energy stays continuous as a contact
moves from one segment to the next.

That rule is not continuous everywhere: where a thread presses into the concave corner of another's
polyline, the pair across the corner node has two minima of its distance (one inside each segment)
that merge and split as the nodes move, and the pair at the node switches between dropped and counted
while it overlaps; the energy then jumps by its penalty and a Newton solve can stall on the edge of the
jump (seen with 128 edges per stitch: a jump of 3e-11 J blocked every line search at a residual of
0.5 mN).  :meth:`ContactGeometry.hold_counted` makes the counted set monotone within one solve: a pair
counted (kept and overlapping) at any configuration of the solve stays counted while it overlaps, so the
energy the solve minimises is continuous; the set is reset at the next solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from knitrig.sim.contact.batch_terms import (
    CODE_BASE,
    NormalBatch,
    PairArrays,
    active_batch,
    candidate_list,
    duplicate_marks,
    friction_terms,
    near_pairs,
    pair_codes,
    pair_dict,
)
from knitrig.sim.contact.broad_phase import candidate_pairs
from knitrig.sim.contact.closest_points import (
    ClosestPoints,
    closest_distances,
    closest_points,
    distance_derivatives,
    interpolation_matrix,
)
from knitrig.sim.contact.normal_law import CubicPenalty
from knitrig.sim.contact.pair_kernels import penalty_energy
from knitrig.sim.contact.segments import SegmentSet
from knitrig.sim.der.assembly_kernels import compiled_default, numba_available
from knitrig.sim.errors import SimInputError

PairKey = tuple[int, int, tuple[int, ...]]


_NO_ENTRIES = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))


@dataclass
class PairGeometry:
    """One candidate pair in one configuration."""

    key: PairKey
    dofs: np.ndarray  # (12,) dof indices of p0, p1, q0, q1
    shift_vec: np.ndarray  # (3,) translation of the second segment's image [m]
    cp: ClosestPoints
    gap: float  # D - (r_a + r_b) [m]
    grad: np.ndarray | None = None  # dD/dx (12,)
    hess: np.ndarray | None = None  # d2D/dx2 (12, 12)
    kept: bool = True


class ContactGeometry:
    """Broad and narrow phase for a set of segments, with periodic images.

    Parameters
    ----------
    segments : SegmentSet
    lattice : (k, 3) array_like
        Lattice vectors [m] of the periodic images (empty: none); change with :meth:`set_lattice`.
    cutoff : float
        Pairs with a gap below this [m] are examined in the narrow phase (and carry friction state).
    compiled : bool, optional
        Evaluate all pairs at once with the numba kernels of :mod:`knitrig.sim.contact.batch_terms` (for this
        geometry and the terms built on it; default: yes, unless numba is missing or ``$KNITRIG_KERNELS`` is
        "numpy"); False selects the per-pair numpy reference.
    """

    LISTS_KEPT = 3  # broad-phase lists kept, each for the nodes within a margin of where it was made

    def __init__(self, segments: SegmentSet, lattice=(), cutoff: float | None = None,
                 compiled: bool | None = None) -> None:
        self.compiled = compiled_default() if compiled is None else bool(compiled and numba_available())
        self._arrays: PairArrays | None = None
        self.segments = segments
        self.lattice = np.asarray(lattice, dtype=float).reshape(-1, 3)
        rmax = float(segments.radius.max(initial=0.0))
        self.cutoff = 2.0 * rmax if cutoff is None else float(cutoff)
        self._cache_x: np.ndarray | None = None
        self._cache_lattice: np.ndarray | None = None
        self._cache_path: bool | None = None  # which path (compiled or not) made the cached evaluation
        self._cache: dict[PairKey, PairGeometry] = {}  # the numpy path's; the compiled one keeps _arrays
        self.margin = 2.0 * rmax
        # (points, lattice, compiled, list), newest first; a list is the form of the path that made it
        self._lists: list[tuple[np.ndarray, np.ndarray, bool, object]] = []
        self.counted: set[PairKey] | None = None
        self._counted_codes: tuple[set, int, np.ndarray] | None = None

    def hold_counted(self, keys=()) -> None:
        """Start a solve: from now on, a pair once counted stays counted while it overlaps.

        ``keys`` seeds the set (to restore a saved state's).  :meth:`release_counted` goes back to the
        plain duplicate rule.
        """
        self.counted = {self._key(k) for k in keys}
        self._cache_x = None

    def release_counted(self) -> None:
        self.counted = None
        self._cache_x = None

    @staticmethod
    def _key(k) -> PairKey:
        if isinstance(k, tuple) and len(k) == 3 and isinstance(k[2], tuple):
            return k
        row = [int(v) for v in np.asarray(k).ravel()]
        return row[0], row[1], tuple(row[2:])

    def counted_array(self) -> np.ndarray:
        """The held set as rows ``(a, b, shift...)`` (for saving a state)."""
        rows = [(a, b, *shift) for a, b, shift in sorted(self.counted or ())]
        return np.array(rows, dtype=np.int64).reshape(len(rows), 2 + len(self.lattice))

    def set_lattice(self, lattice) -> None:
        """Change the lattice vectors [m] (the cell size), between solves."""
        self.lattice = np.asarray(lattice, dtype=float).reshape(-1, 3)
        self._cache_x = None

    def shift_vector(self, shift: tuple[int, ...]) -> np.ndarray:
        if not len(self.lattice):
            return np.zeros(3)
        return np.asarray(shift, dtype=float) @ self.lattice

    def pair(self, x: np.ndarray, key: PairKey, derivatives: bool) -> PairGeometry:
        """Geometry of one pair (not cached)."""
        a, b, shift = key
        seg = self.segments
        dofs = seg.pair_dofs(a, b)
        sv = self.shift_vector(shift)
        p0, p1, q0, q1 = x[dofs[0:3]], x[dofs[3:6]], x[dofs[6:9]] + sv, x[dofs[9:12]] + sv
        if derivatives:
            cp, grad, hess = distance_derivatives(p0, p1, q0, q1)
        else:
            cp, grad, hess = closest_points(p0, p1, q0, q1), None, None
        gap = cp.distance - seg.radius[a] - seg.radius[b]
        return PairGeometry(key, dofs, sv, cp, gap, grad, hess)

    def _cached(self, x: np.ndarray) -> bool:
        """Whether the last evaluation (on the present path: ``compiled`` may be switched) was at ``x``."""
        return (self._cache_x is not None and self._cache_path == self.compiled and self._cache_x.shape == x.shape
                and np.array_equal(self._cache_x, x) and np.array_equal(self._cache_lattice, self.lattice))

    def _remember(self, x: np.ndarray) -> None:
        self._cache_x = x.copy()
        self._cache_lattice = self.lattice.copy()
        self._cache_path = self.compiled

    def evaluate(self, x: np.ndarray) -> dict[PairKey, PairGeometry]:
        """All candidate pairs within the cutoff in configuration ``x``, duplicates marked ``kept=False``."""
        if self.compiled:
            arr = self.pair_arrays(x)
            if arr.pairs is None:
                arr.pairs = pair_dict(self._cache_x, arr, self.active_batch(x))
            return arr.pairs
        if self._cached(x):
            return self._cache
        seg = self.segments
        p0, p1 = seg.endpoints(x)
        out: dict[PairKey, PairGeometry] = {}
        cands, ia, ib, sv = self._candidates(p0, p1)
        if cands:
            dist = closest_distances(p0[ia], p1[ia], p0[ib] + sv, p1[ib] + sv)
            gaps = dist - seg.radius[ia] - seg.radius[ib]
            for idx in np.flatnonzero(gaps < self.cutoff):
                key = cands[idx]
                out[key] = self.pair(x, key, derivatives=False)
        self._mark_duplicates(out)
        if self.counted is not None:
            for key, pg in out.items():
                if key in self.counted:
                    pg.kept = True
                elif pg.kept and pg.gap < 0.0:
                    self.counted.add(key)
        for pg in out.values():
            if pg.kept and pg.gap < 0.0:
                full = self.pair(x, pg.key, derivatives=True)
                pg.cp, pg.grad, pg.hess = full.cp, full.grad, full.hess
        self._remember(x)
        self._cache = out
        return out

    def pair_arrays(self, x: np.ndarray) -> PairArrays:
        """The compiled path's evaluation of configuration ``x``: :meth:`evaluate` as arrays, without
        derivatives (:meth:`active_batch` adds them)."""
        if self._arrays is not None and self._cached(x):
            return self._arrays
        p0, p1 = self.segments.endpoints(x)
        arr = near_pairs(x, self._candidates(p0, p1), self.cutoff)
        kept = ~self._duplicate_marks(arr)
        if self.counted is not None:
            codes = arr.codes
            held = self._held_codes()
            pos = np.minimum(np.searchsorted(held, codes), max(len(held) - 1, 0))
            inset = held[pos] == codes if len(held) else np.zeros(len(codes), dtype=bool)
            kept |= inset
            for i in np.flatnonzero(kept & ~inset & (arr.gap < 0.0)).tolist():
                self.counted.add(arr.cands.key(int(arr.rows[i])))
        arr.kept = kept
        arr.active = np.flatnonzero(kept & (arr.gap < 0.0))
        self._arrays = arr
        self._remember(x)
        return arr

    def _duplicate_marks(self, arr: PairArrays) -> np.ndarray:
        """The duplicate rule on the compiled path (the numba form of :meth:`_mark_duplicates`)."""
        return duplicate_marks(self, arr)

    def _held_codes(self) -> np.ndarray:
        """The held counted set as sorted pair codes (recomputed when the set has changed)."""
        memo = self._counted_codes
        if memo is not None and memo[0] is self.counted and memo[1] == len(self.counted):
            return memo[2]
        keys = list(self.counted)
        dim = len(self.lattice)
        a = np.array([k[0] for k in keys], dtype=np.int64)
        b = np.array([k[1] for k in keys], dtype=np.int64)
        shift = np.array([k[2] for k in keys], dtype=np.int64).reshape(len(keys), dim)
        if len(keys) and dim and np.abs(shift).max() >= CODE_BASE // 2:
            raise SimInputError(f"held contact pair with image shift {np.abs(shift).max()}: beyond the pair codes")
        codes = np.sort(pair_codes(a, b, shift, len(self.segments)))
        self._counted_codes = (self.counted, len(self.counted), codes)
        return codes

    def active_batch(self, x: np.ndarray):
        """The kept, overlapping pairs of configuration ``x`` with their distance derivatives (compiled path)."""
        arr = self.pair_arrays(x)
        if arr.batch is None:
            arr.batch = active_batch(self._cache_x, arr)
        return arr.batch

    def _candidates(self, p0: np.ndarray, p1: np.ndarray):
        """The broad-phase list, kept while no node has moved as far as the margin since it was made.

        The list holds the pairs with a gap below ``cutoff + 2 margin``; two segments whose nodes have moved
        less than ``margin`` each come closer by less than ``2 margin``, so no pair outside the list can have
        come within the cutoff (a little less than the margin is allowed, for round-off).
        """
        seg = self.segments
        pts = np.concatenate([p0, p1])
        for i, (ref, lattice, compiled, listed) in enumerate(self._lists):
            if compiled == self.compiled and ref.shape == pts.shape and np.array_equal(lattice, self.lattice):
                d = pts - ref
                if float(np.einsum("ij,ij->i", d, d).max(initial=0.0)) < (0.99 * self.margin) ** 2:
                    if i:
                        self._lists.insert(0, self._lists.pop(i))
                    return listed
        reach = self.cutoff + 2.0 * float(seg.radius.max(initial=0.0)) + 2.0 * self.margin
        if self.compiled:  # a CandidateList
            return self._keep_list(pts, candidate_list(self, p0, p1, reach))
        cands = candidate_pairs(p0, p1, self.lattice, reach)
        if cands:
            ia = np.array([c[0] for c in cands])
            ib = np.array([c[1] for c in cands])
            same = np.flatnonzero(seg.rod[ia] == seg.rod[ib])
            drop = {int(i) for i in same if seg.excluded(*cands[i])}
            keep = np.array([i not in drop for i in range(len(cands))], dtype=bool)
            cands = [c for c, k in zip(cands, keep, strict=True) if k]
            ia, ib = ia[keep], ib[keep]
            table = {sh: self.shift_vector(sh) for sh in {c[2] for c in cands}}
            sv = np.array([table[c[2]] for c in cands]).reshape(-1, 3)
            # Screen by the true segment distance: pairs farther than cutoff + 2 margin cannot come in
            # before the list is rebuilt.
            dist = closest_distances(p0[ia], p1[ia], p0[ib] + sv, p1[ib] + sv)
            near = dist - seg.radius[ia] - seg.radius[ib] < self.cutoff + 2.0 * self.margin
            cands = [c for c, k in zip(cands, near, strict=True) if k]
            ia, ib, sv = ia[near], ib[near], sv[near]
        else:
            ia = ib = np.zeros(0, dtype=int)
            sv = np.zeros((0, 3))
        return self._keep_list(pts, (cands, ia, ib, sv))

    def _keep_list(self, pts: np.ndarray, listed):
        """Remember a broad-phase list made at node positions ``pts``; the last few are kept (a line search's
        trial far out needs its own list, and the next trial, back near the start, the one before)."""
        self._lists.insert(0, (pts.copy(), self.lattice.copy(), self.compiled, listed))
        del self._lists[self.LISTS_KEPT:]
        return listed

    def canonical(self, a: int, b: int, shift: tuple[int, ...]) -> tuple[PairKey, bool]:
        """The listed form of pair (a, b, shift), and whether a and b were swapped."""
        zero = tuple(0 for _ in shift)
        if a < b or (a == b and shift > zero):
            return (a, b, shift), False
        return (b, a, tuple(-s for s in shift)), True

    def _param_of(self, pg: PairGeometry, swapped: bool) -> float:
        return pg.cp.t if swapped else pg.cp.s

    def _mark_duplicates(self, pairs: dict[PairKey, PairGeometry]) -> None:
        """The duplicate rule on the numpy reference path (``kept = False`` on the dropped pairs); the compiled
        path's :meth:`_duplicate_marks` is its numba form."""
        seg = self.segments
        for key, pg in pairs.items():
            a, b, shift = key
            # Side a: parameter s on segment a; side b: parameter t on segment b (image `shift`).
            for side in (0, 1):
                par = pg.cp.s if side == 0 else pg.cp.t
                if 0.0 < par < 1.0:
                    continue
                step = 1 if par >= 1.0 else -1
                if side == 0:
                    nb = seg.neighbour(a, step, (0,) * len(shift))
                    if nb is None:
                        continue
                    na, nshift_a = nb
                    # Neighbour of a in image nshift_a against b in image shift: relative shift.
                    rel = tuple(s - t for s, t in zip(shift, nshift_a, strict=True))
                    other_key, swapped = self.canonical(na, b, rel)
                else:
                    nb = seg.neighbour(b, step, shift)
                    if nb is None:
                        continue
                    nbb, nshift_b = nb
                    other_key, swapped = self.canonical(a, nbb, nshift_b)
                other = pairs.get(other_key)
                if other is None:
                    continue
                # The neighbour's parameter at the shared node: its own side's parameter.
                own_side_is_first = (side == 0) != swapped
                opar = other.cp.s if own_side_is_first else other.cp.t
                interior = 0.0 < opar < 1.0
                if interior or step < 0:
                    # Neighbour reaches this contact from its interior, or both sit at the shared node and
                    # the one before the node is kept.
                    pg.kept = False
                    break

    def lattice_count(self) -> int:
        return len(self.lattice)


def _assemble(ndof: int, blocks: list[tuple[np.ndarray, np.ndarray]]) -> sp.csr_matrix:
    if not blocks:
        return sp.csr_matrix((ndof, ndof))
    rows, cols, vals = [], [], []
    for dofs, mat in blocks:
        rows.append(np.repeat(dofs, len(dofs)))
        cols.append(np.tile(dofs, len(dofs)))
        vals.append(mat.ravel())
    return sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(ndof, ndof)).tocsr()


@dataclass
class ContactRecord:
    """One contact of a configuration, for reports.

    Attributes
    ----------
    key : (a, b, shift)
        Segment pair; ``shift`` is the image of segment b.
    point_a, point_b : (3,) ndarray
        Closest points on the two centre lines [m] (point_b in the image).
    normal : (3,) ndarray
        Unit vector from b to a.
    normal_force : float
        N [N] (>= 0), pushing a along ``normal``.
    tangential_force : (3,) ndarray
        Friction force on a [N] (b gets the opposite).
    overlap : float
        ``max(0, r_a + r_b - D)`` [m].
    sticking : bool
        Whether the friction spring is inside the Coulomb cone.
    """

    key: PairKey
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray
    normal_force: float
    tangential_force: np.ndarray
    overlap: float
    sticking: bool


class NormalContact:
    """The conservative normal contact term (cubic penalty on every kept pair's gap).

    Parameters
    ----------
    geometry : ContactGeometry
    law : CubicPenalty
    ndof : int
        Size of the full DOF vector.
    """

    def __init__(self, geometry: ContactGeometry, law: CubicPenalty, ndof: int) -> None:
        self.geometry = geometry
        self.law = law
        self.ndof = int(ndof)

    def _active(self, x):
        return [pg for pg in self.geometry.evaluate(x).values() if pg.kept and pg.gap < 0.0]

    def _compiled(self, x) -> NormalBatch:
        """The compiled terms of configuration ``x``, computed once per configuration and law."""
        batch = self.geometry.active_batch(x)
        memo = getattr(self, "_memo", None)
        if memo is None or memo.batch is not batch or memo.stiffness != self.law.stiffness:
            memo = self._memo = NormalBatch(batch, self.law.stiffness, self.ndof)
        return memo

    def energy(self, x: np.ndarray) -> float:
        """Penalty energy [J]."""
        if self.geometry.compiled:
            # From the gaps alone (no derivatives): most energies are the line search's trial points.
            arr = self.geometry.pair_arrays(x)
            if arr.energy_memo is None or arr.energy_memo[0] != self.law.stiffness:
                arr.energy_memo = (self.law.stiffness, float(penalty_energy(arr.gap[arr.active], self.law.stiffness)))
            return arr.energy_memo[1]
        return float(sum(self.law.energy(pg.gap) for pg in self._active(x)))

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """dE/dx over the full DOF vector (minus the contact forces) [N]."""
        if self.geometry.compiled:
            return self._compiled(x).gradient()
        g = np.zeros(self.ndof)
        for pg in self._active(x):
            np.add.at(g, pg.dofs, -self.law.force(pg.gap) * pg.grad)
        return g

    def hessian(self, x: np.ndarray) -> sp.csr_matrix:
        """d2E/dx2 [N/m], exact within a fixed active set."""
        if self.geometry.compiled:
            return self._compiled(x).hessian()
        blocks = []
        for pg in self._active(x):
            kn = -self.law.dforce(pg.gap)
            blocks.append((pg.dofs, kn * np.outer(pg.grad, pg.grad) - self.law.force(pg.gap) * pg.hess))
        return _assemble(self.ndof, blocks)

    def hessian_entries(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """:meth:`hessian` as unsummed COO entries ``(rows, cols, values)`` on the compiled path, else None (the
        Newton solver then takes :meth:`hessian`): building the sparse matrix costs more than the kernel."""
        if self.geometry.compiled:
            return self._compiled(x).hessian_entries()
        return None

    def lattice_gradient(self, x: np.ndarray) -> np.ndarray:
        """dE/dL_i for each lattice vector, shape (k, 3) [N]: the image segments' share of the gradient."""
        geo = self.geometry
        out = np.zeros((geo.lattice_count(), 3))
        for pg in self._active(x):
            shift = pg.key[2]
            if not any(shift):
                continue
            gq = -self.law.force(pg.gap) * pg.grad
            g_img = gq[6:9] + gq[9:12]
            for i, m in enumerate(shift):
                out[i] += m * g_img
        return out

    def max_overlap(self, x: np.ndarray) -> float:
        """Largest overlap r_a + r_b - D over all contacts [m] (0 when none)."""
        return float(max((-pg.gap for pg in self._active(x)), default=0.0))


@dataclass
class SpringState:
    """Cundall-Strack state of one contact, fixed during a load increment.

    ``s, t``: parameters of the anchored material points on the two segments; ``c0``: their separation
    ``P(s) - Q(t)`` [m] when anchored; ``u0``: the spring elongation [m] when anchored; ``n``: the contact
    normal and ``N`` the normal force [N] at the last committed state (the tangent plane and the Coulomb
    bound of the next increment).
    """

    s: float
    t: float
    c0: np.ndarray
    u0: np.ndarray
    n: np.ndarray
    N: float


class CoulombFriction:
    """Dry Coulomb friction by elastic-plastic tangential springs (Cundall-Strack).

    Each contact carries a spring between two material points, one on each rod (anchored by their
    segment parameters where the contact was made or last slid).  Within a load increment the spring
    elongation is ``u(x) = P (u0 + A(s, t) x - c0)``: the relative displacement of the anchored material
    points since anchoring, projected on the tangent plane ``P = I - n n^T`` of the last committed state.
    Trial force ``k_t |u|``; inside the Coulomb cone ``mu N`` it sticks (force ``-k_t u``), outside it slides
    and the force is returned radially to ``mu N u / |u|`` (the return mapping).  ``N`` and ``n`` are those of
    the last committed state (lagged by one increment, as in IPC), which makes the increment's friction
    the gradient of a convex incremental potential ``psi(u)`` (``k_t |u|^2 / 2`` inside the cone,
    ``mu N |u| - (mu N)^2 / (2 k_t)`` outside): :meth:`energy` returns it, so Newton can use its energy
    line search, and the Hessian is the exact consistent tangent.

    :meth:`commit` carries the state to the next increment: a sticking spring keeps its anchor (only its
    cone bound is refreshed), so under a constant sub-threshold load the equilibrium is exactly the same
    in every increment (no creep); a sliding one is re-anchored on the cone at the present contact
    points; a new contact starts anchored where it is (taking over the spring of a neighbouring segment
    pair that it continues).

    Parameters
    ----------
    geometry : ContactGeometry
    law : CubicPenalty
        The normal law (N as a function of the gap).
    mu : float
        Friction coefficient (>= 0).
    tangential_stiffness : float
        ``k_t`` [N/m] of the springs.
    ndof : int
    x0 : ndarray, optional
        Configuration in which the first springs are anchored (else on the first :meth:`commit`).
    """

    # A sticking contact whose normal has turned by more than this [rad] is re-anchored (same force).
    REANCHOR_ANGLE = 0.05

    def __init__(self, geometry: ContactGeometry, law: CubicPenalty, mu: float, tangential_stiffness: float,
                 ndof: int, x0: np.ndarray | None = None) -> None:
        if not np.isfinite(mu) or mu < 0:
            raise SimInputError(f"friction coefficient mu={mu!r}: must be a finite number >= 0")
        if not np.isfinite(tangential_stiffness) or tangential_stiffness <= 0:
            raise SimInputError(f"tangential_stiffness={tangential_stiffness!r} N/m: must be > 0")
        self.geometry = geometry
        self.law = law
        self.mu = float(mu)
        self.kt = float(tangential_stiffness)
        self.ndof = int(ndof)
        self.state: dict[PairKey, SpringState] = {}
        if x0 is not None:
            self.commit(x0)

    # -- one spring --------------------------------------------------------------------------------
    def _local(self, x: np.ndarray, key: PairKey):
        a, b, shift = key
        dofs = self.geometry.segments.pair_dofs(a, b)
        sv = self.geometry.shift_vector(shift)
        xq = x[dofs].copy()
        xq[6:9] += sv
        xq[9:12] += sv
        return dofs, xq

    def _spring(self, x: np.ndarray, key: PairKey, st: SpringState):
        dofs, xq = self._local(x, key)
        Ac = interpolation_matrix(st.s, st.t)
        P = np.eye(3) - np.outer(st.n, st.n)
        u = P @ (st.u0 + Ac @ xq - st.c0)
        return dofs, u, P @ Ac

    def _law(self, u: np.ndarray, N: float, J: np.ndarray):
        """Potential, force on side a (3,), sticking flag, d(force)/dx (3, 12)."""
        un = float(np.linalg.norm(u))
        bound = self.mu * N
        if self.kt * un <= bound:
            return 0.5 * self.kt * un * un, -self.kt * u, True, -self.kt * J
        uhat = u / un
        psi = bound * un - bound * bound / (2.0 * self.kt)
        return psi, -bound * uhat, False, -(bound / un) * (np.eye(3) - np.outer(uhat, uhat)) @ J

    def _each(self, x: np.ndarray):
        if self.mu == 0.0:
            return
        for key, st in self.state.items():
            if st.N <= 0.0:
                continue
            dofs, u, J = self._spring(x, key, st)
            Ac = interpolation_matrix(st.s, st.t)
            yield key, dofs, Ac, self._law(u, st.N, J)

    # -- the Term protocol ------------------------------------------------------------------------
    def energy(self, x: np.ndarray) -> float:
        """The increment's incremental friction potential [J] (0 when mu = 0)."""
        if self.geometry.compiled:
            return friction_terms(self, x, 0)[0]
        return float(sum(law[0] for _, _, _, law in self._each(x)))

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """Minus the friction forces over the full DOF vector [N], applied at the anchored material points."""
        if self.geometry.compiled:
            return friction_terms(self, x, 1)[1]
        g = np.zeros(self.ndof)
        for _, dofs, Ac, law in self._each(x):
            np.add.at(g, dofs, -(Ac.T @ law[1]))
        return g

    def hessian(self, x: np.ndarray) -> sp.csr_matrix:
        """The consistent tangent (symmetric) [N/m]."""
        if self.geometry.compiled:
            return friction_terms(self, x, 2)[2]
        blocks = [(dofs, -(Ac.T @ law[3])) for _, dofs, Ac, law in self._each(x)]
        return _assemble(self.ndof, blocks)

    def hessian_entries(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """No entries when mu = 0 (the Hessian is zero); else None: the Newton solver takes :meth:`hessian`."""
        if self.mu == 0.0:
            return _NO_ENTRIES
        return None

    def lattice_gradient(self, x: np.ndarray) -> np.ndarray:
        """Share of the image segments in the gradient, per lattice vector, shape (k, 3) [N]."""
        out = np.zeros((self.geometry.lattice_count(), 3))
        for key, _, Ac, law in self._each(x):
            shift = key[2]
            if not any(shift):
                continue
            gq = -(Ac.T @ law[1])
            for i, m in enumerate(shift):
                out[i] += m * (gq[6:9] + gq[9:12])
        return out

    # -- the state ---------------------------------------------------------------------------------
    def _anchor(self, x: np.ndarray, pg: PairGeometry, u0: np.ndarray | None) -> SpringState:
        dofs, xq = self._local(x, pg.key)
        Ac = interpolation_matrix(pg.cp.s, pg.cp.t)
        n = pg.cp.w / max(pg.cp.distance, 1e-300)
        u = np.zeros(3) if u0 is None else (np.eye(3) - np.outer(n, n)) @ u0
        return SpringState(pg.cp.s, pg.cp.t, Ac @ xq, u, n, self.law.force(pg.gap))

    def commit(self, x: np.ndarray) -> None:
        """Carry the friction state to the next increment from the converged configuration ``x``.

        A pair that starts touching takes over elongation from the nearest spring of the last increment
        along both threads, within one thread diameter of arc length: the spring of a contact that moved
        on to this pair (a sliding contact can cross several short segments in one increment), or of the
        pair beside it when a contact near a node spreads over two pairs.  The slip field of one contact
        is continuous, so a pair that joins it starts loaded instead of at zero elongation (unloaded while
        the contact slides).  The elongation is shared, not copied: the spring's holders (the pair itself
        if it still touches, and every new pair that takes it over) split it in proportion to their normal
        forces, so the tangential force of the contact is the same before and after the commit (a copy
        doubled it when the spring's own pair still touched), and each share is capped to its own cone.
        """
        pairs = self.geometry.evaluate(x)
        new: dict[PairKey, SpringState] = {}
        springs: dict[PairKey, np.ndarray] = {}  # every spring of the last increment: its elongation now
        for key, st in self.state.items():
            pg = pairs.get(key)
            if pg is None or not (pg.kept and pg.gap < 0.0):
                if st.N > 0.0:
                    springs[key] = self._spring(x, key, st)[1]
                continue
            _, u, J = self._spring(x, key, st)
            N = self.law.force(pg.gap)
            n = pg.cp.w / max(pg.cp.distance, 1e-300)
            sticks = self.mu == 0.0 or self.kt * float(np.linalg.norm(u)) <= self.mu * st.N
            if sticks and float(n @ st.n) > np.cos(self.REANCHOR_ANGLE):
                new[key] = SpringState(st.s, st.t, st.c0, st.u0, st.n, N)
                springs[key] = u
            else:
                un = float(np.linalg.norm(u))
                ucone = u if sticks or un == 0.0 else (self.mu * st.N / self.kt) * (u / un)
                new[key] = self._anchor(x, pg, ucone)
                springs[key] = ucone
        fresh = [key for key, pg in pairs.items() if key not in new and pg.kept and pg.gap < 0.0]
        sources = {key: self._handed_over(x, key, springs) if springs else None for key in fresh}
        holders: dict[PairKey, list[PairKey]] = {}
        for key, src in sources.items():
            if src is not None:
                holders.setdefault(src[0], []).append(key)
        for okey, takers in holders.items():
            weight = {k: self.law.force(pairs[k].gap) for k in takers}
            if okey in new:
                weight[okey] = self.law.force(pairs[okey].gap)
            total = sum(weight.values())
            for k in takers:
                sign = sources[k][1]
                u0 = sign * springs[okey] * (weight[k] / total)
                un = float(np.linalg.norm(u0))
                bound = self.mu * weight[k] / self.kt
                new[k] = self._anchor(x, pairs[k], u0 if un <= bound or un == 0.0 else bound * u0 / un)
            if okey in new:  # the spring's own pair keeps its share (within its cone: a fraction of it)
                new[okey] = self._anchor(x, pairs[okey], springs[okey] * (weight[okey] / total))
        for key in fresh:
            if key not in new:
                new[key] = self._anchor(x, pairs[key], None)
        self.state = new

    def _handed_over(self, x: np.ndarray, key: PairKey, springs: dict[PairKey, np.ndarray]
                     ) -> tuple[PairKey, float] | None:
        """The nearest of ``springs`` along the two threads of ``key`` and the sign that turns its elongation
        into ``key``'s orientation (or None)."""
        seg = self.geometry.segments
        p0, p1 = seg.endpoints(x)
        a, b, shift = key
        zero = (0,) * len(shift)
        reach = 2.0 * float(seg.radius.max(initial=0.0))

        def walk(start, image):
            """(steps, segment, image) within ``reach`` of arc length on both sides of ``start``."""
            out = [(0, start, image)]
            for step in (-1, 1):
                cur, length = (start, image), 0.0
                for k in range(1, 10_000):
                    nxt = seg.neighbour(cur[0], step, cur[1])
                    if nxt is None:
                        break
                    cur = nxt
                    out.append((k, cur[0], cur[1]))
                    length += float(np.linalg.norm(p1[cur[0]] - p0[cur[0]]))
                    if length >= reach:
                        break
            return out

        best = None
        for ka, na, sa in walk(a, zero):
            for kb, nb, sb in walk(b, shift):
                if ka == kb == 0:
                    continue
                rel = tuple(s - t for s, t in zip(sb, sa, strict=True))
                okey, swapped = self.geometry.canonical(na, nb, rel)
                if okey in springs and (best is None or ka + kb < best[0]):
                    best = (ka + kb, okey, -1.0 if swapped else 1.0)
        return None if best is None else (best[1], best[2])

    def contacts(self, x: np.ndarray) -> list[ContactRecord]:
        """The contacts of configuration ``x`` with their forces (friction with this increment's state)."""
        out = []
        for pg in self.geometry.evaluate(x).values():
            if not (pg.kept and pg.gap < 0.0):
                continue
            n = pg.cp.w / max(pg.cp.distance, 1e-300)
            pa = x[pg.dofs[0:3]] + pg.cp.s * (x[pg.dofs[3:6]] - x[pg.dofs[0:3]])
            q0 = x[pg.dofs[6:9]] + pg.shift_vec
            pb = q0 + pg.cp.t * (x[pg.dofs[9:12]] - x[pg.dofs[6:9]])
            st = self.state.get(pg.key)
            f, stick = np.zeros(3), True
            if st is not None and self.mu > 0 and st.N > 0:
                _, u, J = self._spring(x, pg.key, st)
                _, f, stick, _ = self._law(u, st.N, J)
            out.append(ContactRecord(pg.key, pa, pb, n, self.law.force(pg.gap), f, max(0.0, -pg.gap), stick))
        return out

    def save(self) -> dict[str, np.ndarray]:
        """The friction state as arrays (for npz / HDF5)."""
        keys = list(self.state)
        k = self.geometry.lattice_count()
        st = [self.state[kk] for kk in keys]
        return {
            "pair_ab": np.array([[kk[0], kk[1]] for kk in keys], dtype=int).reshape(-1, 2),
            "pair_shift": np.array([kk[2] for kk in keys], dtype=int).reshape(-1, k),
            "anchor_st": np.array([[v.s, v.t] for v in st]).reshape(-1, 2),
            "anchor_c0": np.array([v.c0 for v in st]).reshape(-1, 3),
            "anchor_u0": np.array([v.u0 for v in st]).reshape(-1, 3),
            "anchor_n": np.array([v.n for v in st]).reshape(-1, 3),
            "anchor_N": np.array([v.N for v in st]).reshape(-1),
        }

    def load(self, data) -> None:
        """Restore a state written by :meth:`save`."""
        self.state = {}
        for ab, sh, st, c0, u0, n, N in zip(data["pair_ab"], data["pair_shift"], data["anchor_st"],
                                            data["anchor_c0"], data["anchor_u0"], data["anchor_n"],
                                            data["anchor_N"], strict=True):
            key = (int(ab[0]), int(ab[1]), tuple(int(v) for v in sh))
            self.state[key] = SpringState(float(st[0]), float(st[1]), np.array(c0, float), np.array(u0, float),
                                          np.array(n, float), float(N))
