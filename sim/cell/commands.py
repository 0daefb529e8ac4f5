"""``knitrig sim relax | energy | continuation``: the Jersey cell's protocols from the command line.

Lengths are given and printed in mm (and over the stitch length l), forces in mN, energies in J.
"""

from __future__ import annotations

import argparse
import json
import math

STITCH_LENGTH_MM = 9.7


def register(sim_subparsers: argparse._SubParsersAction) -> None:
    r = sim_subparsers.add_parser("relax", help="relax a Jersey cell to rest: dl_i = -lambda f_i until f < threshold")
    _size_args(r, required=False)
    r.add_argument("--mu", default="0.5", metavar="MU", help="friction coefficient (default 0.5)")
    r.add_argument("--from", dest="from_run", metavar="RUN", help="restart from a saved state (.npz) instead")
    r.add_argument("--f-threshold", default="0.2", metavar="MN", help="stop when f < this [mN] (default 0.2)")
    r.add_argument("--max-steps", default="400", metavar="K", help="relaxation steps allowed (default 400)")
    r.add_argument("--gain", default="common", metavar="LAW",
                   help="how lambda is chosen: common (default: one lambda, the paper's path along -f), adaptive "
                        "(per axis from the secant stiffness: finishes from starts compressed along x), per-axis, "
                        "constant (the paper's fixed lambda to the letter)")
    r.add_argument("--save", metavar="PATH", help="write the rest state (.npz) to restart from")
    r.add_argument("--json", action="store_true", help="machine-readable output")
    r.set_defaults(func=_relax)

    e = sim_subparsers.add_parser("energy", help="frictionless elastic energy and boundary forces at an imposed size")
    _size_args(e, required=True)
    e.add_argument("--json", action="store_true", help="machine-readable output")
    e.set_defaults(func=_energy)

    c = sim_subparsers.add_parser("continuation", help="decrease mu gradually from a rest state (path from T_num)")
    _size_args(c, required=False)
    c.add_argument("--from", dest="from_run", metavar="RUN", help="start from a saved rest state (.npz)")
    c.add_argument("--mu-from", default="0.5", metavar="MU", help="first mu (default 0.5)")
    c.add_argument("--mu-to", default="0.05", metavar="MU", help="last mu (default 0.05)")
    c.add_argument("--steps", default="9", metavar="K", help="mu decrements (default 9)")
    c.add_argument("--f-threshold", default="0.2", metavar="MN", help="rest when f < this [mN] (default 0.2)")
    c.add_argument("--save", metavar="PATH", help="write the last rest state (.npz)")
    c.add_argument("--json", action="store_true", help="machine-readable output")
    c.set_defaults(func=_continuation)


def _size_args(p: argparse.ArgumentParser, required: bool) -> None:
    p.add_argument("--lx", required=required, metavar="MM", help="cell size along the courses [mm]")
    p.add_argument("--ly", required=required, metavar="MM", help="cell size along the wales [mm]")
    p.add_argument("--l-over-d", default="62.5", metavar="R", help="stitch length over thread diameter (default 62.5)")
    p.add_argument("--edges", default="64", metavar="N",
                   help="DER edges per stitch (default 64; a multiple of 4 from 16 to 1024; 128 to check refinement)")


def _number(text, option: str, low: float, high: float, allowed: str) -> float:
    from knitrig.sim.errors import SimInputError

    try:
        value = float(text)
    except (TypeError, ValueError):
        raise SimInputError(f"{option} {text!r}: not a number; allowed {allowed}") from None
    if not (math.isfinite(value) and low <= value <= high):
        raise SimInputError(f"{option} {text!r}: out of range; allowed {allowed}")
    return value


def _cell_kwargs(args) -> dict:
    from knitrig.sim.errors import SimInputError

    ratio = _number(args.l_over_d, "--l-over-d", 5.0, 1000.0, "5 to 1000")
    edges = _number(getattr(args, "edges", "64"), "--edges", 16, 1024, "a multiple of 4 from 16 to 1024")
    if edges != int(edges) or int(edges) % 4:
        raise SimInputError(f"--edges {args.edges!r}: not a multiple of 4; allowed a multiple of 4 from 16 to 1024")
    return {"stitch_length": STITCH_LENGTH_MM * 1e-3, "diameter": STITCH_LENGTH_MM * 1e-3 / ratio,
            "n_edges": int(edges)}


