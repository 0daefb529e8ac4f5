"""The broad phase as arrays: :func:`knitrig.sim.contact.broad_phase.candidate_pairs` and
:meth:`knitrig.sim.contact.segments.SegmentSet.excluded` without a Python loop over pairs.

Same pairs in the same order as the list form (per image shift, by image segment b, then base segment a), so
that the two paths of :class:`knitrig.sim.contact.terms.ContactGeometry` see identical candidate lists.
:func:`listed_pairs` does the tree's query, the exclusion and the distance screen in one compiled pass over
all pairs: for the few hundred segments of a cell that is cheaper than building a tree.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from knitrig.sim.cache_location import cached_njit
from knitrig.sim.contact.broad_phase import image_shifts
from knitrig.sim.contact.pair_kernels import _closest_scalars


def candidate_arrays(p0: np.ndarray, p1: np.ndarray, lattice: np.ndarray, cutoff: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment pairs that may be within ``cutoff`` [m] of each other, as arrays.

    Parameters
    ----------
    p0, p1 : (m, 3) ndarray
        Segment endpoints [m].
    lattice : (k, 3) ndarray
        Lattice vectors [m] (k = 0 for no periodicity).
    cutoff : float
        Distance [m] below which a pair must be returned.

    Returns
    -------
    ia, ib : (n,) int ndarray
        Segment indices; segment ``ib`` is seen in image ``shifts``.
    shifts : (n, k) int ndarray
        Integer image index of segment ``ib``.
    """
    mid = 0.5 * (p0 + p1)
    half = 0.5 * np.linalg.norm(p1 - p0, axis=1)
    radius = 2.0 * float(half.max(initial=0.0)) + cutoff
    lattice = np.asarray(lattice, dtype=float).reshape(-1, 3)
    k = len(lattice)
    shifts = np.array(image_shifts(k), dtype=np.int64)  # (3**k, k)
    vecs = shifts.astype(float) @ lattice if k else np.zeros((1, 3))
    m = len(mid)
    # One tree over every image of the midpoints: pair j of the images is segment j % m in image j // m.
    images = (mid[None, :, :] + vecs[:, None, :]).reshape(-1, 3)
    pairs = cKDTree(mid).sparse_distance_matrix(cKDTree(images), radius, output_type="ndarray")
    a = pairs["i"].astype(np.int64)
    img = pairs["j"].astype(np.int64) // m
    b = pairs["j"].astype(np.int64) % m
    # Listed once: a < b, or a == b in an image after the zero one (lexicographic order of the shift tuples).
    zero = (len(shifts) - 1) // 2 if k else 0
    keep = (a < b) | ((a == b) & (img > zero))
    a, b, img = a[keep], b[keep], img[keep]
    order = np.lexsort((a, b, img))  # by image, then b, then a: the order of the list form
    return a[order], b[order], shifts[img[order]]


