"""Half-integer periods: the sampling aliases of the harmonics above Nyquist must not grow the cell.

With lx a half-integer number of pixels, the harmonics h = 2 lx, ... just above the Nyquist frequency
fold back exactly onto the points h + 1/2 of the doubled cell, at about the power of the harmonics just
below Nyquist (~1 % of the strongest on the renderer's Jersey).  The mock rig's camera (0.2 mm/px)
sees lx = 3.9 mm as 19.5 px, and the search answered 39 px.  Truth is the renderer's lattice.
"""

from __future__ import annotations

import numpy as np
import pytest

from knitrig.analysis.periodicity.jersey_render import render_jersey
from knitrig.analysis.periodicity.lattice import measure_periodicity

LX_SWEEP = np.arange(16.0, 24.0 + 1e-9, 0.25)


@pytest.mark.slow
@pytest.mark.parametrize("ly", [17.5, 17.0])
def test_integer_and_half_integer_periods_give_the_lattice_never_a_multiple(ly):
    wrong = []
    for i, lx in enumerate(LX_SWEEP):
        img = render_jersey([lx, 0.0], [0.0, ly], (384, 576), noise_sigma=2.0, seed=i)
        res = measure_periodicity(img, subtiles=0)
        if not res.lattice_found:
            continue  # a refusal is allowed; a wrong lattice is not
        if abs(res.lx_px / lx - 1.0) > 1e-3 or abs(res.ly_px / ly - 1.0) > 1e-3:
            wrong.append((float(lx), round(res.lx_px, 3), round(res.ly_px, 3)))
    assert not wrong, f"(true lx, found lx, found ly) at ly = {ly}: {wrong}"


def test_mock_rig_camera_jersey_3_9_by_3_5_mm():
    """The case reported from the mock rig: 19.5 x 17.5 px at 0.2 mm/px (was answered 7.8 x 3.5 mm)."""
    img = render_jersey([19.5, 0.0], [0.0, 17.5], (384, 576), noise_sigma=2.0, seed=0)
    res = measure_periodicity(img, pixel_mm=0.2, subtiles=0)
    assert res.lattice_found, res.reason
    assert res.lx_mm == pytest.approx(3.9, rel=1e-3)
    assert res.ly_mm == pytest.approx(3.5, rel=1e-3)


@pytest.mark.slow
def test_half_integer_courses_of_a_few_pixels_are_not_doubled():
    """Courses of 8.5-10.5 px along y (the mock camera sees ly = 1.9 mm as 9.5 px): the 5th harmonic folds back
    next to the kx = 0 line, where the half plane it is reported in depends on a kx of round-off size; it was
    taken for a peak of the doubled course (ly = 8.5 px answered 17 px at four of five lx here, noise-free
    frames of the camera's full 1280 x 1024)."""
    wrong = []
    for ly in (8.5, 9.5, 10.5):
        for lx in (18.5, 19.0, 19.25, 19.5, 20.0):
            img = render_jersey([lx, 0.0], [0.0, ly], (1024, 1280), origin_px=(0.0, 0.0), seed=0)  # as the camera
            res = measure_periodicity(img)
            if not (res.lattice_found and abs(res.lx_px / lx - 1.0) < 1e-3 and abs(res.ly_px / ly - 1.0) < 1e-3):
                wrong.append((lx, ly, res.lattice_found, round(res.lx_px or 0.0, 3), round(res.ly_px or 0.0, 3)))
    assert not wrong, f"(true lx, true ly, found, found lx, found ly) [px]: {wrong}"


@pytest.mark.slow
def test_the_der_mock_frame_at_the_end_of_a_relaxation_gives_its_course():
    """The DER mock's picture (the simulated cell's centre lines tiled on its lattice, 0.2 mm/px) at (3.80, 1.90) mm,
    where `knitrig relax` ended with lx, ly unknown: the search answered ly = 3.80 mm, which the session then
    rejected as twice the previous frame's."""
    from knitrig.analysis.periodicity.jersey_render import render_tiled_centrelines
    from knitrig.rig.emulators.camera import cell_centrelines_uv
    from knitrig.sim.cell.cell import JerseyCell

    cell = JerseyCell.at_size(3.80e-3, 1.90e-3, mu=0.5)
    uv, depths = cell_centrelines_uv(cell.centrelines(), cell.lx, cell.ly)
    img = render_tiled_centrelines(uv, depths, (cell.lx * 1e3 / 0.2, 0.0), (0.0, cell.ly * 1e3 / 0.2), (1024, 1280),
                                   origin_px=(0.0, 0.0), thread_px=1.5,  # the camera's floor
                                   supersample=2)
    res = measure_periodicity(np.clip(np.rint(img), 0, 255).astype(np.uint8), pixel_mm=0.2)
    assert res.lattice_found, res.reason
    assert res.lx_mm == pytest.approx(3.80, rel=1e-3)
    assert res.ly_mm == pytest.approx(1.90, rel=1e-3)
