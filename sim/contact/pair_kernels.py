"""Compiled (numba) narrow phase and contact / friction assembly over many segment pairs at once.

Each kernel is the batch form of a scalar reference that stays in use elsewhere and against which the tests
compare it to round-off:

- :func:`closest_points_gathered`: :func:`knitrig.sim.contact.closest_points.closest_points` (the same branches)
  of the pairs at given DOF indices of the DOF vector, the second segment moved by its image's shift vector;
- :func:`distance_derivatives_gathered`: :func:`knitrig.sim.contact.closest_points.distance_derivatives` of the
  same (its closest points are those of :func:`closest_points_gathered`, bit for bit);
- :func:`penalty_energy`: the energy of :func:`normal_local` without its derivatives (the line search's);
- :func:`normal_local`: the per-pair gradient and Hessian of
  :class:`knitrig.sim.contact.terms.NormalContact` (cubic penalty of :mod:`knitrig.sim.contact.normal_law`);
- :func:`friction_local`: the per-spring potential, gradient and consistent tangent of
  :class:`knitrig.sim.contact.terms.CoulombFriction` (stick and slip).

Local gradients (n, 12) and Hessians (n, 12, 12) are scattered by :func:`scatter_gradient` and
:func:`scatter_hessian` (a CSR matrix built in one pass: rows sorted, duplicates summed).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from knitrig.sim.cache_location import cached_njit
from knitrig.sim.contact.closest_points import PARALLEL_SIN2

# numba is a dependency, but the package stays importable without it (the numpy path is then used).
njit = cached_njit()


def _clamp01(v):
    return 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)


def _closest_scalars(p0x, p0y, p0z, p1x, p1y, p1z, q0x, q0y, q0z, q1x, q1y, q1z):
    """Scalar closest points (closest_points.closest_points, branch for branch) from the 12 coordinates:
    ``s, t, free_s, free_t, w (3 numbers), |w|``.  Written on numbers, not small arrays: the narrow phase
    calls it for every listed pair, and each temporary array would be an allocation."""
    e1x, e1y, e1z = p1x - p0x, p1y - p0y, p1z - p0z
    e2x, e2y, e2z = q1x - q0x, q1y - q0y, q1z - q0z
    rx, ry, rz = p0x - q0x, p0y - q0y, p0z - q0z
    a = e1x * e1x + e1y * e1y + e1z * e1z
    e = e2x * e2x + e2y * e2y + e2z * e2z
    f = e2x * rx + e2y * ry + e2z * rz
    eps = 1e-300
    free_s = False
    free_t = False
    if a <= eps and e <= eps:
        s = 0.0
        t = 0.0
    elif a <= eps:
        s = 0.0
        t = _clamp01(f / e)
        free_t = 0.0 < f / e < 1.0
    else:
        c = e1x * rx + e1y * ry + e1z * rz
        if e <= eps:
            t = 0.0
            s = _clamp01(-c / a)
            free_s = 0.0 < -c / a < 1.0
        else:
            b = e1x * e2x + e1y * e2y + e1z * e2z
            denom = a * e - b * b
            if denom > PARALLEL_SIN2 * a * e:
                s_raw = (b * f - c * e) / denom
                s = _clamp01(s_raw)
                free_s = 0.0 < s_raw < 1.0
            else:
                s = 0.0
            t_raw = (b * s + f) / e
            if t_raw <= 0.0 or t_raw >= 1.0:
                t = 0.0 if t_raw <= 0.0 else 1.0
                s_raw = (b * t - c) / a
                s = _clamp01(s_raw)
                free_s = 0.0 < s_raw < 1.0
            else:
                t = t_raw
                free_t = True
    wx = (p0x + s * e1x) - (q0x + t * e2x)
    wy = (p0y + s * e1y) - (q0y + t * e2y)
    wz = (p0z + s * e1z) - (q0z + t * e2z)
    return s, t, free_s, free_t, wx, wy, wz, math.sqrt(wx * wx + wy * wy + wz * wz)


def _closest_one(p0, p1, q0, q1):
    """:func:`_closest_scalars` of four points (3,), with ``w`` as an array."""
    s, t, fs, ft, wx, wy, wz, d = _closest_scalars(p0[0], p0[1], p0[2], p1[0], p1[1], p1[2],
                                                   q0[0], q0[1], q0[2], q1[0], q1[1], q1[2])
    w = np.empty(3)
    w[0], w[1], w[2] = wx, wy, wz
    return s, t, fs, ft, w, d


def _interp(s, t):
    a = np.zeros((3, 12))
    for c in range(3):
        a[c, c] = 1.0 - s
        a[c, 3 + c] = s
        a[c, 6 + c] = -(1.0 - t)
        a[c, 9 + c] = -t
    return a


def _mm(a, b):
    """a @ b for small 2-D arrays (loops: no BLAS call overhead, any layout)."""
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            aik = a[i, k]
            for j in range(b.shape[1]):
                out[i, j] += aik * b[k, j]
    return out


def _tmm(a, b):
    """a.T @ b for small 2-D arrays."""
    out = np.zeros((a.shape[1], b.shape[1]))
    for k in range(a.shape[0]):
        for i in range(a.shape[1]):
            aki = a[k, i]
            for j in range(b.shape[1]):
                out[i, j] += aki * b[k, j]
    return out


def _mv(a, v):
    out = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            out[i] += a[i, k] * v[k]
    return out


def _tmv(a, v):
    out = np.zeros(a.shape[1])
    for k in range(a.shape[0]):
        for i in range(a.shape[1]):
            out[i] += a[k, i] * v[k]
    return out


def _derivatives_one(p0, p1, q0, q1):
    """Closest points of one pair with the gradient (12,) and Hessian (12, 12) of their distance."""
    s, t, fs, ft, w, d = _closest_one(p0, p1, q0, q1)
    dd = max(d, 1e-300)
    nv = w / dd
    A = _interp(s, t)
    grad = _tmv(A, nv)
    # parameter Jacobian (closest_points.parameter_jacobian)
    e1 = p1 - p0
    e2 = q1 - q0
    dgs = _tmv(A, e1)
    dgt = -_tmv(A, e2)
    for c in range(3):
        dgs[c] -= w[c]
        dgs[3 + c] += w[c]
        dgt[6 + c] += w[c]
        dgt[9 + c] -= w[c]
    h11 = e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]
    h12 = -(e1[0] * e2[0] + e1[1] * e2[1] + e1[2] * e2[2])
    h22 = e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2]
    dy = np.zeros((2, 12))
    if fs and ft:
        det = h11 * h22 - h12 * h12
        for m in range(12):
            dy[0, m] = -(h22 * dgs[m] - h12 * dgt[m]) / det
            dy[1, m] = -(-h12 * dgs[m] + h11 * dgt[m]) / det
    elif fs:
        dy[0] = -dgs / h11
    elif ft:
        dy[1] = -dgt / h22
    dw = A.copy()
    for c in range(3):
        for m in range(12):
            dw[c, m] += e1[c] * dy[0, m] - e2[c] * dy[1, m]
    proj = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            proj[i, j] = ((1.0 if i == j else 0.0) - nv[i] * nv[j]) / dd
    h = _tmm(A, _mm(proj, dw))
    dans = np.zeros(12)
    dant = np.zeros(12)
    for c in range(3):
        dans[c] = -nv[c]
        dans[3 + c] = nv[c]
        dant[6 + c] = nv[c]
        dant[9 + c] = -nv[c]
    for i in range(12):
        for j in range(12):
            h[i, j] += dans[i] * dy[0, j] + dant[i] * dy[1, j]
    hess = np.empty((12, 12))
    for i in range(12):
        for j in range(12):
            hess[i, j] = 0.5 * (h[i, j] + h[j, i])
    return s, t, fs, ft, w, d, grad, hess


def _gather(x, dofs, shift, k, p0, p1, q0, q1):
    """The endpoints of listed pair k from the DOF vector, the second segment moved to its image."""
    for c in range(3):
        p0[c] = x[dofs[k, c]]
        p1[c] = x[dofs[k, 3 + c]]
        q0[c] = x[dofs[k, 6 + c]] + shift[k, c]
        q1[c] = x[dofs[k, 9 + c]] + shift[k, c]


def _closest_points_gathered(x, dofs, shift):
    """Closest points ``s, t, free (n, 2), w (n, 3), dist`` of the pairs at ``dofs`` (n, 12) of ``x`` [m], the
    second segment moved by the image shift vectors ``shift`` (n, 3) [m]."""
    n = dofs.shape[0]
    s = np.empty(n)
    t = np.empty(n)
    free = np.zeros((n, 2), dtype=np.bool_)
    w = np.empty((n, 3))
    dist = np.empty(n)
    for k in range(n):
        d = dofs[k]
        sx, sy, sz = shift[k, 0], shift[k, 1], shift[k, 2]
        s[k], t[k], free[k, 0], free[k, 1], w[k, 0], w[k, 1], w[k, 2], dist[k] = _closest_scalars(
            x[d[0]], x[d[1]], x[d[2]], x[d[3]], x[d[4]], x[d[5]],
            x[d[6]] + sx, x[d[7]] + sy, x[d[8]] + sz, x[d[9]] + sx, x[d[10]] + sy, x[d[11]] + sz)
    return s, t, free, w, dist


def _distance_derivatives_gathered(x, dofs, shift):
    """:func:`closest_points_gathered` with the gradient (n, 12) and Hessian (n, 12, 12) [1/m] of the distances."""
    n = dofs.shape[0]
    s_out = np.empty(n)
    t_out = np.empty(n)
    free = np.zeros((n, 2), dtype=np.bool_)
    w_out = np.empty((n, 3))
    dist = np.empty(n)
    grad = np.empty((n, 12))
    hess = np.empty((n, 12, 12))
    p0, p1, q0, q1 = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for k in range(n):
        _gather(x, dofs, shift, k, p0, p1, q0, q1)
        s_out[k], t_out[k], free[k, 0], free[k, 1], w_out[k], dist[k], grad[k], hess[k] = _derivatives_one(
            p0, p1, q0, q1)
    return s_out, t_out, free, w_out, dist, grad, hess


def _penalty_energy(gap, stiffness):
    """The cubic penalty energy of :func:`_normal_local` alone (same terms, same order)."""
    energy = 0.0
    for k in range(gap.shape[0]):
        gk = gap[k]
        if gk >= 0.0:
            continue
        energy += stiffness * (-gk) ** 3 / 3.0
    return energy


def _normal_local(gap, grad, hess, stiffness):
    """Per-pair energy, gradient (n, 12) and Hessian (n, 12, 12) of the cubic penalty on the gaps."""
    n = gap.shape[0]
    energy = 0.0
    g = np.zeros((n, 12))
    h = np.zeros((n, 12, 12))
    for k in range(n):
        gk = gap[k]
        if gk >= 0.0:
            continue
        energy += stiffness * (-gk) ** 3 / 3.0
        force = stiffness * gk * gk
        kn = -2.0 * stiffness * gk
        for i in range(12):
            g[k, i] = -force * grad[k, i]
            for j in range(12):
                h[k, i, j] = kn * grad[k, i] * grad[k, j] - force * hess[k, i, j]
    return energy, g, h


def _friction_local(x, dofs, shift, s, t, c0, u0, nrm, normal_force, mu, kt, order):
    """Per-spring incremental potential, gradient (n, 12) and consistent tangent (n, 12, 12)."""
    n = dofs.shape[0]
    psi_total = 0.0
    g = np.zeros((n, 12) if order >= 1 else (0, 12))
    h = np.zeros((n, 12, 12) if order >= 2 else (0, 12, 12))
    for k in range(n):
        xq = np.empty(12)
        for m in range(12):
            xq[m] = x[dofs[k, m]]
        for c in range(3):
            xq[6 + c] += shift[k, c]
            xq[9 + c] += shift[k, c]
        A = _interp(s[k], t[k])
        P = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                P[i, j] = (1.0 if i == j else 0.0) - nrm[k, i] * nrm[k, j]
        u = _mv(P, u0[k] + _mv(A, xq) - c0[k])
        un = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
        bound = mu * normal_force[k]
        J = _mm(P, A)
        if kt * un <= bound:
            psi_total += 0.5 * kt * un * un
            f = -kt * u
            df = -kt * J
        else:
            uh = u / un
            psi_total += bound * un - bound * bound / (2.0 * kt)
            f = -bound * uh
            Q = np.empty((3, 3))
            for i in range(3):
                for j in range(3):
                    Q[i, j] = (1.0 if i == j else 0.0) - uh[i] * uh[j]
            df = -(bound / un) * _mm(Q, J)
        if order >= 1:
            g[k] = -_tmv(A, f)
        if order >= 2:
            h[k] = -_tmm(A, df)
    return psi_total, g, h


if njit is not None:
    _clamp01 = njit(_clamp01)
    _closest_scalars = njit(_closest_scalars)
    _closest_one = njit(_closest_one)
    _interp = njit(_interp)
    _mm = njit(_mm)
    _tmm = njit(_tmm)
    _mv = njit(_mv)
    _tmv = njit(_tmv)
    _derivatives_one = njit(_derivatives_one)
    _gather = njit(_gather)
    closest_points_gathered = njit(_closest_points_gathered)
    distance_derivatives_gathered = njit(_distance_derivatives_gathered)
    penalty_energy = njit(_penalty_energy)
    normal_local = njit(_normal_local)
    friction_local = njit(_friction_local)
else:  # pragma: no cover
    closest_points_gathered = distance_derivatives_gathered = penalty_energy = normal_local = friction_local = None


def scatter_gradient(ndof: int, dofs: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Sum local gradients (n, 12) into a vector over the ``ndof`` DOFs at ``dofs`` (n, 12)."""
    return np.bincount(dofs.ravel(), weights=local.ravel(), minlength=ndof)


def scatter_hessian(ndof: int, dofs: np.ndarray, local: np.ndarray) -> sp.csr_matrix:
    """Sum local Hessians (n, 12, 12) into an ``ndof`` x ``ndof`` CSR matrix at ``dofs`` (n, 12)."""
    if len(dofs) == 0:
        return sp.csr_matrix((ndof, ndof))
    rows = np.repeat(dofs, 12, axis=1).ravel()
    cols = np.tile(dofs, (1, 12)).ravel()
    return sp.coo_matrix((local.ravel(), (rows, cols)), shape=(ndof, ndof)).tocsr()
