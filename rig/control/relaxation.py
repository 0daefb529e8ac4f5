"""The paper's relaxation protocol on the rig, closed loop.

From a stretched start (dx0, dy0) repeat: move, wait for motion done, mechanical settle, force settle,
average the readings, then step ``d_i <- d_i - lambda F_i`` (bounded, rate limited) until
f = |(fx, fy)| < f_min holds for k readings.  ``lambda`` is the profile's fixed gain (the paper's law) or is
chosen from the stiffness the steps themselves measure along the direction of travel (a secant estimate
``k = dF.dd / |dd|^2``, ``lambda = safety / k``): no extra probing moves, no reversal of travel, which with
friction would change the state being relaxed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from knitrig.rig.control.session import Outcome, Session, StepReading
from knitrig.rig.errors import KnitrigError

Progress = Callable[[dict[str, Any]], None]


class RelaxationInputError(KnitrigError):
    """A relaxation parameter is out of range."""


@dataclass(frozen=True)
class RelaxPlan:
    """What one relaxation does (SI units).

    Attributes
    ----------
    start : (float, float) or None
        Stretched start (dx0, dy0), m; None starts from where the stage is (a resume).
    gain : float or None
        Fixed lambda, m/N (the paper's law); None chooses it from the measured stiffness.
    max_step : float
        Largest step |(ddx, ddy)|, m.
    max_steps : int
        Steps before giving up (``not_converged``).
    safety : float
        Fraction of the secant (Newton) step the tuned gain takes, 0 < safety <= 1.
    growth : float
        Rate limit: a step is at most ``growth`` times the previous one (plus a tenth of ``max_step``).
    """

    start: tuple[float, float] | None
    gain: float | None = None
    max_step: float = 5e-3
    max_steps: int = 200
    safety: float = 0.8
    growth: float = 2.0

    def __post_init__(self) -> None:
        if self.gain is not None and not (self.gain > 0 and math.isfinite(self.gain)):
            raise RelaxationInputError(f"gain = {self.gain} m/N must be a positive number "
                                       f"(relaxation.gain_mm_per_N in the profile), or omitted to tune it")
        if not self.max_step > 0:
            raise RelaxationInputError(f"max_step = {self.max_step} m must be positive (relaxation.max_step_mm)")
        if not 0 < self.safety <= 1:
            raise RelaxationInputError(f"safety = {self.safety} must lie in (0, 1]")


@dataclass
class GainLaw:
    """``lambda``: fixed (one number, the paper's law), or tuned per axis from the measured stiffness.

    Tuned: the first step goes half a max step along -F; every step then gives a secant stiffness per axis,
    ``k_i = dF_i / dd_i`` (kept when the axis moved and its force changed above the noise, and k_i > 0), and
    ``lambda_i = safety / k_i``.  An axis not measured yet borrows the stiffness along the travel,
    ``k = dF.dd / |dd|^2``.  A fabric is far stiffer along one axis than the other (the DER cell: about ten
    times along y), so one lambda for both would either crawl along x or overshoot along y.
    """

    fixed: float | None
    max_step: float
    safety: float = 0.8
    noise_floor: float = 5e-3  # N: smaller force changes say nothing about the stiffness
    min_travel: float = 5e-6  # m: smaller moves of an axis say nothing about its stiffness (5 stage steps)
    gain: float | None = None
    gains: np.ndarray | None = None
    stiffness: list[list[float]] = field(default_factory=list)
    _k_axis: list[float] = field(default_factory=lambda: [math.nan, math.nan])
    _k_travel: float = math.nan

    def __post_init__(self) -> None:
        self.gain = self.fixed
        if self.fixed is not None:
            self.gains = np.array([self.fixed, self.fixed])

    def step(self, F: np.ndarray) -> np.ndarray:
        """The raw step ``-lambda F``, m (before bounds); on the first tuned step, half a max step along -F."""
        if self.gains is None:
            norm = float(np.hypot(*F))
            return -F * (0.5 * self.max_step / norm) if norm > 0 else np.zeros(2)
        return -self.gains * F

    def update(self, dd: np.ndarray, dF: np.ndarray) -> None:
        """Learn from one step: displacement ``dd``, m, and force change ``dF``, N (tuned law only)."""
        if self.fixed is not None:
            return
        travel = float(dd @ dd)
        if travel > 0 and float(np.hypot(*dF)) >= self.noise_floor:
            k = float(dF @ dd) / travel
            if k > 0:
                self._k_travel = k
        measured = [math.nan, math.nan]
        for i in range(2):
            if abs(dd[i]) >= self.min_travel and abs(dF[i]) >= self.noise_floor:
                k = float(dF[i] / dd[i])
                if k > 0:  # k <= 0: friction let go or noise; keep what we had
                    self._k_axis[i] = measured[i] = k
        self.stiffness.append(measured)
        ks = [k if math.isfinite(k) else self._k_travel for k in self._k_axis]
        if all(math.isfinite(k) for k in ks):
            self.gains = self.safety / np.array(ks)
            self.gain = float(np.sqrt(self.gains[0] * self.gains[1]))


def bounded(step: np.ndarray, max_step: float, previous: float | None, growth: float) -> np.ndarray:
    """Clip the step's length to ``max_step`` and to ``growth`` x the previous length (+ max_step / 10)."""
    length = float(np.hypot(*step))
    cap = max_step if previous is None else min(max_step, growth * previous + 0.1 * max_step)
    return step * (cap / length) if length > cap else step


def within_limits(setpoint: np.ndarray, step: np.ndarray,
                  limits: tuple[tuple[float, float], tuple[float, float]]) -> tuple[np.ndarray, list[str]]:
    """The step's target ``setpoint + step`` [m] clipped into the soft travel limits ``((dx_min, dx_max),
    (dy_min, dy_max))`` [m], and the axes that were clipped (``"dx"``, ``"dy"``).

    A relaxation step is the controller's choice, not the operator's: one that would cross a limit goes to the
    limit (the safety layer refuses anything beyond it, and a run that faulted there lost the relaxation: the
    default mock's start is 1 mm below its y limit and one step in a dozen runs asked for 0.8 mm more).
    """
    target = np.asarray(setpoint, dtype=float) + np.asarray(step, dtype=float)
    lo = np.array([limits[0][0], limits[1][0]])
    hi = np.array([limits[0][1], limits[1][1]])
    clipped = np.clip(target, lo, hi)
    return clipped, [axis for axis, a, b in zip(("dx", "dy"), target, clipped, strict=True) if a != b]


def progress_record(session: Session, r: StepReading) -> dict[str, Any]:
    """What a progress callback gets after each step: step, state, f and f_min (mN), dx, dy, lx, ly (mm),
    fx, fy (mN); lx, ly are NaN when the camera measured nothing."""
    mm = 1e3
    return {"step": r.step, "state": session.state, "f_mN": r.f * mm, "f_min_mN": session.settings.f_min * mm,
            "dx_mm": r.dx * mm, "dy_mm": r.dy * mm, "lx_mm": r.lx * mm, "ly_mm": r.ly * mm,
            "fx_mN": r.fx * mm, "fy_mN": r.fy * mm}


def relax(session: Session, plan: RelaxPlan, progress: Progress | None = None) -> Outcome:
    """Run one relaxation segment on ``session`` and return how it ended (the run file is closed).

    A fault, an abort or an E-stop ends the segment in ``fault``/``aborted`` with the motors stopped;
    :func:`resume` then continues from the present physical state as a new, linked segment.
    """
    say = progress or (lambda record: None)
    start = plan.start
    meta = {"plan": {"start_m": start, "gain_m_per_N": plan.gain, "max_step_m": plan.max_step,
                     "max_steps": plan.max_steps, "safety": plan.safety, "growth": plan.growth}}
    if start is not None:  # refuse a start past the limits before the run file exists
        from knitrig.rig.control.safety import check_target

        check_target(start[0], start[1], session.stage.limits, "start")
    session.arm("relaxation", "relaxation armed" if start is not None else "relaxation resumed from present state",
                extra_metadata=meta)
    law = GainLaw(plan.gain, plan.max_step, plan.safety, noise_floor=0.02 * session.settings.stitches
                  * session.settings.f_min)
    last: StepReading | None = None
    first_step = session.step
    try:
        session.start()
        if start is not None:
            status = session.move(start[0], start[1], "start")
        else:
            status = session.position()
            session.setpoint = (status.dx, status.dy)
        session.settle()
        last = session.average(status)
        say(progress_record(session, last))
        previous_len: float | None = None
        k = session.settings.converged_readings
        while True:
            if last.f < session.settings.f_min and session.confirm(k):
                outcome = session.end(True, f"f = {last.f * 1e3:.3f} mN below f_min = "
                                            f"{session.settings.f_min * 1e3:.3f} mN for {k} readings")
                break
            if session.step - first_step >= plan.max_steps:
                outcome = session.end(False, f"not converged after {plan.max_steps} steps "
                                             f"(f = {last.f * 1e3:.3f} mN); give a larger --max-steps "
                                             f"(relaxation.max_steps in the profile) or a larger gain")
                break
            F = np.array([last.Fx, last.Fy])
            d = bounded(law.step(F), plan.max_step, previous_len, plan.growth)
            setpoint = np.array([session.setpoint[0], session.setpoint[1]])
            target, clipped = within_limits(setpoint, d, session.stage.limits)
            if clipped:
                where = ", ".join(f"{axis} = {target[0 if axis == 'dx' else 1] * 1e3:.3f} mm" for axis in clipped)
                held = [0 if axis == "dx" else 1 for axis in clipped]
                free_f = [f for i, f in enumerate((last.fx, last.fy)) if i not in held]
                # at the limit already on the clipped axes, and the other axis at rest: nothing left to relax
                if all(target[i] == setpoint[i] for i in held) and \
                        math.hypot(*free_f) < session.settings.f_min:
                    outcome = session.end(False, f"the fabric's rest lies beyond the soft travel limit at {where} "
                                                 f"(f = {last.f * 1e3:.3f} mN): widen stage.{clipped[0][1]}."
                                                 f"travel_mm in the profile if the rig allows it")
                    break
                session.note(f"step {session.step + 1} target clipped to the soft travel limit at {where}",
                             "warning")
            d = target - setpoint
            previous_len = float(np.hypot(*d))
            session.step += 1
            status = session.move(float(target[0]), float(target[1]), f"step {session.step} target")
            session.settle()
            new = session.average(status)
            law.update(np.array([new.dx - last.dx, new.dy - last.dy]), np.array([new.Fx - last.Fx, new.Fy - last.Fy]))
            last = new
            say(progress_record(session, last))
    except Exception as exc:
        outcome = session.fail(exc)
    outcome.last = last
    outcome.steps = session.step
    outcome.extra.update({"gain_m_per_N": None if law.gains is None else [float(g) for g in law.gains],
                          "gain_law": "fixed" if plan.gain is not None else "tuned",
                          "stiffness_N_per_m": [list(k) for k in law.stiffness]})
    return session.finish(outcome)


def resume(session: Session, plan: RelaxPlan, progress: Progress | None = None) -> Outcome:
    """Continue a relaxation that ended in a fault or an abort, from where the fabric is now.

    A new run segment (file) linked to the previous one; nothing is replayed: the friction makes the
    fabric's history part of its state, so the loop restarts from the present readback.
    """
    from dataclasses import replace

    return relax(session, replace(plan, start=None), progress)


def summary(outcome: Outcome) -> dict[str, Any]:
    """The JSON summary of `knitrig relax` (keys are a contract)."""
    r = outcome.last

    def mm(v: float | None) -> float | None:
        return None if v is None or not math.isfinite(v) else v * 1e3

    return {
        "dx_mm": mm(r.dx if r else None), "dy_mm": mm(r.dy if r else None),
        "lx_mm": mm(r.lx if r else None), "ly_mm": mm(r.ly if r else None),
        "fx_mN": mm(r.fx if r else None), "fy_mN": mm(r.fy if r else None),
        "converged": bool(outcome.converged), "steps": int(outcome.steps), "seconds": round(outcome.seconds, 3),
        "run_file": outcome.run_file,
    }
