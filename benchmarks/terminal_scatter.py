"""Measurement: how far the end of the stick-slip relaxation to T_num(0.5) moves under perturbations of round-off
size, at 64 and 128 edges per stitch: the scatter against which a mesh shift of T_num can be resolved.

T_num(0.5) is relaxed by the paper's protocol (``relax``, default gain) from (0.22 l (1 + eps), 0.33 l), for
``eps`` = 0, +-1e-9, +-2e-9, +-3e-9 (a start some 1e-11 m away: nothing a bench or the model could tell apart;
what it changes is the round-off along the way, as a different CPU's vector code does).  Each run builds its
cell fresh (its own cache entry) and relaxes it.  Reported: every T_num, the mean and the largest distance from
it per mesh, and the distance between the two meshes' means.

Run: ``python benchmarks/terminal_scatter.py [--runs64 5] [--runs128 3]``; rewrites its section of RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

L = 9.7e-3
BEGIN = "## T_num(0.5) under round-off-size perturbations of the start (benchmarks/terminal_scatter.py)"
END = "<!-- terminal_scatter:end -->"


def terminal(eps: float, edges: int) -> dict:
    """The relaxation from the perturbed start: T_num/l, wall [s], converged, |f_t|/f_n at the two contact points
    and tan theta by the contact points' tangents and by braid_of's chords."""
    from knitrig.sim.cell.braid import braid_of, tan_theta_at_contact_points
    from knitrig.sim.cell.cell import JerseyCell
    from knitrig.sim.cell.relaxation import relax

    t0 = time.perf_counter()
    cell = JerseyCell.at_size(0.22 * L * (1.0 + eps), 0.33 * L, mu=0.5, n_edges=edges)
    res = relax(cell)
    wall = time.perf_counter() - t0
    b = braid_of(cell)
    return {"lx": cell.lx / L, "ly": cell.ly / L, "wall": wall, "converged": res.converged,
            "ratios": (b.ratio_alpha, b.ratio_beta), "tan_points": tan_theta_at_contact_points(cell),
            "tan_chords": b.tan_theta}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs64", type=int, default=5)
    ap.add_argument("--runs128", type=int, default=3)
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from results_file import cpu_model, machine, write_section

    epsilons = [0.0, 1e-9, -1e-9, 2e-9, -2e-9, 3e-9, -3e-9]
    load_before = os.getloadavg()
    rows, means, spreads, tans = [], {}, {}, {}
    for edges, n in ((64, args.runs64), (128, args.runs128)):
        pts, tan = [], []
        for eps in epsilons[:n]:
            r = terminal(eps, edges)
            pts.append((r["lx"], r["ly"]))
            tan.append(r["tan_points"])
            rows.append(f"| {edges} | {eps:+.0e} | ({r['lx']:.4f} l, {r['ly']:.4f} l) | {r['converged']} | "
                        f"{r['ratios'][0]:.3f}, {r['ratios'][1]:.3f} | {r['tan_points']:.3f} | {r['tan_chords']:.3f} | "
                        f"{r['wall']:.1f} |")
            print(rows[-1], flush=True)
        p = np.array(pts)
        means[edges] = p.mean(axis=0)
        spreads[edges] = float(np.hypot(*(p - means[edges]).T).max())
        tans[edges] = (min(tan), max(tan), float(np.mean(tan)))
    gap = float(np.hypot(*(means[64] - means[128])))
    load = lambda v: ", ".join(f"{x:.1f}" for x in v)  # noqa: E731
    summary = [f"| {e} edges | mean ({means[e][0]:.4f} l, {means[e][1]:.4f} l) | largest distance from the mean "
               f"{spreads[e]:.4f} l | {tans[e][0]:.3f} .. {tans[e][1]:.3f} (mean {tans[e][2]:.3f}) |"
               for e in (64, 128)]
    section = "\n".join([
        BEGIN, "",
        f"Command: `python benchmarks/terminal_scatter.py --runs64 {args.runs64} --runs128 {args.runs128}`; CPU: "
        f"{cpu_model()}; machine: {machine()}; load average before {load(load_before)}; run "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; mu = 0.5, rest when f < 0.2 mN.",
        "",
        "|f_t|/f_n at the braid's two contact points (mu = 0.5: on the cone at 0.500); tan theta by the threads' "
        "tangents at the contact points (`tan_theta_at_contact_points`) and by the chords of the segments in contact "
        "(`braid_of`); Eq. 7's bound is 0.707.",
        "",
        "| edges per stitch | eps | T_num(0.5) | converged | f_t/f_n | tan theta (contact points) | tan theta (chords) "
        "| wall [s] |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "| mesh | mean | scatter | tan theta at the contact points |",
        "|---|---|---|---|",
        *summary,
        "",
        f"Between the meshes' means: {gap:.4f} l; tan theta's means "
        f"{abs(tans[64][2] / tans[128][2] - 1) * 100:.1f} % apart.  The model's T(0.5) is (0.2553 l, 0.3118 l): "
        "the 128-edge mean "
        f"is {float(np.hypot(*(means[128] - (0.2553, 0.3118)))):.4f} l from it.",
        END,
    ])
    write_section(section, BEGIN, END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
