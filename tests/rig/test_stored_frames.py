"""Stored camera frames keep the fabric's lattice: a run file's frames are binned 2 x 2 only when the shorter
period keeps at least STORED_PERIOD_MIN_PX pixels binned, so that `knitrig periodicity RUN.h5:K` re-measures
what the session saw (the default mock's 1.9 mm courses are 9.5 px at 0.2 mm/px: binned, 4.75 px, and the
re-measure answered four courses, 7.6 mm, with no warning).  Frames from the independent Jersey renderer."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from knitrig.analysis.periodicity import measure_periodicity, render_jersey
from knitrig.rig.control.bench import periodicity_measure
from knitrig.rig.control.session import STORED_PERIOD_MIN_PX, Session

PIXEL_MM = 0.2


def _binning(image, measure=True, pixel_mm=PIXEL_MM):
    fake = SimpleNamespace(measure=periodicity_measure(PIXEL_MM)[0] if measure else None,
                           settings=SimpleNamespace(pixel_mm=pixel_mm))
    return Session._stored_binning(fake, image)


@pytest.mark.parametrize(("lx", "ly", "binning"), [(19.0, 9.5, 1), (19.5, 17.5, 1), (48.0, 23.0, 1), (50.0, 25.0, 2),
                                                     (48.0, 26.0, 2)])
def test_the_stored_frame_is_binned_only_when_its_lattice_survives(lx, ly, binning) -> None:
    img = render_jersey([lx, 0.0], [0.0, ly], (1024, 1280), origin_px=(0.0, 0.0), seed=0)
    assert _binning(img) == binning
    b = binning
    stored = img[: 1024 // b * b, : 1280 // b * b].reshape(1024 // b, b, 1280 // b, b).mean(axis=(1, 3))
    res = measure_periodicity(stored, pixel_mm=PIXEL_MM * b)
    assert res.lattice_found, res.reason
    assert (res.lx_px * b, res.ly_px * b) == (pytest.approx(lx, rel=1e-3), pytest.approx(ly, rel=1e-3))
    assert min(res.lx_px, res.ly_px) >= (STORED_PERIOD_MIN_PX if b == 2 else 5.0)


@pytest.mark.xfail(strict=True, reason=(
    "why STORED_PERIOD_MIN_PX is 12 px: a 2 x 2-binned Jersey frame with an 11.5 px course (23 px whole) is "
    "re-measured as 23 px binned, twice the course; when the search resolves it this passes, and the threshold "
    "can come down"))
def test_a_binned_frame_below_the_threshold_gives_its_lattice() -> None:
    img = render_jersey([48.0, 0.0], [0.0, 23.0], (1024, 1280), origin_px=(0.0, 0.0), seed=0).astype(float)
    binned = np.clip(np.rint(img.reshape(512, 2, 640, 2).mean(axis=(1, 3))), 0, 255).astype(np.uint8)
    res = measure_periodicity(binned)
    assert res.lattice_found, res.reason
    assert (res.lx_px * 2, res.ly_px * 2) == (pytest.approx(48.0, rel=1e-3), pytest.approx(23.0, rel=1e-3))


def test_small_frames_are_kept_whole_and_without_a_measurement_binned() -> None:
    small = render_jersey([19.0, 0.0], [0.0, 9.5], (384, 400), seed=0)
    assert _binning(small) == 1
    big = render_jersey([19.0, 0.0], [0.0, 9.5], (1024, 1280), seed=0)
    assert _binning(big, measure=False) == 2  # no periodicity module or no scale: the default
    assert _binning(np.zeros((1024, 1280), np.uint8)) == 2  # a blank frame: nothing to keep
