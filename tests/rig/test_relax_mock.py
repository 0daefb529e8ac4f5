"""The relaxation controller driving the real drivers over the emulators (the in-process mock rig).

The fabric here is the profile's ``elastic`` one (frictionless, ``F = k (d - N l_rest)`` per axis when
taut, k = 20 N/m): the loop's behaviour is then known exactly, so the checks are exact results, not
earlier outputs.  The DER fabric is exercised by the `knitrig relax` tests.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from knitrig.rig.control.protocols import cycle, stretch_to
from knitrig.rig.control.relaxation import RelaxPlan, relax, resume, summary
from knitrig.rig.control.safety import UntrustedPositionError
from knitrig.rig.drivers.force_errors import SensorSaturatedError
from knitrig.rig.runs import catalog

N = 50
K = 20.0  # N/m, ElasticFabric stiffness per axis (total force per unit spacing)
DX_REST, DY_REST = N * 3.4e-3, N * 3.0e-3
FAST = dict(settle_window=0.25, force_rate=0.05, mechanical_settle=0.05, poll=0.005, confirm_interval=0.05)


@pytest.fixture
def fast_profile(knitrig_profile_factory):
    def make(**more):
        return knitrig_profile_factory("mock-elastic", **{
            "emulator.fabric": "elastic", "camera.width_px": 480, "camera.height_px": 384, "camera.pixel_mm": 0.4,
            "relaxation.max_step_mm": 10.0, **more})
    return make


@pytest.fixture
def rig(knitrig_open_rig, fast_profile):
    return knitrig_open_rig(fast_profile())


def true_f(world) -> float:
    Fx, Fy = world.forces()
    return math.hypot(Fx, Fy) / N


def noise_margin(profile) -> float:
    """Largest excess of the true f over f_min that k noisy readings all below f_min can hide (4 sigma), N."""
    return 4 * math.sqrt(2) * profile.emulator.noise_N / N


def assert_motors_stopped(world) -> None:
    before = world.spacing()
    time.sleep(0.3)
    assert world.spacing() == before


def assert_motion_ended_at(world, setpoint, timeout=5.0) -> None:
    deadline = time.monotonic() + timeout
    last = world.spacing()
    while time.monotonic() < deadline:
        time.sleep(0.2)
        now = world.spacing()
        if now == last:
            break
        last = now
    assert last == pytest.approx(setpoint, abs=2e-5)
    assert_motors_stopped(world)


@pytest.mark.parametrize("start_mm", [(210.0, 190.0), (235.0, 160.0), (180.0, 205.0)])
def test_converges_below_f_min_from_several_starts(rig, knitrig_session, start_mm) -> None:
    session = knitrig_session(rig, camera=False, **FAST)
    plan = RelaxPlan(start=(start_mm[0] * 1e-3, start_mm[1] * 1e-3), max_step=10e-3)
    out = relax(session, plan)
    assert out.exit_status == "converged" and out.converged, out.reason
    assert true_f(rig.world) < session.settings.f_min + noise_margin(rig.profile)
    dx, dy = rig.world.spacing()  # the readback the controller reported is where the bars are
    assert out.last.dx == pytest.approx(dx, abs=2e-5) and out.last.dy == pytest.approx(dy, abs=2e-5)
    s = catalog.summarise(out.run_file)
    assert s["exit_status"] == "converged" and s["steps"] == out.steps
    assert [(t["from"], t["to"]) for t in catalog.transitions(out.run_file)] == [
        (t.old, t.new) for t in session.machine.history] == [("idle", "armed"), ("armed", "running"),
                                                              ("running", "done")]
    rows = catalog.samples(out.run_file)
    steps = rows[rows["phase"] == 3]
    assert list(steps["step"]) == list(range(out.steps + 1))
    assert np.all(np.diff(rows["t"]) >= 0)
    meta = catalog.metadata(out.run_file)
    assert meta["profile"]["name"] == "mock-elastic" and set(meta["devices"]) == {"stage", "force_sensor", "camera"}
    js = summary(out)
    assert set(js) == {"dx_mm", "dy_mm", "lx_mm", "ly_mm", "fx_mN", "fy_mN", "converged", "steps", "seconds",
                       "run_file"}


def test_fixed_gain_contracts_the_error_by_exactly_one_minus_lambda_k(rig, knitrig_session) -> None:
    """On a linear fabric d_{n+1} - d_rest = (1 - lambda k) (d_n - d_rest): with lambda k = 1/2 it halves."""
    session = knitrig_session(rig, camera=False, **FAST)
    lam = 0.5 / K
    out = relax(session, RelaxPlan(start=(0.240, 0.215), gain=lam, max_step=50e-3))
    assert out.converged, out.reason
    rows = catalog.samples(out.run_file)
    steps = rows[rows["phase"] == 3]
    ex = steps["dx"] - DX_REST
    ey = steps["dy"] - DY_REST
    ratios = np.concatenate([ex[1:] / ex[:-1], ey[1:] / ey[:-1]])
    assert len(ratios) >= 4
    assert ratios == pytest.approx(0.5, abs=0.02)  # noise 2 mN on a force of >= 0.1 N, and 0.0125 mm steps


def test_tuned_gain_measures_the_fabric_stiffness(rig, knitrig_session) -> None:
    session = knitrig_session(rig, camera=False, **FAST)
    out = relax(session, RelaxPlan(start=(0.215, 0.195), max_step=10e-3))
    assert out.converged and out.extra["gain_law"] == "tuned"
    k = np.array(out.extra["stiffness_N_per_m"], dtype=float)
    assert k.shape[1] == 2 and np.isfinite(k).sum() >= 2
    assert k[np.isfinite(k)] == pytest.approx(K, rel=0.05)


def test_start_past_a_soft_limit_is_refused_before_anything_moves(rig, knitrig_session) -> None:
    session = knitrig_session(rig, camera=False, **FAST)
    before = rig.world.spacing()
    with pytest.raises(Exception, match=r"start dx = 320\.000 mm lies outside the soft travel limits"):
        relax(session, RelaxPlan(start=(0.320, 0.190)))
    assert rig.world.spacing() == before and session.run is None and session.state == "idle"


def test_a_step_past_a_soft_limit_is_not_sent_and_the_run_ends_at_the_limit(knitrig_open_rig, fast_profile,
                                                                               knitrig_session) -> None:
    # x travel ends at 200 mm where the fabric still pulls fx = 12 mN: the step to 190 mm is never sent; the
    # controller goes to the limit, and once the fabric pushes only against it the run ends there, not converged,
    # naming the limit and the profile field (a step past the limit used to end the run in a fault)
    rig = knitrig_open_rig(fast_profile(**{"stage.x.travel_mm": [200.0, 300.0], "relaxation.start_mm": [240.0, 150.0]}))
    session = knitrig_session(rig, camera=False, **FAST)
    out = relax(session, RelaxPlan(start=(0.240, 0.150), gain=1.0, max_step=10e-3))
    assert out.exit_status == "not_converged", out.reason
    assert "the fabric's rest lies beyond the soft travel limit at dx = 200.000 mm" in out.reason
    assert "stage.x.travel_mm" in out.reason
    assert rig.world.spacing()[0] == pytest.approx(0.200, abs=2e-5)  # at the limit, never beyond
    assert out.last.dx == pytest.approx(0.200, abs=2e-5) and out.last.fx * 1e3 > session.settings.f_min * 1e3
    assert catalog.summarise(out.run_file)["exit_status"] == "not_converged"


def _inject_at_step(session, step, action):
    def listener(record):
        if record["step"] == step:
            action()
    return listener


@pytest.mark.parametrize("fault, params, words", [
    ("saturate", {"channel": "x"}, "full scale"),
    ("stale", {}, "keeps sending sample .* again"),
    ("alarm", {}, "alarm"),
    ("disconnect", {}, "gone|disconnect|went away|closed"),
])
def test_faults_mid_run_end_in_fault_with_motors_stopped_and_the_file_complete(
        rig, knitrig_session, fault, params, words) -> None:
    import re

    session = knitrig_session(rig, camera=False, **FAST)
    # alarm and disconnect act during a move: inject them after step 1, the next move trips them
    out = relax(session, RelaxPlan(start=(0.215, 0.195), max_step=10e-3),
                progress=_inject_at_step(session, 1, lambda: rig.world.faults.inject(fault, **params)))
    assert out.exit_status == "fault" and session.state == "fault"
    assert re.search(words, out.reason, re.I), out.reason
    if fault == "disconnect":
        # the cable is gone: GRBL finishes the move it was given and nothing more can be sent
        assert_motion_ended_at(rig.world, session.setpoint)
    else:
        assert_motors_stopped(rig.world)
    s = catalog.summarise(out.run_file)
    assert s["exit_status"] == "fault" and s["reason"] == out.reason[:240]
    assert catalog.transitions(out.run_file)[-1]["to"] == "fault"
    assert s["samples"] > 0 and s["steps"] >= 1


def test_force_ceiling_holds_and_stops_during_the_stretch(knitrig_open_rig, fast_profile, knitrig_session) -> None:
    rig = knitrig_open_rig(fast_profile(**{"force_sensor.ceiling_N": 0.5}))
    session = knitrig_session(rig, camera=False, **FAST)
    out = relax(session, RelaxPlan(start=(0.215, 0.195)))
    assert out.exit_status == "fault" and "above the ceiling" in out.reason
    assert_motors_stopped(rig.world)
    Fx, Fy = rig.world.forces()
    assert max(Fx, Fy) < 0.5 + 0.1  # stopped within one poll of crossing it (k 20 N/m x 10 mm/s x poll)
    rows = catalog.samples(out.run_file)
    assert np.nanmax(np.abs(rows["Fx"])) > 0.5 - 0.01


def test_operator_abort_from_another_thread(rig, knitrig_session) -> None:
    session = knitrig_session(rig, camera=False, **FAST)
    t = threading.Thread(target=lambda: (time.sleep(0.5), session.abort("test: operator abort")))
    t.start()
    out = relax(session, RelaxPlan(start=(0.215, 0.195), max_step=2e-3))
    t.join()
    assert out.exit_status == "aborted" and session.state == "aborted" and "operator abort" in out.reason
    assert_motors_stopped(rig.world)
    assert catalog.summarise(out.run_file)["exit_status"] == "aborted"


def test_estop_leaves_the_position_untrusted_until_homed(rig, knitrig_session) -> None:
    session = knitrig_session(rig, camera=False, **FAST)
    t = threading.Thread(target=lambda: (time.sleep(0.5), session.estop("test: red button")))
    t.start()
    out = relax(session, RelaxPlan(start=(0.215, 0.195), max_step=2e-3))
    t.join()
    assert out.exit_status == "fault" and "E-stop" in out.reason and not session.position_trusted
    assert_motors_stopped(rig.world)
    with pytest.raises(UntrustedPositionError, match="home"):
        relax(session, RelaxPlan(start=(0.200, 0.180)))


def test_hold_and_go_on_from_another_thread(rig, knitrig_session) -> None:
    session = knitrig_session(rig, camera=False, **FAST)
    seen = []
    session.subscribe(lambda tr: seen.append(tr.new))

    def operator():
        time.sleep(0.6)
        session.hold("test: look closer")
        while session.state != "holding":
            time.sleep(0.01)
        held = rig.world.spacing()
        time.sleep(0.3)
        assert rig.world.spacing() == held
        session.go_on("test: carry on")

    t = threading.Thread(target=operator)
    t.start()
    out = relax(session, RelaxPlan(start=(0.215, 0.195), max_step=10e-3))
    t.join()
    assert out.converged, out.reason
    assert seen == ["armed", "running", "holding", "running", "done"]


def test_resume_after_a_fault_is_a_new_linked_segment_that_replays_nothing(rig, knitrig_session) -> None:
    session = knitrig_session(rig, camera=False, **FAST)
    first = relax(session, RelaxPlan(start=(0.215, 0.195), max_step=5e-3),
                  progress=_inject_at_step(session, 2, lambda: rig.world.faults.inject("saturate", channel="y")))
    assert first.exit_status == "fault"
    rig.world.faults.clear()
    # A sample the amplifier sent before the fault was cleared may still be waiting (on a loaded machine the
    # emulator's stream runs a few samples behind); the operator resumes once the reading is back, so does
    # the test.
    deadline = time.monotonic() + 10.0
    while True:
        try:
            rig.force_sensor.read()
            break
        except SensorSaturatedError:
            assert time.monotonic() < deadline, "the force reading stayed saturated after the fault was cleared"
    here = rig.world.spacing()
    second = resume(session, RelaxPlan(start=(0.215, 0.195), max_step=5e-3))
    assert second.converged, second.reason
    meta = catalog.metadata(second.run_file)
    assert meta["previous_run"] == catalog.summarise(first.run_file)["run_id"] and meta["segment"] == 2
    rows = catalog.samples(second.run_file)
    first_row = rows[0]
    assert (first_row["dx_set"], first_row["dy_set"]) == pytest.approx(here, abs=2e-5)  # from where it stood
    assert np.all(rows["dx_set"] <= here[0] + 2e-5)  # never back out to the old start
    assert rows[rows["phase"] == 3]["step"][0] == first.steps


def test_stretch_to_target_and_cycles(rig, knitrig_session) -> None:
    session = knitrig_session(rig, camera=False, **FAST)
    out = stretch_to(session, (0.200, 0.170), max_step=10e-3)
    assert out.converged and rig.world.spacing() == pytest.approx((0.200, 0.170), abs=2e-5)
    F_at_a = out.last.Fx, out.last.Fy
    assert F_at_a == pytest.approx((K * (0.200 - DX_REST), K * (0.170 - DY_REST)), abs=0.01)
    out = cycle(session, (0.200, 0.170), (0.200, 0.190), cycles=2, max_step=10e-3)
    assert out.converged and rig.world.spacing() == pytest.approx((0.200, 0.170), abs=2e-5)
    # a frictionless fabric has no memory: back at a, the same forces
    assert (out.last.Fx, out.last.Fy) == pytest.approx(F_at_a, abs=0.01)
    rows = catalog.samples(out.run_file)
    assert np.nanmax(rows["dy"]) == pytest.approx(0.190, abs=2e-5)


def test_hold_mid_move_stops_there_and_go_on_sends_the_same_target_again(
        knitrig_open_rig, fast_profile, knitrig_session) -> None:
    rig = knitrig_open_rig(fast_profile(**{"emulator.time_scale": 2.0}))  # the 45 mm move to start takes ~2.5 s
    session = knitrig_session(rig, camera=False, **FAST)
    held_at = []

    def operator():
        while rig.world.spacing()[0] < DX_REST + 10e-3:  # well into the move to the start
            time.sleep(0.005)
        session.hold("test: hold mid-move")
        while session.state != "holding":
            time.sleep(0.005)
        held_at.append(rig.world.spacing())
        time.sleep(0.3)
        held_at.append(rig.world.spacing())
        session.go_on("test: go on")

    t = threading.Thread(target=operator)
    t.start()
    out = relax(session, RelaxPlan(start=(0.215, 0.195), max_step=10e-3))
    t.join()
    assert out.converged, out.reason
    assert held_at[0] == held_at[1] and held_at[0][0] < 0.215 - 5e-3  # stopped short of the start, and stayed
    rows = catalog.samples(out.run_file)
    start_row = rows[rows["phase"] == 3][0]
    assert (start_row["dx"], start_row["dy"]) == pytest.approx((0.215, 0.195), abs=2e-5)  # then went on there
    assert [t["to"] for t in catalog.transitions(out.run_file)] == ["armed", "running", "holding", "running", "done"]
