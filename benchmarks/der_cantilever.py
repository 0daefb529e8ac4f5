"""Benchmark: static large-deflection cantilever (PL^2/EI = 2), DER Newton vs PyElastica.

    python benchmarks/der_cantilever.py            # full run, writes its section of benchmarks/RESULTS.md
    python benchmarks/der_cantilever.py --no-peer  # DER only (compiled and numpy paths)

The peer, PyElastica (explicit, damped Cosserat rods), lives in its own environment
``benchmarks/_peer_env`` (git-ignored), created here with ``python -m venv`` and ``pip install
pyelastica`` from the package registry; it is never a dependency of knitrig.  This file is also the
peer's driver: run by the peer interpreter with ``--peer-run`` it imports only numpy and elastica.

The problem, the same for both: a rod of length L = 0.2 m, diameter 1 mm (L/d = 200, so that the
Cosserat shear correction, ~(d/L)^2, is far below the errors compared), E = 1.05 GPa, nu = 0.5,
rho = 1140 kg/m^3, clamped at one end, with a dead tip load P = 2 EI / L^2 perpendicular to the clamp.
The error is the distance of the tip from the exact elastica tip, over L.  PyElastica is integrated
with critical damping of the lowest mode and stopped as soon as its tip error is as small as the DER
error at the same number of edges and the tip has settled (or, if it cannot get that accurate, when
it has settled); its wall time excludes numba compilation (a warm-up run first).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PEER_ENV = HERE / "_peer_env"
RESULTS = HERE / "RESULTS.md"
LOAD = 2.0
LENGTH = 0.2
DIAMETER = 1e-3
E, NU, RHO = 1.05e9, 0.5, 1140.0
DER_EDGES = (50, 100, 200, 400, 800)
PEER_EDGES = (50, 100, 200)
START, END = "<!-- der_cantilever:start -->", "<!-- der_cantilever:end -->"


# ----- the peer (runs inside benchmarks/_peer_env, imports no knitrig) ---------------------------------
def peer_run(edges: int, exact_drop: float, exact_pullin: float, target: float, max_seconds: float) -> dict:
    import elastica as ea
    import numpy as np

    area = np.pi * DIAMETER**2 / 4
    ei = E * np.pi * DIAMETER**4 / 64
    p = LOAD * ei / LENGTH**2
    omega1 = 3.516 * np.sqrt(ei / (RHO * area * LENGTH**4))
    # Explicit stability: the axial wave over one element (dt < h / c) and the shear-rotation mode of the
    # section, omega = 4 sqrt(kappa G / rho) / d, which does not fall with h: dt = d / c diverged here.
    c = np.sqrt(E / RHO)
    dt = min(0.8 * (LENGTH / edges) / c, 0.4 * DIAMETER / c)

    def build():
        class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
            pass

        sim = Sim()
        # The same nodes as the DER rod: the clamped first element is centred on the clamp point, so the
        # rod starts at -h/2 and is L + h/2 long (clamping node 0 at the origin instead is first-order
        # accurate: 1.2e-2 L of tip error at 50 elements in a trial run).
        h = LENGTH / (edges - 0.5)
        rod = ea.CosseratRod.straight_rod(edges, np.array([-0.5 * h, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                                          np.array([0.0, 0.0, 1.0]), LENGTH + 0.5 * h, DIAMETER / 2, RHO,
                                          youngs_modulus=E, shear_modulus=E / (2 * (1 + NU)))
        sim.append(rod)
        sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
        sim.add_forcing_to(rod).using(ea.EndpointForces, np.zeros(3), np.array([0.0, -p, 0.0]),
                                      ramp_up_time=0.25 / omega1)
        sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=2.0 * omega1, time_step=dt)
        sim.finalize()
        return sim, rod

    stepper = ea.PositionVerlet()
    sim, rod = build()  # warm-up: numba compiles the kernels
    t = np.float64(0.0)
    for _ in range(50):
        t = stepper.step(sim, t, np.float64(dt))
    sim, rod = build()
    t = np.float64(0.0)
    chunk = max(1, int(0.01 / dt))  # check every 10 ms of simulated time
    steps = 0
    last_tip = rod.position_collection[:, -1].copy()
    start = time.perf_counter()
    status = "time limit"
    err = float("nan")
    while True:
        for _ in range(chunk):
            t = stepper.step(sim, t, np.float64(dt))
        steps += chunk
        tip = rod.position_collection[:, -1]
        err = float(np.hypot(-tip[1] / LENGTH - exact_drop, 1.0 - tip[0] / LENGTH - exact_pullin))
        change = float(np.max(np.abs(tip - last_tip))) / LENGTH
        last_tip = tip.copy()
        if not np.isfinite(err) or err > 2.0:
            status = "diverged"
            break
        if err <= target and change < 0.1 * target:
            status = "as accurate as DER"
            break
        if change < 1e-8 and t > 4.0 / omega1:
            status = "settled (less accurate than DER)"
            break
        if time.perf_counter() - start > max_seconds:
            break
    seconds = time.perf_counter() - start
    return {"edges": edges, "seconds": seconds, "steps": steps, "dt": float(dt), "simulated_time": float(t),
            "tip_error_over_L": err, "status": status, "elastica_version": getattr(ea, "__version__", "1.0.0"),
            "us_per_step": 1e6 * seconds / steps}


# ----- the DER side ---------------------------------------------------------------------------------------
def timed_solve(edges: int) -> dict:
    """One ``solve_cantilever`` on the path of ``$KNITRIG_KERNELS``: solve time (set-up excluded), wall time of
    the whole call (rod, system and constraints built: set-up included), iterations and tip [L]."""
    from knitrig.sim.der.cantilever import solve_cantilever
    from knitrig.sim.der.material import Material

    material = Material(youngs_modulus=E, poisson_ratio=NU, diameter=DIAMETER, density=RHO)
    start = time.perf_counter()
    r = solve_cantilever(LOAD, edges, length=LENGTH, material=material)
    wall = time.perf_counter() - start
    return {"seconds": r.seconds, "wall": wall, "iterations": r.newton_iterations, "drop": r.tip_drop_over_L,
            "pullin": r.tip_pullin_over_L, "converged": r.converged}


def der_runs(repeats: int, baseline=None) -> list[dict]:
    """Each size solved ``repeats`` times on the compiled path, on the numpy path and (with ``baseline``, a
    :class:`baseline_tree.BaselineChild`) by the old code's default path, alternately (so that all see the same
    machine load); the fastest of each is quoted."""
    import numpy as np

    from knitrig.sim.der.elastica import cantilever_tip

    drop, pullin = cantilever_tip(LOAD)
    saved = os.environ.get("KNITRIG_KERNELS")
    try:
        for path in ("numpy", "compiled"):  # warm-up (imports, SuperLU, numba cache load)
            os.environ["KNITRIG_KERNELS"] = path
            timed_solve(20)
        if baseline is not None:
            baseline.call({"edges": 20})
        out = []
        for edges in DER_EDGES:
            times = {"compiled": [], "numpy": [], "old": []}
            walls = {"compiled": [], "numpy": [], "old": []}
            runs = {}
            for _ in range(repeats):
                for path in ("compiled", "numpy", "old"):
                    if path == "old":
                        if baseline is None:
                            continue
                        runs[path] = baseline.call({"edges": edges})
                    else:
                        os.environ["KNITRIG_KERNELS"] = path
                        runs[path] = timed_solve(edges)
                    times[path].append(runs[path]["seconds"])
                    walls[path].append(runs[path]["wall"])
            r, rn = runs["compiled"], runs["numpy"]
            err = float(np.hypot(r["drop"] - drop, r["pullin"] - pullin))
            err_n = float(np.hypot(rn["drop"] - drop, rn["pullin"] - pullin))
            row = {"edges": edges, "seconds": min(times["compiled"]),
                   "seconds_median": float(np.median(times["compiled"])), "wall": min(walls["compiled"]),
                   "newton_iterations": r["iterations"], "tip_error_over_L": err, "converged": r["converged"],
                   "seconds_per_iteration": min(times["compiled"]) / r["iterations"],
                   "numpy_seconds": min(times["numpy"]), "numpy_wall": min(walls["numpy"]),
                   "numpy_newton_iterations": rn["iterations"], "numpy_tip_error_over_L": err_n,
                   "speedup": min(times["numpy"]) / min(times["compiled"]), "tip": (r["drop"], r["pullin"])}
            if baseline is not None:
                ro = runs["old"]
                row.update({"old_seconds": min(times["old"]), "old_wall": min(walls["old"]),
                            "old_newton_iterations": ro["iterations"], "old_tip": (ro["drop"], ro["pullin"]),
                            "tip_change": max(abs(r["drop"] - ro["drop"]), abs(r["pullin"] - ro["pullin"]))})
            out.append(row)
    finally:
        if saved is None:
            os.environ.pop("KNITRIG_KERNELS", None)
        else:
            os.environ["KNITRIG_KERNELS"] = saved
    return out


def ensure_peer_env() -> Path | None:
    python = PEER_ENV / "bin" / "python"
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", str(PEER_ENV)], check=True)
        (PEER_ENV / ".gitignore").write_text("*\n")
    ok = subprocess.run([str(python), "-c", "import elastica"], capture_output=True)
    if ok.returncode != 0:
        inst = subprocess.run([str(python), "-m", "pip", "install", "-q", "pyelastica"], capture_output=True,
                              text=True)
        if inst.returncode != 0:
            print(f"pyelastica could not be installed:\n{inst.stderr[-2000:]}", file=sys.stderr)
            return None
    return python


def machine() -> str:
    """CPU model, cores, Python, numpy and scipy versions, load average now (``main`` put results_file on the path)."""
    import numpy
    import scipy
    from results_file import cpu_model

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {numpy.__version__}, "
            f"scipy {scipy.__version__}; load average at the start {load:.1f}")


def earlier_peer_table() -> list[str]:
    """The PyElastica paragraph and table of the section now in RESULTS.md (carried over by a --no-peer run)."""
    body = RESULTS.read_text(encoding="utf-8")
    if START not in body or END not in body:
        return []
    section = body[body.index(START):body.index(END)].splitlines()
    # The paragraph that describes the table, when an earlier --no-peer run carried it over below its own note.
    first = next((i for i, line in enumerate(section) if line.startswith("PyElastica (")), None)
    for i, line in enumerate(section):
        if first is not None and i < first:
            continue
        if line.startswith("PyElastica (") or line.startswith("PyElastica was not run"):
            rows = []
            for row in section[i + 1:]:
                if row.startswith("|"):
                    rows.append(row)
                elif rows:
                    break
            head = [line] if line.startswith("PyElastica (") else []
            return head + [""] + rows if rows else []
    return []


def write_section(text: str) -> None:
    """Replace this benchmark's section of RESULTS.md, or add it above the sections marker."""
    body = RESULTS.read_text(encoding="utf-8")
    block = f"{START}\n{text.rstrip()}\n{END}\n"
    if START in body and END in body:
        body = body[: body.index(START)] + block + body[body.index(END) + len(END) + 1:]
    else:
        marker = re.search(r"^<!-- sections.*-->$", body, flags=re.M)
        if marker is None:
            body = body.rstrip() + "\n\n" + block
        else:
            body = body[: marker.start()] + block + "\n" + body[marker.start():]
    RESULTS.write_text(body, encoding="utf-8")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-peer", action="store_true", help="skip PyElastica")
    ap.add_argument("--repeats", type=int, default=5, help="DER solves per size (the fastest is quoted)")
    ap.add_argument("--peer-max-seconds", type=float, default=900.0, help="wall-time cap per PyElastica run")
    ap.add_argument("--no-write", action="store_true", help="print only; leave RESULTS.md alone")
    ap.add_argument("--baseline", type=Path, metavar="TREE",
                    help="also time the old code in this checkout (e.g. a git worktree of main), alternately")
    ap.add_argument("--peer-run", nargs=5, metavar=("EDGES", "DROP", "PULLIN", "TARGET", "MAXS"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.peer_run:
        e, drop, pullin, target, max_s = args.peer_run
        print(json.dumps(peer_run(int(e), float(drop), float(pullin), float(target), float(max_s))))
        return 0
    sys.path.insert(0, str(HERE))
    if args.serve:
        from baseline_tree import serve

        return serve(lambda req: timed_solve(int(req["edges"])))

    from knitrig.sim.der.elastica import cantilever_tip

    drop, pullin = cantilever_tip(LOAD)
    load0 = os.getloadavg()
    mach = machine()
    baseline = None
    if args.baseline is not None:
        from baseline_tree import BaselineChild

        baseline = BaselineChild(Path(__file__).resolve(), args.baseline)
    try:
        der = der_runs(args.repeats, baseline)
    finally:
        if baseline is not None:
            baseline.close()
    load1 = os.getloadavg()
    for r in der:
        print(f"DER {r['edges']:4d} edges: {r['seconds'] * 1e3:8.1f} ms, {r['newton_iterations']} iterations, "
              f"{r['seconds_per_iteration'] * 1e3:.2f} ms/iteration, tip error {r['tip_error_over_L']:.2e} L; "
              f"numpy path {r['numpy_seconds'] * 1e3:.1f} ms ({r['speedup']:.2f}x); set-up included "
              f"{r['wall'] * 1e3:.1f} ms" + (f", old {r['old_wall'] * 1e3:.1f} ms" if baseline else ""))
    peer: list[dict] = []
    peer_note = "not run (--no-peer; that column is skipped)"
    if not args.no_peer:
        python = ensure_peer_env()
        if python is None:
            peer_note = "PyElastica could not be installed in benchmarks/_peer_env"
        else:
            peer_note = "PyElastica " + subprocess.run(
                [str(python), "-c", "import importlib.metadata as m; print(m.version('pyelastica'))"],
                capture_output=True, text=True).stdout.strip()
            for edges in PEER_EDGES:
                target = next(r["tip_error_over_L"] for r in der if r["edges"] == edges)
                out = subprocess.run([str(python), str(Path(__file__).resolve()), "--peer-run", str(edges),
                                      repr(drop), repr(pullin), repr(target), repr(args.peer_max_seconds)],
                                     capture_output=True, text=True)
                if out.returncode != 0:
                    print(f"PyElastica run at {edges} edges failed:\n{out.stderr[-2000:]}", file=sys.stderr)
                    peer.append({"edges": edges, "status": "failed", "seconds": float("nan"), "steps": 0,
                                 "tip_error_over_L": float("nan"), "us_per_step": float("nan"), "dt": float("nan")})
                    continue
                r = json.loads(out.stdout.strip().splitlines()[-1])
                peer.append(r)
                print(f"PyElastica {edges:4d} elements: {r['seconds']:8.1f} s, {r['steps']} steps of "
                      f"{r['dt']:.2e} s, tip error {r['tip_error_over_L']:.2e} L, {r['status']}")

    command = "python benchmarks/der_cantilever.py" + (" --no-peer" if args.no_peer else "") + \
        (f" --repeats {args.repeats}" if args.repeats != 5 else "") + \
        (f" --baseline {args.baseline}" if baseline else "")
    lines = [
        "## DER cantilever (sim.der): static Newton vs PyElastica",
        "",
        f"Command: `{command}`" + ("" if args.no_peer else " (about 15 minutes, nearly all of it PyElastica)") + ".",
        f"Machine: {mach} (load averages 1/5/15 min at "
        f"the start {', '.join(f'{v:.1f}' for v in load0)}, after the DER runs "
        f"{', '.join(f'{v:.1f}' for v in load1)}).  Peer: {peer_note}, in `benchmarks/_peer_env`.",
        "",
        f"Problem: cantilever, PL^2/EI = {LOAD:g}, L = {LENGTH} m, d = {DIAMETER * 1e3:g} mm, E = {E / 1e9:g} GPa, "
        f"nu = {NU}, dead tip load; error = |tip - exact elastica tip| / L (quadrature, "
        f"drop {drop:.6f}, pull-in {pullin:.6f}).",
        "",
        "DER (`solve_cantilever`, one Newton solve from the straight rod, fastest of "
        f"{args.repeats}; set-up excluded), with the compiled assembly (numba, the default) and the numpy "
        "reference path (`KNITRIG_KERNELS=numpy`) solved alternately in the same run; the ratio is the figure:",
        "",
        "| edges | compiled [ms] | numpy path [ms] | numpy / compiled | Newton iterations (compiled, numpy) "
        "| ms / iteration (compiled) | tip error / L |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in der:
        lines.append(f"| {r['edges']} | {r['seconds'] * 1e3:.1f} | {r['numpy_seconds'] * 1e3:.1f} | "
                     f"{r['speedup']:.2f}x | {r['newton_iterations']}, {r['numpy_newton_iterations']} | "
                     f"{r['seconds_per_iteration'] * 1e3:.2f} | {r['tip_error_over_L']:.2e} |")
    if baseline is not None:
        lines += ["", f"Old against new in the same run: the old code is commit {baseline.commit} (checked out in "
                  f"`{args.baseline}`, run in a child process alternately with the new, repeat by repeat, its own "
                  "default path: the compiled assembly with scipy products and SuperLU). Times are "
                  f"`solve_cantilever(2.0, edges)` whole, set-up included (rod, frames, system, constraints), fastest "
                  f"of {args.repeats}; issue #17's targets are for 100 and 400 edges:", "",
                  "| edges | old [ms] | new [ms] | new / old | new, set-up excluded [ms] | target [ms] | "
                  "Newton iterations (old, new) | tip change new - old / L |",
                  "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        targets = {100: 30.0, 400: 60.0}
        for r in der:
            t = targets.get(r["edges"])
            verdict = "" if t is None else f"<= {t:g}: {'met' if r['wall'] * 1e3 <= t else 'not met'}"
            lines.append(f"| {r['edges']} | {r['old_wall'] * 1e3:.1f} | {r['wall'] * 1e3:.1f} | "
                         f"{r['wall'] / r['old_wall']:.2f} | {r['seconds'] * 1e3:.1f} | {verdict} | "
                         f"{r['old_newton_iterations']}, {r['newton_iterations']} | {r['tip_change']:.1e} |")
    if not peer:
        earlier = earlier_peer_table()
        if earlier:
            lines += ["", "PyElastica was not run in this run; its table from the earlier run of this section "
                      "(another machine and load, so its speed-up column compares with that run's DER times, "
                      "not with the ones above):", "", *earlier]
    if peer:
        lines += ["", "PyElastica (PositionVerlet, AnalyticalLinearDamper with uniform constant 2 omega_1, "
                  "stopped when as accurate as DER at the same edges and settled; numba warm-up excluded):", "",
                  "| elements | wall time [s] | steps | dt [s] | us / step | tip error / L | stop | DER speed-up |",
                  "| ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |"]
        for r in peer:
            d = next(x for x in der if x["edges"] == r["edges"])
            ratio = r["seconds"] / d["seconds"]
            lines.append(f"| {r['edges']} | {r['seconds']:.1f} | {r['steps']} | {r['dt']:.2e} | "
                         f"{r['us_per_step']:.0f} | {r['tip_error_over_L']:.2e} | {r['status']} | {ratio:,.0f}x |")
    d100 = next(r for r in der if r["edges"] == 100)
    d800 = next(r for r in der if r["edges"] == 800)
    growth = d800["seconds_per_iteration"] / next(r for r in der if r["edges"] == 50)["seconds_per_iteration"]
    summary = [f"Against the targets: 800 edges in {d800['seconds']:.3f} s (target < 0.5 s); time per iteration "
               f"x{growth:.1f} from 50 to 800 edges (x16 edges; target: no faster than linear)"]
    d400 = next(r for r in der if r["edges"] == 400)
    # Issue #17's targets, measured on a quiet Xeon 2.0 GHz: 87 -> 30 ms at 100 edges, 120 -> 60 ms at 400;
    # under a shared machine's load the ratio numpy / compiled is what can be compared.
    for d, now, target in ((d100, 87.0, 30.0), (d400, 120.0, 60.0)):
        met = "met" if d["speedup"] >= now / target else "not met"
        summary.append(f"{d['edges']} edges: compiled {d['speedup']:.2f}x faster than the numpy path (target "
                       f"{now:g} -> {target:g} ms needs {now / target:.1f}x: {met} by ratio)")
    p100 = [r for r in peer if r["edges"] == 100 and r["status"] == "as accurate as DER"]
    if p100:
        summary.append(f"at 100 edges DER is {p100[0]['seconds'] / d100['seconds']:,.0f}x faster than PyElastica, "
                       f"which stopped at tip error {p100[0]['tip_error_over_L']:.2e} L against DER's "
                       f"{d100['tip_error_over_L']:.2e} L (target: at least 200x at equal or better accuracy)")
    lines += ["", "; ".join(summary) + ".", "",
              "PyElastica clamps node 0 and the first element's director; with its first element starting at "
              "the clamp point (the rod from 0 to L) that clamp is first-order accurate (1.2e-2 L of tip error "
              "at 50 elements in a trial run), so here it gets the DER layout, its first element centred on "
              "the clamp point, which makes it second order too."]
    lines += [
        "",
        "Reading: the DER time per Newton iteration grows no faster than the number of edges (at small "
        "sizes it is dominated by the fixed cost of numpy calls).  The machine is shared with other "
        "sessions' test runs, so absolute times carry tens of percent of noise; the fastest of several "
        "runs is quoted for DER, a single run for PyElastica.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