def excluded_mask(seg, ia: np.ndarray, ib: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """``seg.excluded(a, b, shift)`` for every listed pair, as a boolean array (thread neighbours)."""
    out = np.zeros(len(ia), dtype=bool)
    same = seg.rod[ia] == seg.rod[ib]
    if not same.any():
        return out
    i_all, j_all = seg.index[ia], seg.index[ib]
    unshifted = ~np.any(shifts != 0, axis=1)
    for k in np.unique(seg.rod[ia][same]):
        k = int(k)
        sel = same & (seg.rod[ia] == k)
        n = seg.n_segments[k]
        i, j = i_all, j_all
        d = np.abs(i - j)
        if seg.system.rods[k].closed:
            dm = d % n
            out |= sel & unshifted & (np.minimum(dm, n - dm) <= seg.exclude)
        else:
            out |= sel & unshifted & (d <= seg.exclude)
        per = seg.periodic_rods.get(k)
        if per is None or not any(per):
            continue
        per = np.asarray(per, dtype=np.int64)
        c = int(np.flatnonzero(per)[0])
        m = shifts[:, c] // per[c]  # floor division, as in SegmentSet.excluded
        multiple = np.all(shifts == m[:, None] * per[None, :], axis=1)
        out |= sel & ~unshifted & multiple & (np.abs(j + m * n - i) <= seg.exclude)
    return out


def segment_table(seg, dim: int) -> tuple[np.ndarray, ...]:
    """Per-segment arrays for :func:`listed_pairs` with ``dim`` lattice vectors: rod, index along it, its rod's
    segment count, closed flag, and periodicity vector (zeros for a rod that is not periodic), (m, dim)."""
    m = len(seg)
    nseg = np.array([seg.n_segments[int(k)] for k in seg.rod], dtype=np.int64).reshape(m)
    closed = np.array([seg.system.rods[int(k)].closed for k in seg.rod], dtype=np.bool_).reshape(m)
    per = np.zeros((m, dim), dtype=np.int64)
    for i, k in enumerate(seg.rod.tolist()):
        if k in seg.periodic_rods and len(seg.periodic_rods[k]) == dim:
            per[i] = seg.periodic_rods[k]
    return seg.rod.astype(np.int64), seg.index.astype(np.int64), nseg, closed, per


def _listed_pairs(p0, p1, vecs, shifts, zero, radius, rod, index, nseg, closed, per, exclude, rad, screen):
    """The list of :func:`candidate_arrays` + :func:`excluded_mask` + the screen by the true segment distance,
    in one pass over all pairs (image, then b, then a: the list order) without a tree.

    Midpoints within ``radius`` [m] (as the tree's query), not thread neighbours, and closer than ``screen`` [m]
    in gap (distance less the radii ``rad``).  Returns ``(ia, ib, image index)``.
    """
    m = p0.shape[0]
    nimg = vecs.shape[0]
    dim = shifts.shape[1]
    mid = 0.5 * (p0 + p1)
    r2 = radius * radius
    cap = 16 * m + 16
    ia = np.empty(cap, dtype=np.int64)
    ib = np.empty(cap, dtype=np.int64)
    im = np.empty(cap, dtype=np.int64)
    count = 0
    for h in range(nimg):
        unshifted = h == zero  # image ``zero`` is the cell itself (image_shifts' middle entry)
        for b in range(m):
            mbx, mby, mbz = mid[b, 0] + vecs[h, 0], mid[b, 1] + vecs[h, 1], mid[b, 2] + vecs[h, 2]
            for a in range(b + 1 if h > zero else b):  # listed once: a < b, or a == b in a later image
                dx, dy, dz = mid[a, 0] - mbx, mid[a, 1] - mby, mid[a, 2] - mbz
                if dx * dx + dy * dy + dz * dz > r2:
                    continue
                if rod[a] == rod[b]:  # thread neighbours (SegmentSet.excluded)
                    n = nseg[a]
                    d = abs(index[a] - index[b])
                    if unshifted:
                        if closed[a]:
                            dm = d % n
                            if min(dm, n - dm) <= exclude:
                                continue
                        elif d <= exclude:
                            continue
                    else:
                        c = -1
                        for i in range(dim):
                            if per[a, i] != 0:
                                c = i
                                break
                        if c >= 0:
                            mult = shifts[h, c] // per[a, c]
                            same = True
                            for i in range(dim):
                                if shifts[h, i] != mult * per[a, i]:
                                    same = False
                            if same and abs(index[b] + mult * n - index[a]) <= exclude:
                                continue
                vx, vy, vz = vecs[h, 0], vecs[h, 1], vecs[h, 2]
                dist = _closest_scalars(p0[a, 0], p0[a, 1], p0[a, 2], p1[a, 0], p1[a, 1], p1[a, 2],
                                        p0[b, 0] + vx, p0[b, 1] + vy, p0[b, 2] + vz,
                                        p1[b, 0] + vx, p1[b, 1] + vy, p1[b, 2] + vz)[7]
                if not dist - rad[a] - rad[b] < screen:
                    continue
                if count == cap:
                    cap *= 2
                    ia2, ib2, im2 = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64), np.empty(
                        cap, dtype=np.int64)
                    ia2[:count], ib2[:count], im2[:count] = ia[:count], ib[:count], im[:count]
                    ia, ib, im = ia2, ib2, im2
                ia[count], ib[count], im[count] = a, b, h
                count += 1
    return ia[:count], ib[:count], im[:count]


_njit = cached_njit()
listed_pairs = _njit(_listed_pairs) if _njit is not None else None
