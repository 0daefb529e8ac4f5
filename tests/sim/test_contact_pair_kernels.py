"""The compiled contact path (sim.contact.pair_kernels / batch_terms) against the per-pair numpy reference.

Closest points and distance derivatives on random pairs and on the special cases (parallel, degenerate,
clamped ends); then the normal-contact and friction terms of one configuration built twice, compiled and
numpy: energies, gradients and Hessians to 1e-12 relative, with springs both sticking and sliding.
"""

from __future__ import annotations

import numpy as np
import pytest

from knitrig.sim.contact.closest_points import closest_points, distance_derivatives
from knitrig.sim.contact.normal_law import CubicPenalty
from knitrig.sim.contact.pair_kernels import (
    closest_points_gathered,
    distance_derivatives_gathered,
    normal_local,
    penalty_energy,
)
from knitrig.sim.contact.segments import SegmentSet
from knitrig.sim.contact.terms import ContactGeometry, CoulombFriction, NormalContact
from knitrig.sim.der import Material, Rod, RodSystem
from knitrig.sim.der.assembly_kernels import numba_available

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")
RTOL = 1e-12


def close(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
    return float(np.max(np.abs(a - b), initial=0.0)) <= RTOL * scale


def special_pairs():
    z = np.zeros(3)
    ex, ey = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    return [
        (z, ex, ey * 0.3, ex + ey * 0.3),  # parallel, overlapping in projection
        (z, ex, 2 * ex + ey, 3 * ex + ey),  # parallel, disjoint
        (z, z, ey, ex + ey),  # first degenerate
        (z, ex, ey, ey),  # second degenerate
        (z, z, ey, ey),  # both degenerate
        (z, ex, 2 * ex + ey, 2 * ex + 2 * ey),  # clamped s = 1, t = 0
        (-ex, ex, -ey + [0, 0, 2.0], ey + [0, 0, 2.0]),  # crossed, both free
    ]


def as_dof_vector(p0, p1, q0, q1):
    """Pairs of segments (n, 3 each) as the kernels take them: a DOF vector, each pair's 12 DOF indices and zero
    image shifts."""
    n = len(p0)
    x = np.concatenate([p0, p1, q0, q1], axis=1).ravel()
    return x, np.arange(12 * n, dtype=np.int64).reshape(n, 12), np.zeros((n, 3))


def test_batch_closest_points_and_derivatives_match_the_scalar_reference():
    rng = np.random.default_rng(7)
    pairs = [tuple(rng.normal(size=(4, 3))) for _ in range(200)] + special_pairs()
    p0, p1, q0, q1 = (np.array([p[i] for p in pairs], dtype=float) for i in range(4))
    s, t, free, w, dist = closest_points_gathered(*as_dof_vector(p0, p1, q0, q1))
    s2, t2, free2, w2, dist2, grad, hess = distance_derivatives_gathered(*as_dof_vector(p0, p1, q0, q1))
    n_both_free = 0
    for k, pair in enumerate(pairs):
        cp = closest_points(*pair)
        assert (bool(free[k, 0]), bool(free[k, 1])) == (cp.free_s, cp.free_t)
        assert abs(s[k] - cp.s) <= RTOL and abs(t[k] - cp.t) <= RTOL
        assert close(w[k], cp.w) and dist[k] == pytest.approx(cp.distance, rel=RTOL, abs=0.0)
        cp_ref, g_ref, h_ref = distance_derivatives(*pair)
        assert (s2[k], t2[k], dist2[k]) == (s[k], t[k], dist[k])
        assert close(grad[k], g_ref), k
        assert close(hess[k], h_ref), k
        n_both_free += cp.free_s and cp.free_t
    assert n_both_free > 20  # the implicit-function branch of the Hessian is exercised


def test_shifted_images_and_the_energy_alone_are_the_same_arithmetic_bit_for_bit():
    """The kernels move the second segment to its image themselves, and the line search takes the penalty energy
    without its derivatives: the results must be those of the image moved beforehand and of the full local terms
    exactly (a solve whose energy moved by an ulp can end elsewhere: the stick-slip end point follows round-off),
    not only to round-off; and the derivative kernel's closest points are the narrow phase's."""
    rng = np.random.default_rng(3)
    x = rng.normal(size=60)
    dofs = np.array([rng.choice(60, size=12, replace=False) for _ in range(300)], dtype=np.int64)
    sv = rng.normal(size=(300, 3))
    p0, p1 = x[dofs[:, 0:3]], x[dofs[:, 3:6]]
    q0, q1 = x[dofs[:, 6:9]] + sv, x[dofs[:, 9:12]] + sv
    moved = as_dof_vector(p0, p1, q0, q1)
    for kernel in (closest_points_gathered, distance_derivatives_gathered):
        for a, b in zip(kernel(*moved), kernel(x, dofs, sv), strict=True):
            assert np.array_equal(a, b)
    for a, b in zip(closest_points_gathered(x, dofs, sv), distance_derivatives_gathered(x, dofs, sv)[:5], strict=True):
        assert np.array_equal(a, b)
    _, _, _, _, dist, grad, hess = distance_derivatives_gathered(x, dofs, sv)
    gap = dist - 0.9 * float(np.median(dist))  # about half the pairs overlap
    assert 50 < np.count_nonzero(gap < 0) < 250
    assert penalty_energy(gap, 3.7e9) == normal_local(gap, grad, hess, 3.7e9)[0]


def crossed_rods(rng, n=6):
    d = 0.155e-3
    mat = Material(diameter=d)
    s = np.linspace(-1e-3, 1e-3, n)
    a = np.stack([s + 0.13e-3, 0 * s, 0 * s], axis=1)
    b = np.stack([np.cos(1.1) * s, np.sin(1.1) * s + 0.07e-3, 0 * s + d - 3e-6], axis=1)
    c = np.stack([s + 0.05e-3, 0.03 * s, 0 * s - d + 3e-6], axis=1)  # nearly parallel to a, below it
    return RodSystem([Rod(a, mat), Rod(b, mat), Rod(c, mat)]), d


def build(system, d, compiled, mu, lattice=()):
    seg = SegmentSet(system, [d / 2] * len(system.rods))
    geo = ContactGeometry(seg, lattice=lattice, compiled=compiled)
    law = CubicPenalty.for_overlap(0.02, 0.005 * d)
    return geo, NormalContact(geo, law, system.ndof), CoulombFriction(geo, law, mu, 2e4, system.ndof)


@pytest.mark.parametrize("mu", [0.0, 0.05, 0.5], ids=["frictionless", "slip", "stick"])
@pytest.mark.parametrize("periodic", [False, True], ids=["free", "periodic"])
def test_contact_and_friction_terms_match_numpy(mu, periodic):
    rng = np.random.default_rng(11)
    system, d = crossed_rods(rng)
    # A lattice vector that brings rod c's image onto rod b from above (image pairs in contact too).
    lattice = [[0.3e-3, 0.0, 3 * d - 8e-6]] if periodic else ()
    fast = build(system, d, True, mu, lattice)
    ref = build(system, d, False, mu, lattice)
    assert fast[0].compiled and not ref[0].compiled
    x = system.x0() + rng.normal(scale=2e-7, size=system.ndof)
    for _, _, fr in (fast, ref):
        fr.commit(x)
    x1 = x + rng.normal(scale=4e-6 if mu == 0.05 else 3e-7, size=system.ndof)
    pf, pr = fast[0].evaluate(x1), ref[0].evaluate(x1)
    assert list(pf) == list(pr)
    active = [k for k, pg in pr.items() if pg.kept and pg.gap < 0]
    assert len(active) >= 2
    if periodic:
        assert any(any(k[2]) for k in active)
    for key in pr:
        assert pf[key].kept == pr[key].kept and pf[key].gap == pytest.approx(pr[key].gap, rel=RTOL, abs=1e-300)
    for term in (1, 2):
        a, b = fast[term], ref[term]
        assert a.energy(x1) == pytest.approx(b.energy(x1), rel=RTOL, abs=1e-300)
        ga, gb = a.gradient(x1), b.gradient(x1)
        ha, hb = a.hessian(x1).toarray(), b.hessian(x1).toarray()
        if term == 1 or mu > 0:
            assert np.max(np.abs(gb)) > 0 and np.max(np.abs(hb)) > 0
        assert close(ga, gb) and close(ha, hb)
        assert close(a.lattice_gradient(x1), b.lattice_gradient(x1))
    if mu > 0:
        records = ref[2].contacts(x1)
        sticking = {r.sticking for r in records}
        assert sticking == ({False} if mu == 0.05 else {True}) or len(sticking) == 2
        if mu == 0.05:
            assert False in sticking  # the slip branch is exercised


def test_friction_slip_and_stick_in_one_configuration():
    """Both branches of the return mapping in one assembly (some springs inside the cone, some outside)."""
    rng = np.random.default_rng(5)
    system, d = crossed_rods(rng)
    fast, ref = build(system, d, True, 0.2), build(system, d, False, 0.2)
    x = system.x0()
    fast[2].commit(x)
    ref[2].commit(x)
    # Push rod b along its own tangent: its springs stretch, rod c's stay short.
    x1 = x.copy()
    for i in range(system.rods[1].n_nodes):
        x1[system.node_dofs(1, i)] += [8e-6, 0.0, 0.0]
    x1 += rng.normal(scale=1e-8, size=system.ndof)
    sticking = [r.sticking for r in ref[2].contacts(x1)]
    assert True in sticking and False in sticking
    assert fast[2].energy(x1) == pytest.approx(ref[2].energy(x1), rel=RTOL)
    assert close(fast[2].gradient(x1), ref[2].gradient(x1))
    assert close(fast[2].hessian(x1).toarray(), ref[2].hessian(x1).toarray())


def test_array_broad_phase_lists_the_same_pairs_in_the_same_order():
    """The Jersey cell's yarn (one periodic rod, two lattice vectors) and a closed ring: candidate pairs and
    the thread-neighbour exclusion agree with the list form pair for pair."""
    from knitrig.sim.cell.cell import JerseyCell
    from knitrig.sim.contact.broad_phase import candidate_pairs
    from knitrig.sim.contact.candidate_arrays import candidate_arrays, excluded_mask

    cell = JerseyCell(0.30 * 9.7e-3, 0.20 * 9.7e-3, relax=False)
    rng = np.random.default_rng(2)
    ring = Rod(np.c_[np.cos(np.linspace(0, 2 * np.pi, 12, endpoint=False)),
                     np.sin(np.linspace(0, 2 * np.pi, 12, endpoint=False)), np.zeros(12)] * 1e-3,
               Material(diameter=0.3e-3), closed=True)
    ring_seg = SegmentSet(RodSystem([ring]), [0.3e-3], exclude=2)
    cases = [(cell.geometry.segments, cell.x, cell.geometry.lattice, 1.5 * cell.diameter),
             (ring_seg, RodSystem([ring]).x0(), np.zeros((0, 3)), 1.5e-3)]
    for seg, x, lattice, cutoff in cases:
        x = x + 1e-6 * rng.standard_normal(x.shape)
        p0, p1 = seg.endpoints(x)
        listed = candidate_pairs(p0, p1, lattice, cutoff)
        ia, ib, shifts = candidate_arrays(p0, p1, lattice, cutoff)
        assert len(listed) > 20
        assert listed == list(zip(ia.tolist(), ib.tolist(), map(tuple, shifts.tolist()), strict=True))
        mask = excluded_mask(seg, ia, ib, shifts)
        assert mask.any() and not mask.all()
        assert mask.tolist() == [seg.excluded(*c) for c in listed]
    # The cell's lattice has image pairs of the thread with itself that are neighbours across the seam.
    yarn = cases[0][0]
    assert any(any(c[2]) and yarn.excluded(*c)
               for c in candidate_pairs(*yarn.endpoints(cell.x), cell.geometry.lattice, 1.5 * cell.diameter))


@pytest.mark.parametrize("n_edges", [32, 64, 128])
def test_direct_broad_phase_is_the_tree_list_pair_for_pair(monkeypatch, n_edges):
    """The compiled one-pass broad phase (candidate_arrays.listed_pairs) against the tree path of
    batch_terms.candidate_list: the same pairs, images and shift vectors in the same order, on the cell's
    relaxed yarn (its seam, both lattice vectors) stretched and sheared, and on a closed ring."""
    from knitrig.sim.cell.cell import JerseyCell
    from knitrig.sim.contact import batch_terms

    cell = JerseyCell(0.30 * 9.7e-3, 0.20 * 9.7e-3, n_edges=n_edges, relax=False)
    ring = Rod(np.c_[np.cos(np.linspace(0, 2 * np.pi, 24, endpoint=False)),
                     np.sin(np.linspace(0, 2 * np.pi, 24, endpoint=False)), np.zeros(24)] * 1e-3,
               Material(diameter=0.3e-3), closed=True)
    ring_geo = ContactGeometry(SegmentSet(RodSystem([ring]), [0.15e-3], exclude=2), cutoff=0.6e-3)
    # a lattice without a periodic rod (as kernel_warmup builds): the segment table must still span the lattice
    zs = np.linspace(0.0, 9e-3, 10)
    column = RodSystem([Rod(np.c_[0 * zs, 0 * zs, zs], Material(diameter=0.3e-3))])
    column_geo = ContactGeometry(SegmentSet(column, [0.15e-3], exclude=2), lattice=[[0.0, 0.25e-3, 4.5e-3]],
                                 cutoff=0.6e-3)
    rng = np.random.default_rng(n_edges)
    seen = 0
    for geo, x0 in ((cell.geometry, cell.x), (ring_geo, RodSystem([ring]).x0()), (column_geo, column.x0())):
        for scale in (0.0, 1e-6, 3e-5):
            x = x0 + scale * rng.standard_normal(x0.shape)
            p0, p1 = geo.segments.endpoints(x)
            reach = geo.cutoff + 2.0 * float(geo.segments.radius.max()) + 2.0 * geo.margin
            direct = batch_terms.candidate_list(geo, p0, p1, reach)
            monkeypatch.setattr(batch_terms, "listed_pairs", None)
            tree = batch_terms.candidate_list(geo, p0, p1, reach)
            monkeypatch.undo()
            assert len(direct.ia) == len(tree.ia) > 10
            for name in ("ia", "ib", "shifts", "sv", "dofs", "ra", "rb", "codes"):
                assert np.array_equal(getattr(direct, name), getattr(tree, name)), name
            seen += len(direct.ia)
    assert seen > 500


def test_switching_the_path_of_a_geometry_gives_that_paths_pairs():
    """``compiled`` is a public attribute: after it is switched the evaluation and the broad-phase list of the
    other path are not reused (they have another form), at the same configuration or a new one."""
    rng = np.random.default_rng(4)
    system, d = crossed_rods(rng)
    geo = build(system, d, True, 0.0)[0]
    x = system.x0() + rng.normal(scale=2e-7, size=system.ndof)
    fast = geo.evaluate(x)
    geo.compiled = False
    for y in (x, x + 1e-9):
        ref = geo.evaluate(y)
        assert list(ref) == list(fast) and len(ref) >= 2
        assert [pg.kept for pg in ref.values()] == [pg.kept for pg in fast.values()]
    geo.compiled = True
    assert list(geo.evaluate(x + 2e-9)) == list(fast)