def _size(args) -> tuple[float, float]:
    from knitrig.sim.errors import SimInputError

    if args.lx is None or args.ly is None:
        raise SimInputError("cell size: give both --lx MM and --ly MM (or --from RUN)")
    top = STITCH_LENGTH_MM
    lx = _number(args.lx, "--lx", 1e-3, top, f"0 < lx <= {top} mm (the stitch length)")
    ly = _number(args.ly, "--ly", 1e-3, top, f"0 < ly <= {top} mm (the stitch length)")
    return lx * 1e-3, ly * 1e-3


def _start(args, mu: float | None):
    from knitrig.sim.cell.cell import JerseyCell

    if getattr(args, "from_run", None):
        cell = JerseyCell.load(args.from_run)
        if mu is not None:
            cell.mu = mu
        return cell
    lx, ly = _size(args)
    kwargs = _cell_kwargs(args)
    if mu is not None:
        kwargs["mu"] = mu
    return JerseyCell.at_size(lx, ly, **kwargs)


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def _size_block(cell, lx: float, ly: float, fx: float, fy: float) -> dict:
    l_mm = cell.stitch_length * 1e3
    return {"lx_mm": lx * 1e3, "ly_mm": ly * 1e3, "lx_over_l": lx * 1e3 / l_mm, "ly_over_l": ly * 1e3 / l_mm,
            "fx_mN": fx * 1e3, "fy_mN": fy * 1e3}


def _energy_block(cell) -> dict:
    e = cell.energies()
    return {"bending_J": e["bending"], "twisting_J": e["twisting"], "stretching_J": e["stretching"],
            "contact_penalty_J": e["contact"]}


def _braid_block(cell) -> dict:
    from knitrig.sim.cell.braid import braid_of

    b = braid_of(cell)
    return {"tan_theta": b.tan_theta, "phi_alpha": b.phi_alpha, "phi_beta": b.phi_beta, "psi_alpha": b.psi_alpha,
            "psi_beta": b.psi_beta, "ratio_alpha": b.ratio_alpha, "ratio_beta": b.ratio_beta,
            "centreline_distance_over_d": b.centreline_distance / cell.diameter,
            "fc_mN": [float(v) * 1e3 for v in b.f_c], "normal_alpha_mN": b.normal_alpha * 1e3,
            "normal_beta_mN": b.normal_beta * 1e3, "t_bar": [float(v) for v in b.t_bar]}


def _contacts_block(cell) -> list[dict]:
    out = []
    for c in cell.contacts():
        out.append({"segments": [int(c.key[0]), int(c.key[1])], "image": [int(v) for v in c.key[2]],
                    "point_mm": [float(v) * 1e3 for v in c.point_a], "normal": [float(v) for v in c.normal],
                    "normal_mN": c.normal_force * 1e3, "tangential_mN": [float(v) * 1e3 for v in c.tangential_force],
                    "overlap_over_d": c.overlap / cell.diameter, "sticking": bool(c.sticking)})
    return out


def _relax_report(cell, res) -> dict:
    traj = [_size_block(cell, *v) for v in zip(res.lx, res.ly, res.fx, res.fy, strict=True)]
    return {
        "converged": res.converged,
        "message": res.message,
        "mu": cell.mu,
        "edges_per_stitch": cell.n_edges,
        "rest": _size_block(cell, cell.lx, cell.ly, *cell.forces()),
        "trajectory": {k: [t[k] for t in traj] for k in traj[0]} if traj else {},
        "braid": _braid_block(cell),
        "energy": _energy_block(cell),
        "contacts": _contacts_block(cell),
        "increments": res.increments,
        "newton_iterations": res.newton_iterations,
        "rejected_steps": res.rejected_steps,
        "max_overlap_over_d": res.max_overlap / cell.diameter,
        "seconds": res.seconds,
    }


def _print(out: dict, as_json: bool, lines: list[str]) -> None:
    if as_json:
        print(json.dumps(_clean(out), indent=2))
    else:
        print("\n".join(lines))


