"""The on-disk cache of relaxed Jersey cells (knitrig.sim.cell.cache): a cached cell is the cell itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from knitrig.sim.cell import cache
from knitrig.sim.cell.cell import JerseyCell

L = 9.7e-3


@pytest.fixture
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv("KNITRIG_CACHE", str(folder))
    return folder


def test_key_names_every_parameter_and_the_code() -> None:
    base = cache.cell_key(0.30 * L, 0.20 * L)
    assert cache.cell_key(0.30 * L, 0.20 * L) == base
    for changed in (cache.cell_key(0.301 * L, 0.20 * L), cache.cell_key(0.30 * L, 0.201 * L),
                    cache.cell_key(0.30 * L, 0.20 * L, n_edges=128), cache.cell_key(0.30 * L, 0.20 * L, diameter=1e-4),
                    cache.cell_key(0.30 * L, 0.20 * L, contact_force=0.4),
                    cache.cell_key(0.30 * L, 0.20 * L, tangential_stiffness=1e4)):
        assert changed != base
    assert len(cache.code_version()) == 16


@pytest.mark.slow
def test_a_cached_cell_is_the_computed_cell_and_is_not_recomputed(cache_dir: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    cold = JerseyCell(0.30 * L, 0.20 * L, mu=0.5)
    # a broken entry under the right name is computed again and replaced (mu is not in the key)
    cache_dir.mkdir()
    path = cache_dir / f"jersey-cell-{cache.cell_key(0.30 * L, 0.20 * L)}.npz"
    path.write_bytes(b"not an npz")
    first = cache.relaxed_cell(0.30 * L, 0.20 * L, mu=0.0)
    assert JerseyCell.load(path).x.shape == first.x.shape
    assert [p.name for p in cache_dir.iterdir()] == [path.name]  # no temporary file left

    def no_relaxation(self, *args, **kwargs):
        raise AssertionError("the cached cell was relaxed again")

    monkeypatch.setattr(JerseyCell, "_relax_initial", no_relaxation)
    warm = cache.relaxed_cell(0.30 * L, 0.20 * L, mu=0.5)
    assert warm.mu == 0.5 and first.mu == 0.0
    for cell in (first, warm):
        assert np.array_equal(cell.initial_nodes, cold.initial_nodes)  # read back, not computed again
        assert np.array_equal(cell.x, cold.x)
        assert cell.forces() == cold.forces()
    # the friction springs are anchored alike: one stretch increment, friction on, ends at the same state
    # within the Newton tolerance of the two solves (the residual tolerance cell.tol, 1e-8 N; measured: 2e-11 m
    # apart, forces 4e-10 N apart)
    for cell in (warm, cold):
        cell.set_size(0.305 * L, 0.20 * L)
    assert warm.forces() == pytest.approx(cold.forces(), rel=0, abs=cold.tol)
    assert np.abs(warm.x - cold.x).max() < 1e-5 * cold.diameter


def test_at_size_uses_the_cache_and_a_bad_size_is_still_refused(cache_dir: Path) -> None:
    from knitrig.sim.errors import SimInputError

    with pytest.raises(SimInputError):
        cache.relaxed_cell(-1.0, 0.2 * L)
    # a bad parameter is not a size where the curve does not fit: nothing is remembered of it
    assert not cache_dir.exists() or not list(cache_dir.glob("jersey-cell-*"))


def test_a_size_where_the_curve_does_not_fit_is_remembered(cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The start of `sim relax` first tries the requested size: where the initial curve cannot be built the refusal
    comes from the cache the next time (same error, same message), without computing the curve again."""
    from knitrig.sim.cell import cell as cell_module
    from knitrig.sim.errors import SimInputError

    with pytest.raises(SimInputError) as first:
        cache.relaxed_cell(0.38 * L, 0.22 * L)
    assert "interlock" in str(first.value)
    assert len(list(cache_dir.glob("jersey-cell-*.unfit.txt"))) == 1
    assert not list(cache_dir.glob("jersey-cell-*.npz"))

    def no_curve(*args, **kwargs):
        raise AssertionError("the curve was computed again")

    monkeypatch.setattr(cell_module, "jersey_nodes", no_curve)
    with pytest.raises(SimInputError) as again:
        cache.relaxed_cell(0.38 * L, 0.22 * L)
    assert str(again.value) == str(first.value)
    with pytest.raises(AssertionError, match="computed again"):  # without the cache the curve is computed
        cache.relaxed_cell(0.38 * L, 0.22 * L, cache=False)
