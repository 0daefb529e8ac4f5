"""The distribution installs what the repository holds: every package folder, the profiles and the page's files."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]


def test_every_package_folder_is_listed() -> None:
    conf = _setuptools()
    folder_of = {name: folder for name, folder in conf["package-dir"].items()}
    found = set()
    for name, folder in folder_of.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            found.add(".".join((name, *rel.parts)))
    assert found == set(conf["packages"]), (
        f"pyproject.toml [tool.setuptools] packages is missing {sorted(found - set(conf['packages']))} "
        f"and lists {sorted(set(conf['packages']) - found)} that has no __init__.py")


def test_profiles_and_static_files_are_package_data() -> None:
    data = _setuptools()["package-data"]
    assert data["knitrig.hardware_profiles"] == ["*.toml"] and list((ROOT / "hardware_profiles").glob("mock.toml"))
    static = ROOT / "rig" / "server" / "static"
    shipped = {p.name for pattern in data["knitrig.rig.server.static"] for p in static.glob(pattern)}
    assert shipped == {p.name for p in static.iterdir() if p.suffix in {".html", ".js", ".css"}}


def test_the_shipped_profiles_are_found_through_importlib_resources() -> None:
    from knitrig.rig.profiles.loader import list_profiles, shipped_profiles_dir

    assert (shipped_profiles_dir() / "mock.toml").is_file()
    assert {"mock", "mock-elastic", "mock-wire"} <= set(list_profiles())


def test_compiled_kernels_cache_outside_the_installed_package(tmp_path: Path) -> None:
    """numba's cache files must not be written into the package folder.

    Files pip did not install survive ``pip uninstall`` as a ``knitrig/`` folder without ``__init__.py``, which
    Python takes for a namespace package that hides a later editable install (CI failed this way:
    ``No module named 'knitrig.sim.contact.normal_law'`` after ``pip install .``, a run, ``pip install -e .``).
    """
    import os
    import subprocess
    import sys

    import pytest

    pytest.importorskip("numba")
    package = ROOT / "sim"
    before = {p for p in package.rglob("*") if p.suffix in {".nbi", ".nbc"}}
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["KNITRIG_CACHE"] = str(tmp_path)
    # Every kernel module imported (each defines its kernels through cache_location.cached_njit), one small
    # kernel compiled: numba writes its cache where config.CACHE_DIR points when the kernel is first compiled,
    # and the test below holds every kernel to cached_njit, so one kernel stands for all (compiling all of them
    # cold took 30-55 s of the suite).
    modules = sorted("knitrig." + ".".join(p.relative_to(ROOT).with_suffix("").parts) for p in package.rglob("*.py")
                     if p.name != "cache_location.py" and "cached_njit" in p.read_text(encoding="utf-8"))
    assert len(modules) >= 9, modules  # geometry, pair_kernels, batch_terms and the six of sim.der
    code = ("import importlib, pathlib, numpy as np, knitrig.sim; "
            f"[importlib.import_module(m) for m in {modules!r}]; "
            "from knitrig.sim.der.reduction import merge_sorted; "
            "merge_sorted(np.array([0, 2], dtype=np.int64), np.ones(2), np.array([1], dtype=np.int64), np.ones(1)); "
            "print(pathlib.Path(knitrig.sim.__file__).parent)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900,
                         check=True)
    installed = Path(out.stdout.strip().splitlines()[-1])
    written = {p for p in installed.rglob("*") if p.suffix in {".nbi", ".nbc"}} - before
    assert not written, f"numba wrote {len(written)} cache files into the package, e.g. {sorted(written)[0]}"
    assert list((tmp_path / "numba").rglob("*.nbi")), "the kernels' cache is not in $KNITRIG_CACHE/numba"


def test_every_numba_kernel_is_defined_through_the_cached_njit_of_cache_location() -> None:
    """A kernel compiled by a bare ``numba.njit(cache=True)`` would write its cache beside the sources."""
    import re

    bare = re.compile(r"numba\.(njit|jit|vectorize|guvectorize|cfunc)\b|from numba import")
    sources = [p for folder in ("sim", "analysis", "rig") for p in (ROOT / folder).rglob("*.py")]
    offenders = [f"{p.relative_to(ROOT)}:{i}" for p in sources if p.name != "cache_location.py"
                 for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if bare.search(line)]
    assert not offenders, f"numba used directly (use knitrig.sim.cache_location.cached_njit): {offenders}"
