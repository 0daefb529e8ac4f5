"""The stitch lattice of a frame: search, sub-bin refinement, one weighted least-squares fit.

Method (see the README section "Measuring the stitch periodicity"):

1. Search (on a central crop of at least 4 max periods: a crop keeps every peak where the lattice puts it,
   a downsampled copy would fill with aliases): the Hann-windowed spectrum gives the significant peaks,
   each compared with the median power of a ring of bins around it, so that smooth coloured noise or a
   blurred frame never passes.  The two strongest non-collinear peaks span a sublattice of the reciprocal
   lattice; it is grown, one prime-index superlattice at a time, while a coset carries peaks (the
   Fourier-domain check): the result is the coarsest real lattice that explains every strong peak.  A
   Jersey's harmonics outshine its fundamentals and its odd (h + k) harmonics are weak, so the usual wrong
   answers are a half period or the diagonal (1, +-1) half cell; both leave peaks unexplained and are
   grown out of.  The cell is then Lagrange-reduced and fitted to the indexed peaks.
2. Refinement (full resolution): every harmonic h b1 + k b2 of that cell that stands out of the noise is
   located below one bin with the three-point estimator that is exact for a Hann-windowed complex
   exponential, delta = 2 (|X+| - |X-|) / (|X-| + 2 |X0| + |X+|), along x and along y.
3. One weighted least-squares fit of the reciprocal basis (b1, b2) to all refined harmonics (weights: peak
   power over local noise), a1, a2 from its inverse; the one-sigma uncertainty combines the fit covariance
   (scaled by the residuals) with the spread of the same fit over sub-tiles of the frame.

Coordinates: pixel (c, r) of a frame is at (x, y) = (c, r); x to the right, y down.  Lattice vectors are
[x, y] in pixels; a1 is the one nearer the image x axis (the courses), oriented with x >= 0, a2 with y >= 0.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import scipy.fft

from knitrig.analysis.errors import AnalysisInputError

# A peak counts when its power exceeds this multiple of the median power on a ring of bins around it.  For
# pure noise the power in a bin is exponential, so P / median > 60 has probability exp(-60 ln 2) ~ 1e-18
# per bin: no false lattice in noise, while a real harmonic is orders of magnitude above it.
PEAK_SNR_MIN = 60.0
# The fit uses harmonics with at least this peak-to-noise power ratio.
HARMONIC_SNR_MIN = 30.0
MAX_ORDER = 10
# A coarser lattice is taken only if its new peaks reach this fraction of the strongest peak's power (3 % in
# amplitude).  Measured on rendered Jersey frames: the weak (h + k odd) harmonics of a Jersey sit at 1-4 % of
# the strongest harmonic's power; the pixel grid beating with the lattice (moire) makes true but tiny
# super-periods at ~1e-6.  Sampling aliases of the harmonics beyond the Nyquist frequency land exactly on
# coset points when a period is a half-integer number of pixels and are NOT always weak: those of the
# harmonics just above Nyquist are as strong as the ones just below (1.2 % at lx = 19.5 px), so a peak on
# an alias point never opens a coset by itself (grow_reciprocal).
COSET_POWER_MIN = 1e-3
# ... and this fraction for a peak that sits exactly where an alias of the lattice's own harmonics folds.
ALIAS_COSET_POWER_MIN = 5e-3
# ... and two peaks of one coset are enough when together they carry this fraction of the strongest power.
# On the tube-loop family's tuning seeds (tube_render, seeds < 10000) at a fundamental SNR of 15-40 only one
# or two of a Jersey's odd harmonics pass PEAK_SNR_MIN, carrying 2-4 % together, and the rule of three peaks
# or 5 % kept the diagonal half cell (verify_cosets, after the growth, looks for the weaker ones).
COSET_PAIR_POWER_MIN = 1e-2
# The threshold (peak power over the ring median) of a peak looked for at a coset point (verify_cosets).
COSET_VERIFY_SNR = 12.0
# When the two starting peaks already span the lattice found (no coset carried a peak), the strongest peak
# must stand this far above the noise: then odd harmonics down to 0.3 % of it (a Jersey's are 1-4 %) would
# pass COSET_VERIFY_SNR.  Below it the frame is refused: on the tube family's tuning seeds every such frame
# whose fundamental SNR was below ~15 was answered with the diagonal half cell (strongest peak 970-3100 x).
DYNAMIC_RANGE_MIN = 4000.0
_RING_INNER, _RING_OUTER = 4, 9


@dataclass
class PeriodicityResult:
    """Result of a lattice measurement (JSON keys of ``knitrig periodicity`` are the field names).

    lattice_found : bool
    reason : str, why no lattice was found ("" when found)
    a1_px, a2_px : [x, y] lattice vectors in pixels (a1 along the courses, nearer the x axis)
    lx_px, ly_px : |a1|, |a2| in pixels
    angle_deg : angle between a1 and a2 in degrees (90 for a rectangular cell)
    a1_angle_deg : direction of a1 from the image x axis, degrees (y down)
    sigma_lx_px, sigma_ly_px : one-sigma uncertainties of lx_px and ly_px
    quality : fraction of the frame's spectral power (DC excluded) in the lattice harmonics, 0..1
    n_harmonics : harmonics used in the fit
    lx_mm, ly_mm, sigma_lx_mm, sigma_ly_mm : the same in mm when a scale is known, else None
    pixel_mm : the scale used (mm per pixel) or None
    frame : "raw" (image pixels) or "rectified" (pixels of the calibration's rectified frame)
    """

    lattice_found: bool
    reason: str = ""
    a1_px: list[float] | None = None
    a2_px: list[float] | None = None
    lx_px: float | None = None
    ly_px: float | None = None
    angle_deg: float | None = None
    a1_angle_deg: float | None = None
    sigma_lx_px: float | None = None
    sigma_ly_px: float | None = None
    quality: float = 0.0
    n_harmonics: int = 0
    lx_mm: float | None = None
    ly_mm: float | None = None
    sigma_lx_mm: float | None = None
    sigma_ly_mm: float | None = None
    pixel_mm: float | None = None
    frame: str = "raw"
    extra: dict = field(default_factory=dict)

    def to_json_dict(self) -> dict:
        """A JSON-ready dict (floats, lists, None)."""
        out = asdict(self)
        extra = out.pop("extra")
        out.update(extra)
        return out

    def lattice(self) -> tuple[np.ndarray, np.ndarray]:
        """(a1, a2) as arrays; raises AnalysisInputError when no lattice was found."""
        if not self.lattice_found:
            raise AnalysisInputError(f"no lattice in this result: {self.reason}")
        return np.asarray(self.a1_px, float), np.asarray(self.a2_px, float)


def no_lattice(reason: str, **fields) -> PeriodicityResult:
    return PeriodicityResult(lattice_found=False, reason=reason, **fields)


# ----------------------------------------------------------------------------------------------------
# input handling


def as_grey(frame: np.ndarray) -> np.ndarray:
    """A frame (grey or colour, uint8/uint16/float) as a float32 grey image; raises on anything else."""
    arr = np.asarray(frame)
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise AnalysisInputError(f"frame dtype {arr.dtype} not supported: use uint8, uint16 or float")
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        arr = cv2.cvtColor(arr.astype(np.float32), cv2.COLOR_BGR2GRAY if arr.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise AnalysisInputError(f"frame shape {arr.shape} not supported: need (H, W), (H, W, 3) or (H, W, 4)")
    if min(arr.shape) < 32:
        raise AnalysisInputError(f"frame {arr.shape} too small: need at least 32 x 32 pixels")
    arr = arr.astype(np.float32, copy=False)
    if not np.all(np.isfinite(arr)):
        raise AnalysisInputError("frame holds NaN or infinite values")
    return arr


def _crop(img: np.ndarray, mask: np.ndarray | None, roi) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != img.shape:
            raise AnalysisInputError(f"mask shape {mask.shape} differs from the frame's {img.shape}")
        mask = mask.astype(bool)
    if roi is None:
        return img, mask, np.zeros(2)
    try:
        x0, y0, x1, y1 = (int(round(float(v))) for v in roi)
    except (TypeError, ValueError) as exc:
        raise AnalysisInputError(f"roi {roi!r} must be four numbers x0, y0, x1, y1 (pixels)") from exc
    h, w = img.shape
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h) or x1 - x0 < 32 or y1 - y0 < 32:
        raise AnalysisInputError(
            f"roi {roi!r} must satisfy 0 <= x0 < x1 <= {w}, 0 <= y0 < y1 <= {h} and span at least 32 px"
        )
    sub = img[y0:y1, x0:x1]
    return sub, (None if mask is None else mask[y0:y1, x0:x1]), np.array([x0, y0], float)


# ----------------------------------------------------------------------------------------------------
# spectrum


class _Spectrum:
    """Hann-windowed real FFT of one (masked) image, with lookups in both half-planes."""

    def __init__(self, img: np.ndarray, mask: np.ndarray | None, window_cache: dict | None = None):
        h, w = img.shape
        self.h, self.w = h, w
        key = (h, w)
        if window_cache is not None and key in window_cache:
            win = window_cache[key]
        else:
            wy = np.hanning(h + 2)[1:-1].astype(np.float32)
            wx = np.hanning(w + 2)[1:-1].astype(np.float32)
            win = wy[:, None] * wx[None, :]
            if window_cache is not None:
                window_cache[key] = win
        if mask is not None:
            m = mask.astype(np.float32)
            if not m.all():
                # A feathered mask: hard edges would spread each peak over many bins.
                m = cv2.GaussianBlur(cv2.erode(m, np.ones((3, 3), np.uint8)), (0, 0), 2.0)
            win = win * m
        wsum = float(win.sum())
        if wsum <= 0:
            raise AnalysisInputError("the mask leaves no visible pixel in the region of interest")
        mean = float((img * win).sum()) / wsum
        self.weight_sum = wsum
        self.F = scipy.fft.rfft2((img - mean) * win, workers=1)
        self.P = (self.F.real**2 + self.F.imag**2).astype(np.float64)
        self.total_power = float(self.P[:, 1:].sum() * 2 + self.P[:, 0].sum())

    def power(self, kx: np.ndarray, ky: np.ndarray) -> np.ndarray:
        """Power at integer bins (kx may be negative; conjugate symmetry of a real image)."""
        kx = (np.asarray(kx) + self.w // 2) % self.w - self.w // 2
        ky = np.asarray(ky)
        neg = kx < 0
        kxx = np.where(neg, -kx, kx)
        kyy = np.where(neg, -ky, ky) % self.h
        return self.P[kyy, kxx]

    def bins_of(self, q: np.ndarray) -> np.ndarray:
        """Frequencies (..., 2) in cycles/px [fx, fy] -> fractional bins (..., 2) [kx, ky]."""
        q = np.asarray(q, float)
        return np.stack([q[..., 0] * self.w, q[..., 1] * self.h], axis=-1)

    def peaks_near(self, kx: np.ndarray, ky: np.ndarray, climb: int = 1):
        """Local spectral maxima near integer bins, below one bin (vectorised).

        Each start bin climbs at most ``climb`` steps to a larger neighbour; at a local maximum the
        position is interpolated along x and along y with the three-point formula that is exact for a
        Hann-windowed complex exponential.  Returns fractional bins kx, ky, the peak power, the median
        power of the ring of bins at radius 4..9 around it (the local noise) and a flag "is a local max".
        """
        kx = np.asarray(kx, int).copy()
        ky = np.asarray(ky, int).copy()
        for it in range(climb + 1):
            p9 = self.power(kx[:, None] + _OFF_X, ky[:, None] + _OFF_Y)
            arg = p9.argmax(axis=1)
            if it == climb:
                break
            kx += _OFF_X[arg]
            ky += _OFF_Y[arg]
        ok = arg == 4
        mag = np.sqrt(p9)
        xm, x0, xp, ym, yp = mag[:, 3], mag[:, 4], mag[:, 5], mag[:, 1], mag[:, 7]
        with np.errstate(invalid="ignore", divide="ignore"):
            dx = np.nan_to_num(2.0 * (xp - xm) / (xm + 2.0 * x0 + xp))
            dy = np.nan_to_num(2.0 * (yp - ym) / (ym + 2.0 * x0 + yp))
        noise = np.median(self.power(kx[:, None] + _RING_X, ky[:, None] + _RING_Y), axis=1) + 1e-30
        return kx + dx, ky + dy, p9[:, 4], noise, ok


def _ring_offsets():
    r = np.arange(-_RING_OUTER, _RING_OUTER + 1)
    dx, dy = np.meshgrid(r, r)
    d2 = dx**2 + dy**2
    sel = (d2 >= _RING_INNER**2) & (d2 <= _RING_OUTER**2)
    return dx[sel], dy[sel]


_OFF_X = np.array([-1, 0, 1, -1, 0, 1, -1, 0, 1])
_OFF_Y = np.array([-1, -1, -1, 0, 0, 0, 1, 1, 1])
_RING_X, _RING_Y = _ring_offsets()


# ----------------------------------------------------------------------------------------------------
# lattice algebra


def reciprocal(a1: np.ndarray, a2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reciprocal basis (cycles/px): b_i . a_j = delta_ij."""
    inv = np.linalg.inv(np.column_stack([a1, a2]))
    return inv[0], inv[1]


def reduce_basis(a1: np.ndarray, a2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lagrange-Gauss reduction: the two shortest vectors spanning the same lattice."""
    u, v = np.asarray(a1, float).copy(), np.asarray(a2, float).copy()
    for _ in range(64):
        if u @ u > v @ v:
            u, v = v, u
        m = round(float(u @ v) / float(u @ u))
        if m == 0:
            break
        v = v - m * u
    return u, v


def canonical_basis(a1: np.ndarray, a2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reduced basis named as the package does: a1 nearer the x axis with x >= 0, a2 with y >= 0."""
    u, v = reduce_basis(a1, a2)
    if abs(v[0]) / np.hypot(*v) > abs(u[0]) / np.hypot(*u):
        u, v = v, u
    if u[0] < 0 or (u[0] == 0 and u[1] < 0):
        u = -u
    if v[1] < 0 or (v[1] == 0 and v[0] < 0):
        v = -v
    return u, v


# ----------------------------------------------------------------------------------------------------
# search


def _peak_record(spec: _Spectrum, q: np.ndarray, snr: float, power: float, p_ref: float, why: str) -> dict:
    """One spectral peak as the JSON record of a refusal shows it."""
    f = float(np.hypot(*q))
    return {"freq_cpx": [round(float(q[0]), 6), round(float(q[1]), 6)],
            "period_px": round(1.0 / f, 3) if f > 0 else None,
            "snr": round(float(snr), 2), "power_rel": float(f"{power / max(p_ref, 1e-30):.3g}"), "why": why}


def _significant_peaks(spec: _Spectrum, max_peaks: int = 80,
                       diagnostics: dict | None = None) -> list[tuple[np.ndarray, float, float]]:
    """Significant local maxima of the half-plane spectrum: [(q cycles/px, snr, power)], strongest first.

    With ``diagnostics`` (a dict), the strongest local maxima that fell below PEAK_SNR_MIN are listed
    under ``"peaks_rejected"`` (the refusal's evidence).
    """
    P = spec.P
    h = spec.h
    n_cand = min(P.size, 4000)
    flat = np.argpartition(P.ravel(), -n_cand)[-n_cand:]
    flat = flat[np.argsort(P.ravel()[flat])[::-1]]
    ky, kx = np.divmod(flat, P.shape[1])
    ky = np.where(ky <= h // 2, ky, ky - h)
    keep = (kx * kx + ky * ky >= 9) & ~((kx == 0) & (ky < 0))
    kx, ky = kx[keep], ky[keep]
    fx, fy, p0, noise, ok = spec.peaks_near(kx, ky, climb=0)
    snr = p0 / noise
    sel = np.nonzero(ok & (snr >= PEAK_SNR_MIN))[0][:max_peaks]
    if diagnostics is not None:
        below = np.nonzero(ok & (snr < PEAK_SNR_MIN))[0]
        below = below[np.argsort(snr[below])[::-1][:6]]
        p_ref = float(p0[sel].max()) if len(sel) else float(p0[below].max()) if len(below) else 1.0
        diagnostics["peaks_rejected"] = [
            _peak_record(spec, np.array([fx[i] / spec.w, fy[i] / spec.h]), snr[i], p0[i], p_ref,
                         f"power {snr[i]:.1f} x the ring median, below PEAK_SNR_MIN = {PEAK_SNR_MIN:g}")
            for i in below]
    return [(np.array([fx[i] / spec.w, fy[i] / spec.h]), float(snr[i]), float(p0[i])) for i in sel]


def fit_reciprocal(
    qs: np.ndarray, hk: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Weighted least squares q_m = h_m b1 + k_m b2.

    Returns b1, b2, the 4 x 4 covariance of (b1x, b2x, b1y, b2y), and the RMS weighted residual
    (cycles/px).  The covariance is scaled by the reduced chi-square of the residuals.
    """
    M = hk.astype(float)
    W = weights / weights.max()
    MtW = M.T * W
    N = MtW @ M
    Ninv = np.linalg.inv(N)
    bx = Ninv @ (MtW @ qs[:, 0])
    by = Ninv @ (MtW @ qs[:, 1])
    rx = qs[:, 0] - M @ bx
    ry = qs[:, 1] - M @ by
    dof = max(2 * len(qs) - 4, 1)
    s2 = float((W * (rx**2 + ry**2)).sum()) / dof
    cov = np.zeros((4, 4))
    cov[:2, :2] = Ninv * s2
    cov[2:, 2:] = Ninv * s2
    b1 = np.array([bx[0], by[0]])
    b2 = np.array([bx[1], by[1]])
    return b1, b2, cov, math.sqrt(s2)


def _lengths_from_b(p: np.ndarray) -> np.ndarray:
    b1 = np.array([p[0], p[2]])
    b2 = np.array([p[1], p[3]])
    A = np.linalg.inv(np.vstack([b1, b2]))
    return np.array([np.hypot(*A[:, 0]), np.hypot(*A[:, 1])])


def _length_sigmas(b1: np.ndarray, b2: np.ndarray, cov: np.ndarray) -> np.ndarray:
    p = np.array([b1[0], b2[0], b1[1], b2[1]])
    J = np.zeros((2, 4))
    for i in range(4):
        dp = np.zeros(4)
        dp[i] = 1e-7 * max(np.abs(p).max(), 1e-3)
        J[:, i] = (_lengths_from_b(p + dp) - _lengths_from_b(p - dp)) / (2 * dp[i])
    return np.sqrt(np.maximum(np.diag(J @ cov @ J.T), 0.0))


def _harmonic_table(b1: np.ndarray, b2: np.ndarray, max_order: int, shift=(0.0, 0.0), max_freq: float = 0.45):
    """Half-plane harmonics (h + s0) b1 + (k + s1) b2 of order <= max_order below max_freq: (hk, q)."""
    r = np.arange(-max_order, max_order + 1)
    hh, kk = np.meshgrid(r, r, indexing="ij")
    hh, kk = hh.ravel() + shift[0], kk.ravel() + shift[1]
    q = hh[:, None] * b1 + kk[:, None] * b2
    sel = (np.abs(hh) + np.abs(kk) <= max_order) & ((q[:, 0] > 0) | ((q[:, 0] == 0) & (q[:, 1] > 0)))
    sel &= (np.abs(q[:, 0]) <= max_freq) & (np.abs(q[:, 1]) <= max_freq)
    return np.column_stack([hh[sel], kk[sel]]), q[sel]


def _alias_bins(scale: np.ndarray, b1: np.ndarray, b2: np.ndarray, max_freq: float = 0.8) -> np.ndarray:
    """Bins (n, 2) where the harmonics just above the Nyquist frequency fold back (half-plane).

    Only the first band (up to ``max_freq`` cycles/px) matters: the harmonics beyond are too weak to
    fake a peak, and folding all orders would cover every bin of the spectrum.  A fold within a bin of the
    kx = 0 line is given with both signs: there the half plane a peak is reported in depends on a kx of
    round-off size (a course of 9.5 px put the fold of its 5th harmonic at (+1e-6, -0.474) cycles/px and the
    peak at (0, +0.474); taken for a clear peak, it doubled the course to 19 px).
    """
    n1 = int(max_freq / max(np.hypot(*b1), 1e-9) * 2) + 2
    n2 = int(max_freq / max(np.hypot(*b2), 1e-9) * 2) + 2
    hh, kk = np.meshgrid(np.arange(-n1, n1 + 1), np.arange(-n2, n2 + 1), indexing="ij")
    q = hh.reshape(-1, 1) * b1 + kk.reshape(-1, 1) * b2
    q = q[(np.abs(q[:, 0]) <= max_freq) & (np.abs(q[:, 1]) <= max_freq)]
    outside = (np.abs(q[:, 0]) > 0.5) | (np.abs(q[:, 1]) > 0.5)
    folded = (q[outside] + 0.5) % 1.0 - 0.5
    folded = np.where(folded[:, :1] < 0, -folded, folded) * scale
    on_axis = np.abs(folded[:, 0]) < 1.0
    return np.vstack([folded, -folded[on_axis]])


def _coset_reps(p: int) -> list[tuple[int, int]]:
    """One generator (i, j) per index-p superlattice of Z^2 (p prime): (1, 0), (0, 1), (1, 1) ... (1, p-1)."""
    return [(0, 1)] + [(1, j) for j in range(p)]


def grow_reciprocal(qs: np.ndarray, power: np.ndarray, shape: tuple[int, int], B: np.ndarray) -> np.ndarray:
    """The coarsest lattice explaining every strong peak: grow a reciprocal sublattice to the peaks' Z-span.

    ``B`` (rows b1, b2, cycles/px) spans two strong peaks, hence a sublattice of the true reciprocal
    lattice.  Every superlattice of prime index p in (2, 3) is tried; the one whose new points carry the
    most peak power is taken (at least three peaks, each of COSET_POWER_MIN of the strongest and within
    0.25 bin of its point, or fewer that together carry 5 % of the strongest power), and the search
    repeats until no coset carries peaks.  Indices 4, 6, 8, 9 ... are reached in steps; 5 and 7 are left
    out: the start spans low orders, and a family of moire sidebands at a near-rational offset can fake
    a large prime index.  Peaks off every such coset
    (moire) explain nothing and are left.  Peaks within a bin of where the current lattice's harmonics
    above the Nyquist frequency fold back do not count: a period of 27.6 px puts all the aliases of the
    x fold near the (3/5, .) coset, some at 2 % of the strongest power.  A peak exactly on an alias point
    (< 0.05 bin: integer or half-integer periods in pixels) counts only if it is strong
    (ALIAS_COSET_POWER_MIN), and only for a coset that also holds a peak away from every fold: with
    integer periods the weak odd harmonics of a Jersey (1-4 %) sit exactly where aliases fold, but the
    low-order ones lie off the folds; with half-integer periods the aliases of the harmonics just above
    Nyquist reach ~1 % and sit exactly on the coset of the doubled cell (19.5 px grew to 39 px), with no
    peak of that coset anywhere else.
    """
    h, w = shape
    scale = np.array([w, h], float)
    p_ref = float(power.max())
    weak_ok = power >= COSET_POWER_MIN * p_ref
    kx_ky = qs * scale

    def off_bins(c: np.ndarray, basis: np.ndarray) -> np.ndarray:
        r = c - np.round(c)
        return np.hypot(*((r @ basis) * scale).T)

    for _ in range(10):
        c = np.linalg.solve(B.T, qs.T).T
        on = off_bins(c, B) < 0.25
        # The folds of the lattice, not of the basis: counted in a long, skewed basis (the growth makes them)
        # the low orders are missed, and their aliases (on the doubled cell's coset when a period is a
        # half-integer in pixels) passed as clear peaks (a 9.5 px course grew to 19 px).
        alias = _alias_bins(scale, *reduce_basis(B[0], B[1]))
        d2 = ((kx_ky[:, None, :] - alias[None, :, :]) ** 2).sum(axis=2).min(axis=1) if len(alias) else None
        if d2 is None:
            usable = weak_ok
            clear = weak_ok
        else:
            exact = d2 < 0.05**2
            clear = weak_ok & (d2 > 1.0)
            usable = clear | (exact & (power >= ALIAS_COSET_POWER_MIN * p_ref))
        best = None
        for p in (2, 3):
            for i, j in _coset_reps(p):
                sft = np.array([i, j], float) / p
                hit = np.zeros(len(qs), bool)
                for m in range(1, p):
                    hit |= off_bins(c - m * sft, B) < 0.25
                hit &= ~on
                sel = hit & usable
                if not (hit & clear).any():
                    # Peaks on alias points alone are no evidence for a coset: the aliases of the harmonics
                    # just above the Nyquist frequency are as strong as those just below it (1 % of the
                    # strongest at 19.5 px) and land exactly on a coset when a period is a half-integer.
                    continue
                score = float(power[sel].sum())
                if sel.sum() >= 3 or (sel.sum() >= 2 and score >= COSET_PAIR_POWER_MIN * p_ref) or \
                        (sel.sum() >= 1 and score >= 0.05 * p_ref):
                    if best is None or score > best[0]:
                        best = (score, p, i, j)
        if best is None:
            break
        _, p, i, j = best
        u, v = _hnf2(np.array([[p, 0], [0, p], [i, j]]))
        B = np.vstack([u, v]) / p @ B
    return B


def verify_cosets(spec: _Spectrum, B: np.ndarray, p_ref: float,
                  max_order: int = 4) -> tuple[np.ndarray, list[tuple[np.ndarray, float, float]]]:
    """Grow the reciprocal lattice B where its index-2 and index-3 cosets carry peaks too weak for the search.

    At a low fundamental SNR only one of a Jersey's weak odd harmonics passes PEAK_SNR_MIN, and the
    search stops at the diagonal half cell.  Here the coset points are known, so each is tested where it
    must be, at a lower threshold: a local maximum within one bin of the point, COSET_VERIFY_SNR times the
    ring median and COSET_POWER_MIN of the strongest peak (which keeps the aliases and moire of a clean
    frame out; points within a bin of a fold of the lattice's own harmonics are skipped).  A coset is
    taken when at least two of its points pass; for white noise each passes with probability
    2^-COSET_VERIFY_SNR, so two chance hits among the <= 60 points of a coset happen < 1e-4 of the time.
    Returns the grown B and the peaks found on the cosets taken ([(q cycles/px, snr, power)]), which the
    indexing must see (it reduces the cell to the Z-span of the peaks' indices).
    """
    found: list[tuple[np.ndarray, float, float]] = []
    scale = np.array([spec.w, spec.h], float)
    for _ in range(4):
        # A reduced basis: orders and alias folds counted in a long, skewed one would miss the low orders.
        B = np.vstack(reduce_basis(B[0], B[1]))
        alias = _alias_bins(scale, B[0], B[1])
        best = None
        for p in (2, 3):
            for i, j in _coset_reps(p):
                sft = np.array([i, j], float) / p
                hk, q = _harmonic_table(B[0], B[1], max_order, shift=(sft[0], sft[1]))
                k = spec.bins_of(q)
                keep = (k**2).sum(axis=1) >= 9
                if len(alias):
                    keep &= ((k[:, None, :] - alias[None]) ** 2).sum(axis=2).min(axis=1) > 1.0
                k = k[keep]
                if len(k) < 2:
                    continue
                fx, fy, p0, noise, ok = spec.peaks_near(np.round(k[:, 0]), np.round(k[:, 1]), climb=1)
                hit = ok & (np.abs(fx - k[:, 0]) <= 1.0) & (np.abs(fy - k[:, 1]) <= 1.0)
                hit &= (p0 >= COSET_VERIFY_SNR * noise) & (p0 >= COSET_POWER_MIN * p_ref)
                if hit.sum() >= 2:
                    score = float(p0[hit].sum())
                    if best is None or score > best[0]:
                        pk = [(np.array([fx[m] / spec.w, fy[m] / spec.h]), float(p0[m] / noise[m]), float(p0[m]))
                              for m in np.nonzero(hit)[0]]
                        best = (score, p, i, j, pk)
        if best is None:
            return B, found
        _, p, i, j, pk = best
        found += pk
        u, v = _hnf2(np.array([[p, 0], [0, p], [i, j]]))
        B = np.vstack([u, v]) / p @ B
    return B, found


def search_lattice(
    img: np.ndarray, mask: np.ndarray | None, min_period_px: float, max_period_px: float,
    diagnostics: dict | None = None,
) -> tuple[np.ndarray, np.ndarray] | str:
    """Full search on one image: the primitive cell (a1, a2) in pixels, or the reason why none.

    ``diagnostics`` (a dict, optional) receives ``peaks_found`` (the significant peaks, strongest first,
    at most 12) and ``peaks_rejected`` (the strongest local maxima below the significance threshold).
    """
    spec = _Spectrum(img, mask)
    peaks = _significant_peaks(spec, diagnostics=diagnostics)
    if diagnostics is not None and peaks:
        p_ref = max(p for *_, p in peaks)
        diagnostics["peaks_found"] = [_peak_record(spec, q, snr, p, p_ref, "significant")
                                      for q, snr, p in peaks[:12]]
    if len(peaks) < 2:
        return "no significant spectral peak: no periodic pattern (blank, noise or out of focus?)"
    qs = np.array([q for q, *_ in peaks])
    power = np.array([p for *_, p in peaks])
    # Start from low orders (the shortest strong peaks), so that the start spans a sublattice of small
    # index (usually 2): fewer growth steps, fewer chances for moire to fake one.
    freq = np.hypot(qs[:, 0], qs[:, 1])
    first = [k for k in np.argsort(freq) if power[k] >= 0.25 * power.max()]
    p1 = qs[first[0]]
    p2 = None
    # The shortest fairly strong peak off p1's line, else the strongest one off it.
    for ranking, floor in ((np.argsort(freq), 0.05), (np.argsort(power)[::-1], 0.0)):
        for k in ranking:
            q = qs[k]
            if power[k] >= floor * power.max() and \
                    abs(p1[0] * q[1] - p1[1] * q[0]) > 0.2 * np.hypot(*p1) * np.hypot(*q):
                p2 = q
                break
        if p2 is not None:
            break
    if p2 is None:
        return "all spectral peaks lie on one line: a 1D pattern, not a 2D lattice"
    B0 = np.vstack([p1, p2])
    B, coset_peaks = verify_cosets(spec, grow_reciprocal(qs, power, (spec.h, spec.w), B0), float(power.max()))
    top_snr = max(s for _, s, _ in peaks)
    if abs(np.linalg.det(B)) > 0.999 * abs(np.linalg.det(B0)) and top_snr < DYNAMIC_RANGE_MIN:
        return (f"ambiguous cell: the strongest spectral peak is only {top_snr:.0f} x the noise (need "
                f"{DYNAMIC_RANGE_MIN:g} when no peak shows the finer reciprocal lattice), so a Jersey's weak odd "
                "harmonics could hide in the noise and the cell could not be told from its diagonal half cell")
    A = np.linalg.inv(B)
    a1, a2 = _index_and_fit(peaks + coset_peaks, *canonical_basis(A[:, 0], A[:, 1]))
    if a1 is None:
        return "the spectral peaks do not span two lattice directions"
    longest = max(np.hypot(*a1), np.hypot(*a2))
    if longest > max_period_px:
        return f"the lattice found has a period of {longest:.1f} px, above max_period_px={max_period_px:.1f}"
    return a1, a2


def _hnf2(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Hermite basis ((p, q), (0, r)) of the integer lattice spanned by rows (n, 2); None if rank < 2."""
    first = None
    zero_first: list[int] = []
    for h, k in np.asarray(rows, dtype=np.int64).tolist():
        if h == 0:
            zero_first.append(k)
            continue
        if first is None:
            first = [h, k]
            continue
        r = [h, k]
        while r[0] != 0:
            quo = first[0] // r[0]
            first, r = r, [first[0] - quo * r[0], first[1] - quo * r[1]]
        zero_first.append(r[1])
    g = 0
    for k in zero_first:
        g = math.gcd(g, abs(int(k)))
    if first is None or g == 0:
        return None
    return np.array(first, float), np.array([0.0, float(g)])


def _index_and_fit(peaks, a1: np.ndarray, a2: np.ndarray):
    """Index every significant peak on the cell (a1, a2), make the cell primitive, fit it to the peaks.

    Primitive: if the indices of all explained peaks span only a sub-lattice of Z^2 (e.g. every k even),
    the cell is a multiple of the true one; the Z-span (Hermite basis) of the indices gives the true one.
    """
    qs = np.array([q for q, *_ in peaks])
    snr = np.array([s for _, s, *_ in peaks])
    for _ in range(3):
        b1, b2 = reciprocal(a1, a2)
        hk_f = np.linalg.solve(np.vstack([b1, b2]).T, qs.T).T
        hk = np.round(hk_f)
        good = np.all(np.abs(hk_f - hk) < 0.15, axis=1)
        if good.sum() < 3 or np.linalg.matrix_rank(hk[good]) < 2:
            return None, None
        span = _hnf2(hk[good])
        if span is None:
            return None, None
        u, v = span
        if abs(u[0] * v[1] - u[1] * v[0]) > 1.5:
            c1, c2 = u[0] * b1 + u[1] * b2, v[0] * b1 + v[1] * b2
            A = np.linalg.inv(np.vstack([c1, c2]))
            a1, a2 = canonical_basis(A[:, 0], A[:, 1])
            continue
        b1, b2, _, _ = fit_reciprocal(qs[good], hk[good], snr[good])
        A = np.linalg.inv(np.vstack([b1, b2]))
        return canonical_basis(A[:, 0], A[:, 1])
    return None, None


# ----------------------------------------------------------------------------------------------------
# refinement


@dataclass
class _Fit:
    a1: np.ndarray
    a2: np.ndarray
    sigma: np.ndarray  # (sigma_lx, sigma_ly) from the fit covariance
    n: int
    quality: float
    rms_bins: float


def refine_lattice(
    img: np.ndarray,
    mask: np.ndarray | None,
    a1: np.ndarray,
    a2: np.ndarray,
    *,
    max_order: int = MAX_ORDER,
    max_freq: float = 0.45,
    window_cache: dict | None = None,
    diagnostics: dict | None = None,
) -> _Fit | str:
    """Refine a lattice guess on one image: every significant harmonic below one bin, one WLS fit.

    On failure, ``diagnostics`` (a dict, optional) receives ``harmonics_rejected``: the lowest-order
    predicted harmonics with what was found there.
    """
    spec = _Spectrum(img, mask, window_cache)
    h, w = spec.h, spec.w
    b1, b2 = reciprocal(np.asarray(a1, float), np.asarray(a2, float))
    for _pass in range(2):
        hk, q = _harmonic_table(b1, b2, max_order, max_freq=max_freq)
        k = spec.bins_of(q)
        far = (k**2).sum(axis=1) >= 9
        hk, k = hk[far], k[far]
        if len(k) < 3:
            return "the lattice has fewer than 3 harmonics below the Nyquist frequency"
        fx, fy, p0, noise, ok = spec.peaks_near(np.round(k[:, 0]), np.round(k[:, 1]), climb=1)
        good = ok & (np.abs(fx - k[:, 0]) <= 1.0) & (np.abs(fy - k[:, 1]) <= 1.0)
        good &= p0 >= HARMONIC_SNR_MIN * noise
        if good.sum() < 3 and diagnostics is not None:
            order = np.argsort(np.abs(hk).sum(axis=1))[:8]
            p_ref = float(p0.max())
            diagnostics["harmonics_rejected"] = [
                dict(_peak_record(spec, k[m] / np.array([w, h]), p0[m] / noise[m], p0[m], p_ref,
                                  "used" if good[m] else
                                  "no local maximum within one bin of the prediction" if not ok[m] else
                                  f"power {p0[m] / noise[m]:.1f} x the ring median, below HARMONIC_SNR_MIN = "
                                  f"{HARMONIC_SNR_MIN:g}"), hk=[int(hk[m, 0]), int(hk[m, 1])])
                for m in order]
        if good.sum() < 3:
            return f"only {int(good.sum())} lattice harmonics stand out of the noise (need 3)"
        hk_a = hk[good]
        if np.linalg.matrix_rank(hk_a) < 2:
            return "the harmonics found span only one lattice direction"
        qs_a = np.column_stack([fx[good] / w, fy[good] / h])
        w_a = (p0 / noise)[good]
        b1, b2, cov, rms = fit_reciprocal(qs_a, hk_a, w_a)
    ikx = np.round(fx[good]).astype(int)
    iky = np.round(fy[good]).astype(int)
    peak_power = 2.0 * float(spec.power(ikx[:, None] + _OFF_X, iky[:, None] + _OFF_Y).sum())
    A = np.linalg.inv(np.vstack([b1, b2]))
    sig = _length_sigmas(b1, b2, cov)
    quality = min(peak_power / max(spec.total_power, 1e-30), 1.0)
    return _Fit(A[:, 0], A[:, 1], sig, int(good.sum()), quality, rms * max(h, w))


def _subtile_spread(img, mask, a1, a2, n_side: int, window_cache=None) -> np.ndarray | None:
    """Standard error of (lx, ly) from the spread of the fit over n_side x n_side sub-tiles."""
    h, w = img.shape
    ys = np.linspace(0, h, n_side + 1).astype(int)
    xs = np.linspace(0, w, n_side + 1).astype(int)
    vals = []
    for i in range(n_side):
        for j in range(n_side):
            sub = img[ys[i]: ys[i + 1], xs[j]: xs[j + 1]]
            msub = None if mask is None else mask[ys[i]: ys[i + 1], xs[j]: xs[j + 1]]
            if msub is not None and msub.mean() < 0.5:
                continue
            fit = refine_lattice(sub, msub, a1, a2, window_cache=window_cache)
            if isinstance(fit, str):
                continue
            ua, ub = canonical_basis(fit.a1, fit.a2)
            vals.append([np.hypot(*ua), np.hypot(*ub)])
    if len(vals) < 3:
        return None
    v = np.array(vals)
    return v.std(axis=0, ddof=1) / math.sqrt(len(v))


def _result_from_fit(fit: _Fit, spread: np.ndarray | None, pixel_mm: float | None, frame: str,
                     extra: dict | None = None) -> PeriodicityResult:
    a1, a2 = canonical_basis(fit.a1, fit.a2)
    sig = fit.sigma.copy()
    if spread is not None:
        sig = np.sqrt(sig**2 + spread**2)
    lx, ly = float(np.hypot(*a1)), float(np.hypot(*a2))
    cosang = float(a1 @ a2) / (lx * ly)
    res = PeriodicityResult(
        lattice_found=True,
        a1_px=[float(a1[0]), float(a1[1])],
        a2_px=[float(a2[0]), float(a2[1])],
        lx_px=lx,
        ly_px=ly,
        angle_deg=math.degrees(math.acos(max(-1.0, min(1.0, cosang)))),
        a1_angle_deg=math.degrees(math.atan2(a1[1], a1[0])),
        sigma_lx_px=float(sig[0]),
        sigma_ly_px=float(sig[1]),
        quality=float(fit.quality),
        n_harmonics=int(fit.n),
        pixel_mm=pixel_mm,
        frame=frame,
        extra=dict(extra or {}),
    )
    if pixel_mm is not None:
        res.lx_mm, res.ly_mm = lx * pixel_mm, ly * pixel_mm
        res.sigma_lx_mm, res.sigma_ly_mm = float(sig[0]) * pixel_mm, float(sig[1]) * pixel_mm
    return res


def flatten_light(img: np.ndarray, mask: np.ndarray | None, a1: np.ndarray, a2: np.ndarray) -> np.ndarray:
    """Divide out uneven light: the frame over its local mean (a box of ~3 cells, applied twice).

    Light multiplies the fabric's pattern by a slow field; windowed, that field skews every peak the same
    way and biases the sub-bin positions coherently over the frame (and over the sub-tiles, so the spread
    would not show it).  The local mean follows the light, and what it leaves is periodic on the lattice
    itself, which moves no peak.
    """
    size = int(max(3.0 * max(np.hypot(*a1), np.hypot(*a2)), 9.0)) | 1
    if mask is None:
        mean = cv2.blur(cv2.blur(img, (size, size)), (size, size))
    else:
        m = mask.astype(np.float32)
        num = cv2.blur(cv2.blur(img * m, (size, size)), (size, size))
        den = cv2.blur(cv2.blur(m, (size, size)), (size, size))
        mean = num / np.maximum(den, 1e-3)
    floor = max(float(np.percentile(mean, 99)) * 1e-3, 1e-6)
    return img / np.maximum(mean, floor)


def _check_scale(pixel_mm) -> float | None:
    if pixel_mm is None:
        return None
    try:
        v = float(pixel_mm)
    except (TypeError, ValueError) as exc:
        raise AnalysisInputError(f"pixel_mm={pixel_mm!r} must be a positive number (mm per pixel)") from exc
    if not (math.isfinite(v) and v > 0):
        raise AnalysisInputError(f"pixel_mm={pixel_mm!r} must be a positive finite number (mm per pixel)")
    return v


def _search_crop(img: np.ndarray, mask: np.ndarray | None, max_period_px: float):
    """The central part of the region that the search needs (>= 4 max periods a side, >= 384 px).

    Cropping, not downsampling: a downsampled Jersey frame is full of aliased harmonics that belong to no
    lattice, while a crop keeps every peak where the lattice puts it.
    """
    h, w = img.shape
    side = int(max(384, math.ceil(4 * max_period_px)))
    ch, cw = min(h, side), min(w, int(side * 1.5))
    y0, x0 = (h - ch) // 2, (w - cw) // 2
    sub_mask = None if mask is None else mask[y0: y0 + ch, x0: x0 + cw]
    if sub_mask is not None and sub_mask.mean() < 0.5:
        return img, mask
    return img[y0: y0 + ch, x0: x0 + cw], sub_mask


def _refusal(reason: str, diag: dict, scale, frame_kind: str) -> PeriodicityResult:
    """A no-lattice result that carries its evidence beside ``reason`` (JSON keys ``peaks_found``,
    ``peaks_rejected``, and after a failed refinement ``lattice_rejected_px``, ``harmonics_rejected``)."""
    extra = {"peaks_found": diag.get("peaks_found", []), "peaks_rejected": diag.get("peaks_rejected", [])}
    for key in ("lattice_rejected_px", "harmonics_rejected"):
        if key in diag:
            extra[key] = diag[key]
    return no_lattice(reason, pixel_mm=scale, frame=frame_kind, extra=extra)


def measure_periodicity(
    frame: np.ndarray,
    *,
    roi: tuple[float, float, float, float] | None = None,
    mask: np.ndarray | None = None,
    pixel_mm: float | None = None,
    calibration=None,
    min_period_px: float = 5.0,
    max_period_px: float | None = None,
    subtiles: int = 2,
) -> PeriodicityResult:
    """Measure the stitch lattice of one frame (full search, then sub-bin refinement).

    Parameters
    ----------
    frame : ndarray
        Grey (H, W) or colour (H, W, 3|4, BGR as OpenCV reads it) frame, uint8, uint16 or float.
    roi : (x0, y0, x1, y1), optional
        Region of interest in pixels (of the rectified frame when a calibration is given).
    mask : bool ndarray, optional
        True where the fabric is visible (False on bars, staples); same shape as the frame.
    pixel_mm : float, optional
        Scale in mm per pixel (a ruler); gives ``lx_mm``, ``ly_mm``.  Overridden by a calibration.
    calibration : knitrig.analysis.periodicity.calibration.CameraCalibration, optional
        Lens distortion and perspective: the frame (and mask) is rectified before the fit and the scale is
        the calibration's ``pixel_mm``; the ``_px`` results are then in rectified pixels.
    min_period_px, max_period_px : float
        Periods searched (default max: an eighth of the region's shorter side, so that the fit and the
        sub-tiles see enough periods).
    subtiles : int
        Sub-tiles per side for the spread term of the uncertainty (0 or 1: fit covariance only).

    Returns
    -------
    PeriodicityResult
        ``lattice_found`` False with a ``reason`` for a frame without a lattice.
    """
    img = as_grey(frame)
    scale = _check_scale(pixel_mm)
    frame_kind = "raw"
    if calibration is not None:
        img = calibration.rectify(img)
        if mask is not None:
            mask = calibration.rectify(np.asarray(mask, np.uint8) * 255) > 127
        mask = calibration.valid_mask() if mask is None else (mask & calibration.valid_mask())
        scale = calibration.pixel_mm
        frame_kind = "rectified"
    img, mask, offset = _crop(img, mask, roi)
    if mask is not None and mask.mean() < 0.1:
        return no_lattice("the mask leaves less than 10 % of the region visible", pixel_mm=scale, frame=frame_kind)
    vals = img[mask] if mask is not None else img
    spread = float(vals.std())
    if spread < 1e-3 * max(float(np.abs(vals).max()), 1.0) or spread == 0.0:
        return no_lattice("uniform frame: no contrast", pixel_mm=scale, frame=frame_kind)
    h, w = img.shape
    if max_period_px is None:
        max_period_px = min(h, w) / 8.0
    if not (0 < min_period_px < max_period_px):
        raise AnalysisInputError(
            f"periods searched [{min_period_px}, {max_period_px}] px: need 0 < min_period_px < max_period_px"
        )
    diag: dict = {}
    found = search_lattice(*_search_crop(img, mask, max_period_px), min_period_px, max_period_px, diag)
    if isinstance(found, str):
        return _refusal(found, diag, scale, frame_kind)
    a1, a2 = found
    if min(np.hypot(*a1), np.hypot(*a2)) < min_period_px:
        return _refusal(f"the lattice found has a period below min_period_px={min_period_px}", diag, scale,
                        frame_kind)
    img = flatten_light(img, mask, a1, a2)
    fit = refine_lattice(img, mask, a1, a2, diagnostics=diag)
    if isinstance(fit, str):
        diag["lattice_rejected_px"] = [[float(a1[0]), float(a1[1])], [float(a2[0]), float(a2[1])]]
        return _refusal(fit, diag, scale, frame_kind)
    n_side = subtiles if subtiles and subtiles > 1 else 0
    if n_side and min(h, w) / n_side < 6 * max(np.hypot(*a1), np.hypot(*a2)):
        n_side = 0
    spread_err = _subtile_spread(img, mask, fit.a1, fit.a2, n_side) if n_side else None
    return _result_from_fit(fit, spread_err, scale, frame_kind,
                            extra={"roi_offset_px": offset.tolist(), "fit_rms_bins": fit.rms_bins})
