"""The compiled duplicate rule of the contact geometry (batch_terms.duplicate_marks) against the Python loop.

A contact near a segment end is seen by two neighbouring segment pairs; ``ContactGeometry._mark_duplicates``
keeps one of them.  On the compiled path a numba loop decides; here every configuration that a Jersey cell
visits while it is built and stretched (periodic images, the seam where the thread continues across the cell,
friction on) is decided both ways, pair by pair.
"""

from __future__ import annotations

import numpy as np
import pytest

from knitrig.sim.cell.cell import STITCH_LENGTH, JerseyCell
from knitrig.sim.contact import terms
from knitrig.sim.contact.closest_points import ClosestPoints
from knitrig.sim.der.assembly_kernels import numba_available

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")


def test_the_compiled_duplicate_rule_is_the_loop(monkeypatch):
    compiled = terms.ContactGeometry._duplicate_marks
    seen = {"configurations": 0, "pairs": 0, "marked": 0, "differ": 0}

    def both(self, arr):
        fast = compiled(self, arr)  # the marks the solve goes on with
        pairs = {}
        for k, row in enumerate(arr.rows.tolist()):
            key = arr.cands.key(row)
            cp = ClosestPoints(float(arr.s[k]), float(arr.t[k]), bool(arr.free[k, 0]), bool(arr.free[k, 1]),
                               arr.w[k], float(arr.dist[k]))
            pairs[key] = terms.PairGeometry(key, arr.cands.dofs[row], arr.cands.sv[row], cp, float(arr.gap[k]))
        self._mark_duplicates(pairs)  # the reference loop: kept = False on the pairs it drops
        ref = np.array([not pg.kept for pg in pairs.values()], dtype=bool)
        seen["configurations"] += 1
        seen["pairs"] += len(ref)
        seen["marked"] += int(ref.sum())
        seen["differ"] += int(np.count_nonzero(fast != ref))
        return fast

    monkeypatch.setattr(terms.ContactGeometry, "_duplicate_marks", both)
    cell = JerseyCell(0.30 * STITCH_LENGTH, 0.20 * STITCH_LENGTH, mu=0.5, n_edges=32)
    assert cell.geometry.compiled
    cell.set_size(0.31 * STITCH_LENGTH, 0.20 * STITCH_LENGTH)
    assert seen["configurations"] > 100 and seen["marked"] > 1000  # the rule was really exercised
    assert seen["marked"] < seen["pairs"]
    assert seen["differ"] == 0
