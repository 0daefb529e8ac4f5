"""Run a benchmark's measurement on another checkout of knitrig (the code before a change) in the same run.

A speed figure on a shared machine is only worth its ratio to the old code measured at the same time.
``BaselineChild(script, tree)`` starts ``python script --serve`` with ``knitrig`` imported from ``tree`` (a
git worktree of the old commit, e.g. ``git worktree add /work/wt/base 677f445``) and answers one JSON request
per line, so that the benchmark can alternate old and new measurements repeat by repeat.  Nothing is
installed: the child finds ``knitrig.sim`` etc. through a temporary folder ``knitrig/`` of symlinks to the
tree's ``sim/``, ``rig/``, ``analysis/``, ``hardware_profiles/`` put first on its ``PYTHONPATH`` (a plain
folder found on the path wins over the editable install's finder).  Benchmarks are run as scripts, so they
import this as ``baseline_tree``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

PACKAGES = ("sim", "rig", "analysis", "hardware_profiles")


def shim(tree: Path) -> Path:
    """A temporary folder whose ``knitrig/`` links to the packages of the source tree ``tree``."""
    tree = Path(tree).resolve()
    missing = [p for p in ("sim", "rig") if not (tree / p).is_dir()]
    if missing:
        raise SystemExit(f"baseline tree {tree}: no {', '.join(missing)}/ there; give a knitrig checkout")
    root = Path(tempfile.mkdtemp(prefix="knitrig-baseline-"))
    (root / "knitrig").mkdir()
    for p in PACKAGES:
        if (tree / p).is_dir():
            (root / "knitrig" / p).symlink_to(tree / p)
    return root


def commit_of(tree: Path) -> str:
    """The short commit hash checked out in ``tree`` (or "?")."""
    out = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return out.stdout.strip() or "?"


class BaselineChild:
    """A child interpreter running ``script --serve`` on the old tree; :meth:`call` sends one request."""

    def __init__(self, script: Path, tree: Path) -> None:
        self.tree = Path(tree).resolve()
        self.commit = commit_of(self.tree)
        env = dict(os.environ)
        self._shim = shim(self.tree)
        env["PYTHONPATH"] = str(self._shim)
        env.pop("KNITRIG_KERNELS", None)
        self.proc = subprocess.Popen([sys.executable, str(script), "--serve"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env, cwd=tempfile.gettempdir())

    def call(self, request: dict) -> dict:
        """Send one request, wait for its JSON answer."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"baseline child on {self.tree} ended without an answer (see its stderr above)")
        return json.loads(line)

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=60)
        shutil.rmtree(self._shim, ignore_errors=True)  # symlinks only: the tree they point to stays


def serve(handler: Callable[[dict], dict]) -> int:
    """The child's loop: one JSON request per stdin line, one JSON answer per stdout line."""
    import knitrig.sim

    sys.stderr.write(f"baseline child: knitrig.sim from {Path(knitrig.sim.__file__).parent}\n")
    for line in sys.stdin:
        if line.strip():
            print(json.dumps(handler(json.loads(line))), flush=True)
    return 0