def _announce_build(args) -> None:
    """Say what happens before the first step: loading a saved state, or building (or reading) the cell."""
    from knitrig.sim.progress import say

    if getattr(args, "from_run", None):
        # reading a saved state takes well under a second: nothing to announce, and a bad file's error stays the
        # only line on stderr
        return
    from knitrig.sim.cell.cache import cache_dir, cell_path, unfit_path

    lx, ly = _size(args)
    kwargs = _cell_kwargs(args)
    if cell_path(lx, ly, **kwargs).is_file():
        say(f"reading the relaxed cell {lx * 1e3:g} x {ly * 1e3:g} mm from the cache {cache_dir()} ...")
    elif unfit_path(lx, ly, **kwargs).is_file():
        say(f"the initial curve does not fit {lx * 1e3:g} x {ly * 1e3:g} mm: starting from a cell of a nearby size "
            f"where it does (cached in {cache_dir()} after its first build) and stretching it there, friction on ...")
    else:
        # measured 20-25 s for a 64-edge cell on a loaded 2-core Xeon @ 2.00GHz
        say(f"building the cell {lx * 1e3:g} x {ly * 1e3:g} mm (relaxing its initial curve without friction: "
            f"first time only, tens of seconds; then cached in {cache_dir()}) ...")


class RelaxationDisplay:
    """The ``relax(..., on_step=...)`` hook that draws a cell relaxation on a :class:`~knitrig.sim.progress.Progress`.

    The share done is how far f has come from its first value down to ``f_threshold``, on a log scale: the
    bar's fraction, or (a bar with a total, e.g. the rest states of a continuation) the unit in progress.
    """

    def __init__(self, bar, f_threshold: float, max_steps: int, prefix: str = "") -> None:
        self.bar, self.f_threshold, self.max_steps = bar, f_threshold, max_steps
        self.restart(prefix)

    def restart(self, prefix: str = "") -> None:
        """A new relaxation begins (the next mu of a continuation): its own first f."""
        self.prefix, self.first = prefix, None

    def __call__(self, step: int, lx: float, ly: float, fx: float, fy: float) -> None:
        import math

        from knitrig.sim.progress import log_fraction

        f = math.hypot(fx, fy)
        self.first = f if self.first is None else self.first
        share = log_fraction(f, self.first, self.f_threshold)
        text = (f"{self.prefix}step {step}/{self.max_steps} f {f * 1e3:.4g} mN (to {self.f_threshold * 1e3:g}), "
                f"lx {lx * 1e3:.4f} mm, ly {ly * 1e3:.4f} mm")
        if self.bar.total is not None:
            self.bar.update(partial=share, text=text)
        else:
            self.bar.update(fraction=share, text=text)


def _relax(args: argparse.Namespace) -> int:
    import time

    from knitrig.sim.cell.relaxation import GAINS, relax
    from knitrig.sim.errors import SimInputError

    if args.gain not in GAINS:  # before the cell is built: that takes seconds to minutes
        raise SimInputError(f"--gain {args.gain!r}: allowed {', '.join(GAINS)}")
    mu = None if args.from_run and args.mu == "0.5" else _number(args.mu, "--mu", 0.0, 10.0, "0 <= mu <= 10")
    f_thr = _number(args.f_threshold, "--f-threshold", 1e-6, 1e4, "0 < f <= 1e4 mN") * 1e-3
    steps = int(_number(args.max_steps, "--max-steps", 1, 100000, "1..100000"))
    t0 = time.perf_counter()
    _announce_build(args)
    cell = _start(args, mu)
    from knitrig.sim.progress import Progress

    with Progress("sim relax") as bar:
        res = relax(cell, f_threshold=f_thr, max_steps=steps, gain=args.gain,
                    on_step=RelaxationDisplay(bar, f_thr, steps))
    out = _relax_report(cell, res)
    out["gain"] = args.gain
    out["seconds"] = time.perf_counter() - t0
    if getattr(cell, "prepared_from", None):
        out["built_at_mm"] = [v * 1e3 for v in cell.prepared_from]
    if args.save:
        cell.save(args.save)
        out["saved"] = args.save
    r = out["rest"]
    _print(out, args.json, [
        f"relaxation (mu = {cell.mu:g}): {res.message}",
        f"  rest lx = {r['lx_mm']:.4f} mm ({r['lx_over_l']:.4f} l), ly = {r['ly_mm']:.4f} mm ({r['ly_over_l']:.4f} l)",
        f"  fx = {r['fx_mN']:.4f} mN, fy = {r['fy_mN']:.4f} mN; {res.increments} increments, "
        f"{res.newton_iterations} Newton iterations, {out['seconds']:.1f} s",
        f"  braid tan(theta) = {out['braid']['tan_theta']}, max overlap {out['max_overlap_over_d']:.4f} d",
    ])
    return 0 if res.converged else 1


