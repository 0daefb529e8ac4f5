"""Benchmark: ``knitrig sim relax`` as an operator runs it, from the three starts of issue 17, whole command.

Each start is run as a command (a new process, its wall time from start to exit, the build of the cell
included), in this order, one start at a time so that old and new see the same machine:

- ``new, cell cold``: this checkout's ``knitrig sim relax`` with an empty cell cache (numba's compiled kernels
  already in their cache, as after the first use of an installation: the one-time compilation is timed on its
  own line);
- ``new, cell cached``: the same command again (the relaxed initial cell, and the sizes where the initial curve
  does not fit, read from the cache);
- ``new --gain adaptive``: the adaptive lambda, cell cached;
- ``old``: with ``--old KNITRIG`` (the ``knitrig`` executable of another installation, e.g. the code of the
  day issue 17 was filed, commit 4515835, in its own virtual environment outside the checkout), the same
  command by the old code.

Run: ``python benchmarks/sim_relax.py [--old /path/to/old/venv/bin/knitrig]``; rewrites its section of
RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

L_MM = 9.7
STARTS = ((0.40, 0.30, 15.0), (0.38, 0.22, 10.0), (0.30, 0.16, 30.0))  # (lx/l, ly/l, issue 17's target [s])
ISSUE_OLD = (88.0, 65.0, None)  # the old code's wall time on the Intel Xeon @ 2.00GHz, issue 17's table [s]
BEGIN = "## `knitrig sim relax`, whole command, from the three starts of issue 17 (benchmarks/sim_relax.py)"
END = "<!-- sim_relax:end -->"


def run(cmd: list[str], env: dict[str, str]) -> dict:
    """Run one ``sim relax --json`` command; its JSON with the process's wall time [s] as ``wall``."""
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
    wall = time.perf_counter() - t0
    if out.returncode not in (0, 1):  # 1: ran, did not converge
        raise SystemExit(f"{' '.join(cmd)} exited {out.returncode}:\n{out.stderr[-2000:]}")
    result = json.loads(out.stdout)
    result["wall"] = wall
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", metavar="KNITRIG", help="the old installation's knitrig executable")
    ap.add_argument("--old-label", default="4515835 (issue 17 filed)", help="what the old code is")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each cached / old command (the fastest is the "
                    "figure; the median is shown beside it)")
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from results_file import cpu_model, machine, write_section

    new = [sys.executable, "-m", "knitrig.rig.cli.main", "sim", "relax"]
    work = Path(tempfile.mkdtemp(prefix="knitrig-sim-relax-bench-"))
    kernels = work / "numba"
    # PYTHONDONTWRITEBYTECODE dropped: an installation writes its bytecode on first use (both codes alike).
    base_env = {k: v for k, v in os.environ.items()
                if k not in ("KNITRIG_CACHE", "NUMBA_CACHE_DIR", "PYTHONDONTWRITEBYTECODE")}
    load_before = os.getloadavg()

    # The one-time compilation of the kernels into an empty numba cache.
    env = {**base_env, "KNITRIG_CACHE": str(work / "compile"), "NUMBA_CACHE_DIR": str(kernels)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "from knitrig.sim.kernel_warmup import warm_up; warm_up()"],
                   env=env, check=True)
    compile_wall = time.perf_counter() - t0

    rows = []
    for i, (ax, ay, target) in enumerate(STARTS):
        size = ["--lx", f"{ax * L_MM:.4f}", "--ly", f"{ay * L_MM:.4f}", "--json"]
        env = {**base_env, "KNITRIG_CACHE": str(work / f"cells-{i}"), "NUMBA_CACHE_DIR": str(kernels)}
        old_env = {**base_env, "KNITRIG_CACHE": str(work / f"old-{i}"), "NUMBA_CACHE_DIR": str(work / "old-numba")}
        runs = {"new, cell cold": [run(new + size, env)]}
        if args.old and i == 0:  # the old installation's kernels into their cache (and its bytecode written)
            run([args.old, "sim", "relax", "--lx", "3.0", "--ly", "2.0", "--max-steps", "1", "--json"], old_env)
        # Interleaved, so that a slow spell of the machine falls on both codes.
        for _ in range(args.repeat):
            runs.setdefault("new, cell cached", []).append(run(new + size, env))
            runs.setdefault("new --gain adaptive, cell cached", []).append(
                run(new + size + ["--gain", "adaptive"], env))
            if args.old:
                runs.setdefault(f"old {args.old_label}", []).append(run([args.old, "sim", "relax"] + size, old_env))
        best = {}
        for label, rs in runs.items():
            walls = sorted(r["wall"] for r in rs)
            best[label] = walls[0]
            r = rs[0]
            at = r.get("rest") or {}
            rest = f"({at['lx_mm'] / L_MM:.4f} l, {at['ly_mm'] / L_MM:.4f} l)" if "lx_mm" in at else "-"
            spread = f"{walls[0]:.1f}" if len(walls) == 1 else f"{walls[0]:.1f} (median {walls[len(walls) // 2]:.1f})"
            rows.append(f"| ({ax:.2f} l, {ay:.2f} l) | {label} | {r.get('converged')} | {r.get('increments')} | "
                        f"{spread} | {target:.0f} | {rest} |")
            print(rows[-1], flush=True)
        if args.old:
            old_wall = best[f"old {args.old_label}"]
            ratio = old_wall / best["new, cell cached"]
            xeon = (f"; on the Xeon that is {ISSUE_OLD[i]:.0f} s / {ratio:.2f} = ~{ISSUE_OLD[i] / ratio:.1f} s "
                    f"(target {target:.0f} s)" if ISSUE_OLD[i] else "")
            rows.append(f"| | old / new (fastest runs) | | | cell cold {old_wall / best['new, cell cold']:.2f}x, "
                        f"cell cached {ratio:.2f}x{xeon} | | |")
    load_after = os.getloadavg()
    load = lambda v: ", ".join(f"{x:.1f}" for x in v)  # noqa: E731
    cmd = "python benchmarks/sim_relax.py" + (f" --old {args.old}" if args.old else "")
    section = "\n".join([
        BEGIN, "",
        f"Command: `{cmd}`; CPU: {cpu_model()}; machine: {machine()}; load average before {load(load_before)}, "
        f"after {load(load_after)}; run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; mu = 0.5, 64 edges "
        "per stitch, rest when f < 0.2 mN, at most 400 steps.",
        "",
        "Wall time of the whole command (a new process: imports, the cell's build, the relaxation, the JSON), "
        f"one start at a time; the cell-cold run once, the others {args.repeat} times each, interleaved (new, "
        "adaptive, old, new, ...), the fastest given with the median beside it; Python writes its bytecode "
        "(as an installation does on first use; this machine's shell sets PYTHONDONTWRITEBYTECODE, unset here).  "
        "The kernels were compiled once beforehand into their cache, as "
        f"after an installation's first use: that compilation took {compile_wall:.1f} s (once per installation "
        "and machine, not per command).  The target is issue 17's, set on an Intel Xeon @ 2.00GHz; on another "
        "CPU the old / new ratio is the figure that carries over (the issue's own figures were 88, 65 and "
        "> 160 s there).",
        "",
        "| start | code | converged | increments | wall [s] | target [s] | rest state |",
        "|---|---|---|---|---|---|---|",
        *rows,
        END,
    ])
    write_section(section, BEGIN, END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