def _energy(args: argparse.Namespace) -> int:
    import time

    from knitrig.sim.cell.relaxation import energy_point

    t0 = time.perf_counter()
    lx, ly = _size(args)
    cell = energy_point(lx, ly, **_cell_kwargs(args))
    fx, fy = cell.forces()
    out = {"lx_mm": lx * 1e3, "ly_mm": ly * 1e3, "energy": _energy_block(cell), "fx_mN": fx * 1e3, "fy_mN": fy * 1e3,
           "newton_iterations": cell.newton_iterations, "max_overlap_over_d": cell.max_overlap() / cell.diameter,
           "edges_per_stitch": cell.n_edges, "seconds": time.perf_counter() - t0}
    e = out["energy"]
    _print(out, args.json, [
        f"frictionless cell {lx * 1e3:.4f} x {ly * 1e3:.4f} mm",
        f"  energy: bending {e['bending_J']:.4e} J, twisting {e['twisting_J']:.4e} J, "
        f"stretching {e['stretching_J']:.4e} J",
        f"  fx = {fx * 1e3:.4f} mN, fy = {fy * 1e3:.4f} mN ({out['seconds']:.1f} s)",
    ])
    return 0


def _continuation(args: argparse.Namespace) -> int:
    import time

    from knitrig.sim.cell.relaxation import continuation

    mu_from = _number(args.mu_from, "--mu-from", 0.0, 10.0, "0 <= mu <= 10")
    mu_to = _number(args.mu_to, "--mu-to", 0.0, 10.0, "0 <= mu <= 10")
    steps = int(_number(args.steps, "--steps", 1, 1000, "1..1000"))
    f_thr = _number(args.f_threshold, "--f-threshold", 1e-6, 1e4, "0 < f <= 1e4 mN") * 1e-3
    t0 = time.perf_counter()
    _announce_build(args)
    cell = _start(args, mu_from)
    mus = [mu_from + (mu_to - mu_from) * k / steps for k in range(steps + 1)]
    from knitrig.sim.progress import Progress

    with Progress("sim continuation", total=len(mus), unit="rest states") as bar:
        # continuation() relaxes with relax()'s own max_steps (400)
        display = RelaxationDisplay(bar, f_thr, 400, f"mu {mus[0]:.3g}: ")

        def rest(mu: float, res) -> None:
            done = bar.done + 1
            bar.update(done=done, partial=0.0, text=f"rest state at mu {mu:.3g}", force=True)
            display.restart(f"mu {mus[min(done, steps)]:.3g}: ")

        path = continuation(cell, mu_from, mu_to, n_steps=steps, f_threshold=f_thr, on_step=display, on_rest=rest)
    states = []
    for mu, res in path:
        states.append({"mu": mu, "converged": res.converged,
                       "rest": _size_block(cell, res.lx[-1], res.ly[-1], res.fx[-1], res.fy[-1]),
                       "increments": res.increments, "newton_iterations": res.newton_iterations})
    out = {"converged": all(s["converged"] for s in states), "states": states,
           "rest": states[-1]["rest"], "braid": _braid_block(cell), "energy": _energy_block(cell),
           "seconds": time.perf_counter() - t0}
    if args.save:
        cell.save(args.save)
        out["saved"] = args.save
    lines = [f"continuation in mu from {mu_from:g} to {mu_to:g}:"]
    for s in states:
        r = s["rest"]
        lines.append(f"  mu {s['mu']:.3f}: lx/l {r['lx_over_l']:.4f}, ly/l {r['ly_over_l']:.4f}"
                     f"{'' if s['converged'] else ' (not at rest)'}")
    _print(out, args.json, lines)
    return 0 if out["converged"] else 1
