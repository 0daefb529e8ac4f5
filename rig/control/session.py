"""What every protocol does on the rig: arm, move, settle, average, look, record, stop; and take commands.

A :class:`Session` holds the three roles, the state machine, the run file of the present segment and the
command queue.  Protocols (:mod:`knitrig.rig.control.relaxation`, :mod:`knitrig.rig.control.protocols`) are loops
over its
steps.  Operator commands (:meth:`Session.abort`, :meth:`Session.hold`, :meth:`Session.go_on`) may come from any
thread (a web server): they are queued and acted on by the control thread within one poll interval, between
two device calls.  The E-stop (:meth:`Session.emergency_stop`, also :meth:`Session.estop`) does not wait: it
goes down the stage's stop lane from the calling thread at once, whatever the control thread is doing, and
is then queued so that the protocol ends in ``fault``.  Every force reading the session takes is checked
(ceiling, staleness) and written to the run file.
"""

from __future__ import annotations

import logging
import math
import queue
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from knitrig.rig.control.looks import Look
from knitrig.rig.control.safety import (
    ForceCeilingError,
    SafetyError,
    UntrustedPositionError,
    check_reading,
    check_target,
)
from knitrig.rig.control.states import TERMINAL, StateError, StateMachine, Transition
from knitrig.rig.errors import KnitrigError
from knitrig.rig.roles import Camera, ForceReading, ForceSensor, Stage, StageStatus
from knitrig.rig.runs.runfile import PHASE_CODES, STATE_CODES, FrameSpec, RunFile

# A stored (binned) frame keeps at least this many pixels per period.  Measured on 2 x 2-binned renders of a Jersey
# (analysis.periodicity.render_jersey, 1280 x 1024, courses of 16-26 px): the re-measure of the binned frame was
# wrong (a doubled course or wale) in 7 of 63 frames, all with binned periods of 8.25-11.5 px (half-integers among
# them), none at 12 px or more.
STORED_PERIOD_MIN_PX = 12.0

log = logging.getLogger("knitrig.control")

# (lx, ly, lx_sigma, ly_sigma), m, from one frame; or a Look (with lattice_found and quality)
Measure = Callable[[Any], "tuple[float, float, float, float] | Look"]


class AbortRequested(KnitrigError):
    """The operator aborted the run."""


class EStopRequested(KnitrigError):
    """The operator pressed E-stop."""


@dataclass(frozen=True)
class Settings:
    """Everything a session needs from the profile, in SI units.

    Attributes
    ----------
    stitches : int
        N.
    f_min : float
        Rest threshold of f = |(fx, fy)|, N per row/column.
    ceiling : float
        Force ceiling on |Fx|, |Fy|, N.
    stale_after : float
        Watchdog limit on a reading's age, s.
    mechanical_settle : float
        Wait after motion done, s.
    force_rate : float
        Force settled when both |dF/dt| are below this, N/s.
    dwell_cap : float
        Longest wait for force settle, s.
    settle_window : float
        Span of readings over which dF/dt is fitted, s.
    average_readings, converged_readings : int
        Readings averaged per step; k, readings that must all be below f_min.
    position_tolerance : float
        Motion done = idle and within this of the target, m.
    max_speed : float
        Slowest axis speed, m/s (for the motion timeout).
    poll : float
        Poll interval while waiting, s.
    confirm_interval : float
        Time between two of the k readings that confirm a rest, s.
    pixel_mm : float or None
        Scale of the camera's frames, mm per pixel (stored with the frames of the run file).
    lattice_tolerance : float
        Relative difference of the camera's lx, ly from dx / N, dy / N above which a look is flagged.
    """

    stitches: int = 50
    f_min: float = 8e-3
    ceiling: float = 20.0
    stale_after: float = 1.0
    stale_moving: float | None = None  # the stale window while the stage moves, s (None: stale_after)
    mechanical_settle: float = 0.2
    force_rate: float = 0.01
    dwell_cap: float = 3.0
    settle_window: float = 0.5
    average_readings: int = 4
    converged_readings: int = 3
    position_tolerance: float = 1e-5
    max_speed: float = 10e-3
    poll: float = 0.01
    confirm_interval: float = 0.5
    status_poll: float = 0.1
    pixel_mm: float | None = None
    lattice_tolerance: float = 0.1

    @classmethod
    def from_profile(cls, profile: Any, f_min_mN: float | None = None) -> Settings:
        """Settings of a :class:`knitrig.rig.profiles.models.Profile` (``f_min_mN`` overrides the profile's)."""
        st = profile.settle
        return cls(
            stitches=profile.sample.stitches,
            f_min=(profile.sample.f_min_mN if f_min_mN is None else f_min_mN) * 1e-3,
            ceiling=profile.force_sensor.ceiling_N,
            stale_after=profile.force_sensor.stale_after_s,
            stale_moving=profile.moving_stale_after_s(),
            mechanical_settle=st.mechanical_s,
            force_rate=st.force_rate_N_per_s,
            dwell_cap=st.dwell_cap_s,
            average_readings=st.average_readings,
            converged_readings=st.converged_readings,
            position_tolerance=profile.stage.position_tolerance_mm * 1e-3,
            max_speed=min(profile.stage.x.max_speed_mm_s, profile.stage.y.max_speed_mm_s) * 1e-3,
            status_poll=1.0 / profile.stage.status_poll_hz,
            pixel_mm=getattr(profile.camera, "pixel_mm", None),
            lattice_tolerance=getattr(profile.camera, "lattice_tolerance", 0.1),
        )


@dataclass
class StepReading:
    """The averaged reading that ends a step (SI units; lx/ly NaN when the camera gave nothing)."""

    step: int
    t: float
    dx_set: float
    dy_set: float
    dx: float
    dy: float
    Fx: float
    Fy: float
    fx: float
    fy: float
    f: float
    lx: float = math.nan
    ly: float = math.nan
    lx_sigma: float = math.nan
    ly_sigma: float = math.nan


@dataclass
class Outcome:
    """How a protocol segment ended."""

    exit_status: str
    reason: str
    converged: bool = False
    steps: int = 0
    seconds: float = 0.0
    last: StepReading | None = None
    run_file: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class Session:
    """The rig as a protocol sees it (see the module docstring).

    Parameters
    ----------
    stage, force_sensor, camera : roles
        The camera may be None (lx, ly are then NaN).
    settings : Settings
    run_folder : path, optional
        Where run files go; no run file if None (tests of the state machine only).
    metadata : mapping, optional
        Root attributes of every run file (profile snapshot, devices, calibration, thread, operator).
    measure : callable, optional
        ``frame -> (lx, ly, lx_sigma, ly_sigma)`` in m, or ``frame ->`` :class:`knitrig.rig.control.looks.Look`;
        if None, lx/ly are NaN and the reason is logged.
    measure_missing_reason : str
        Why ``measure`` is None (logged in the run file).
    frames : FrameSpec, optional
        How frames are kept in the run file (derived from the first frame if None and a camera exists).
    max_steps : int
        For the run file's free-space check.
    """

    def __init__(self, stage: Stage, force_sensor: ForceSensor, camera: Camera | None, settings: Settings, *,
                 run_folder: str | Path | None = None, metadata: Mapping[str, Any] | None = None,
                 measure: Measure | None = None, measure_missing_reason: str = "no periodicity measurement given",
                 frames: FrameSpec | None = None, max_steps: int = 200) -> None:
        self.stage = stage
        self.sensor = force_sensor
        self.camera = camera
        self.settings = settings
        self.run_folder = run_folder
        self.metadata = dict(metadata or {})
        self.measure = measure
        self.measure_missing_reason = measure_missing_reason
        self.frames = frames
        self.max_steps = max_steps
        self.machine = StateMachine()
        self.machine.subscribe(self._record_transition)
        self.commands: queue.Queue[tuple[str, str]] = queue.Queue()
        self.run: RunFile | None = None
        self.runs: list[str] = []
        self.position_trusted = True
        self.step = 0
        self.setpoint: tuple[float, float] = (math.nan, math.nan)
        self._last_seq: int | None = None
        self._resend = False
        self._logged: set[str] = set()
        self._t_start = time.monotonic()
        self._lane_stopped = False  # the stop lane already stopped the stage for the queued E-stop
        self._earlier: tuple[str, int] = ("", 0)  # (run id, segment) of a segment made by another session
        self.last_reading: ForceReading | None = None
        self._settled_at = math.nan  # end of the last settle: the camera's frame must be newer
        self.last_look: Look | None = None
        self.disagreements: list[int] = []  # steps whose lx, ly disagreed with dx / N, dy / N

    # -- commands from any thread ------------------------------------------------------------------
    def abort(self, reason: str = "operator abort") -> None:
        """Stop the protocol: motors stopped in a controlled way, state ``aborted``."""
        self.commands.put(("abort", reason))

    def estop(self, reason: str = "operator E-stop") -> None:
        """Stop at once (see :meth:`emergency_stop`); an unconfirmed stop is logged, not raised."""
        try:
            self.emergency_stop(reason)
        except KnitrigError as exc:
            log.error("E-stop not confirmed: %s", exc)

    def emergency_stop(self, reason: str = "operator E-stop") -> Any:
        """The stop lane: stop the stage at once from the calling thread, then end the protocol in ``fault``.

        Callable from any thread while the control thread blocks in a device call (a move, a homing cycle):
        the stage's own stop bytes go out at once (GRBL: feed hold and soft reset; Zaber: ``estop``).  The
        position is untrusted until :meth:`home` or :meth:`unlock`.  Returns the stage's status once it
        reported that it stopped.

        Raises
        ------
        KnitrigError
            The stage could not confirm the stop (the E-stop is still queued for the protocol).
        """
        self.request_estop(reason)
        return self.stage.emergency_stop()

    def request_estop(self, reason: str = "operator E-stop") -> None:
        """The protocol's half of an E-stop whose stop lane the caller runs itself: position untrusted, and
        the protocol ends in ``fault`` at its next device call (without resetting the stage again)."""
        self.position_trusted = False
        self._lane_stopped = True
        self.commands.put(("estop", reason))

    def hold(self, reason: str = "operator hold") -> None:
        """Pause: motors stopped and energised, state ``holding`` until :meth:`go_on` (or abort)."""
        self.commands.put(("hold", reason))

    def go_on(self, reason: str = "operator go on") -> None:
        self.commands.put(("go_on", reason))

    @property
    def state(self) -> str:
        return self.machine.state

    def subscribe(self, listener: Callable[[Transition], None]) -> Callable[[], None]:
        """Be told of every state transition (in the control thread); returns the unsubscribe function."""
        return self.machine.subscribe(listener)

    # -- segment life ------------------------------------------------------------------------------
    def arm(self, protocol: str, reason: str, extra_metadata: Mapping[str, Any] | None = None) -> None:
        """Checks before anything moves, then a new run file (segment) and the state ``armed``.

        Raises
        ------
        KnitrigError
            The run folder is refused, the position is untrusted, or the state does not allow arming.
        """
        if self.state not in ("idle", *TERMINAL):
            raise StateError(f"cannot arm while {self.state}; abort or wait for the run to end")
        if not self.position_trusted:
            raise UntrustedPositionError("stage position is untrusted since the E-stop; re-reference it "
                                         "(home the stage) before a new run")
        self._drain_commands()
        if self.run_folder is not None:
            frames = self.frames
            if frames is None and self.camera is not None:
                first = self.camera.grab()
                h, w = np.asarray(first.image).shape[:2]
                frames = self.frames = FrameSpec(h, w, binning=self._stored_binning(first.image),
                                                 pixel_mm=self.settings.pixel_mm)
            previous = self.runs[-1] if self.runs else self._earlier[0]
            meta = {**self.metadata, **dict(extra_metadata or {}), "protocol": protocol,
                    "segment": self._earlier[1] + len(self.runs) + 1, "previous_run": previous}
            self.run = RunFile.create(self.run_folder, metadata=meta, frames=frames, max_steps=self.max_steps)
            self.runs.append(self.run.path.stem)
        if self.state != "idle":
            self.machine.to("idle", "new segment")
        self._t_start = time.monotonic()
        self.last_look = None  # tracking starts afresh with each segment
        self.disagreements = []
        self.machine.to("armed", reason)

    def _stored_binning(self, image: Any) -> int:
        """2 x 2 binning of the stored frames for a large frame, unless the fabric's shorter period in the first
        frame would fall below STORED_PERIOD_MIN_PX once binned: a stored frame must still show its lattice
        (the default mock's 1.9 mm courses are 9.5 px at 0.2 mm/px, 4.75 px binned, and a re-measure of the
        stored frame answered four courses)."""
        h, w = np.asarray(image).shape[:2]
        if max(h, w) <= 400:
            return 1
        if self.measure is None or not self.settings.pixel_mm:
            return 2
        try:
            look = self.measure(image)
        except Exception:  # noqa: BLE001 - a frame the measurement refuses keeps the default
            return 2
        if not look.lattice_found:
            return 2
        shorter_px = min(look.lx, look.ly) * 1e3 / self.settings.pixel_mm
        return 2 if shorter_px / 2 >= STORED_PERIOD_MIN_PX else 1

    def continue_from(self, run_id: str, segment: int) -> None:
        """Link the next segment to run ``run_id`` (segment number ``segment``), made by an earlier session
        (``knitrig relax --resume RUN``, a dashboard restarted after a fault)."""
        self._earlier = (str(run_id), int(segment))

    def start(self, reason: str = "protocol started") -> None:
        self.machine.to("running", reason)

    def finish(self, outcome: Outcome) -> Outcome:
        """Close the segment's run file with the outcome; fills ``outcome.run_file`` and ``seconds``."""
        outcome.seconds = time.monotonic() - self._t_start
        if self.run is not None:
            outcome.run_file = str(self.run.path)
            try:
                self.run.close(outcome.exit_status, outcome.reason, outcome.converged, outcome.steps)
            except Exception as exc:  # a full disk at the very end: the rows are in already, say what is not
                outcome.reason += f" (the run file's status could not be written: {type(exc).__name__}: {exc})"
        return outcome

    def fail(self, exc: BaseException) -> Outcome:
        """End the segment on an exception: motors stopped, state ``fault`` or ``aborted``, file closed."""
        if self.run is not None and not self.run.closed and not isinstance(exc, AbortRequested):
            self._record_tripping(exc)
        if isinstance(exc, AbortRequested):
            self._stop_motors()
            new, status = "aborted", "aborted"
        elif isinstance(exc, EStopRequested):
            if not self._lane_stopped:
                self._emergency_stop()
            self.position_trusted = False
            new, status = "fault", "fault"
        else:
            self._stop_motors()
            new, status = "fault", "fault"
        reason = str(exc) if isinstance(exc, KnitrigError) else f"{type(exc).__name__}: {exc}"
        if self.run is not None and not self.run.closed:
            try:
                self.run.log(reason, level="error" if new == "fault" else "info")
            except Exception:  # the run file may be what failed (a full disk); the state change must happen
                pass
        if self.state not in TERMINAL:
            self.machine.to(new, reason)
        self._lane_stopped = False
        return Outcome(status, reason, steps=self.step)

    def _record_tripping(self, exc: BaseException) -> None:
        """The last reading before the fault, logged in the run file (its row is in the samples already)."""
        r = self.last_reading
        if r is None:
            return
        try:
            self.run.log(f"tripping reading ({type(exc).__name__}): Fx = {r.Fx:.6g} N, Fy = {r.Fy:.6g} N, "
                         f"seq {r.seq}, t = {r.t:.3f} s", level="error")
        except Exception:  # noqa: BLE001, S110 (the file may be what failed; the fault is logged anyway)
            pass

    def end(self, converged: bool, reason: str) -> Outcome:
        self.machine.to("done", reason)
        return Outcome("converged" if converged else "not_converged", reason, converged=converged, steps=self.step)

    def home(self) -> None:
        """Re-reference the stage (homing cycle) under the interlocks; the position is trusted again.

        The forces are watched in a thread of their own meanwhile (:class:`knitrig.rig.control.guard.MotionGuard`):
        over the ceiling or stale, the cycle is E-stopped and :class:`InterlockTripped` raised.
        """
        from knitrig.rig.control.guard import MotionGuard, check_motion_start

        if self.state in ("running", "holding", "armed"):
            raise StateError(f"cannot home while {self.state}; abort first")
        s = self.settings
        check_motion_start(self.sensor.read(), time.monotonic(), s.ceiling, s.stale_after, None)
        with MotionGuard(self.stage, self.sensor, s.ceiling, s.stale_moving or s.stale_after) as guard:
            try:
                self.stage.home()
            except Exception:
                if guard.tripped is None:
                    raise
        guard.raise_if_tripped("homing")
        self.position_trusted = True

    def unlock(self, position_known: bool) -> None:
        """Trust the position again without homing (GRBL ``$X``), on the operator's word that it is known.

        Raises
        ------
        UntrustedPositionError
            ``position_known`` is not True (the confirmation is required).
        """
        if not position_known:
            raise UntrustedPositionError("unlock needs the operator's confirmation that the stage position is "
                                         "known (measured or unchanged since the stop): pass --position-known "
                                         "(dashboard: confirm_position_known = true), or home the stage")
        if self.state in ("running", "holding", "armed"):
            raise StateError(f"cannot unlock while {self.state}; abort first")
        unlock = getattr(self.stage, "unlock", None)
        if callable(unlock):
            unlock()
        self.position_trusted = True

    def close(self) -> None:
        if self.run is not None and not self.run.closed:
            self.run.close("fault", "session closed while the run was open")

    # -- internals ---------------------------------------------------------------------------------
    def _record_transition(self, tr: Transition) -> None:
        log.info("state %s -> %s: %s", tr.old, tr.new, tr.reason)
        if self.run is not None and not self.run.closed:
            self.run.append_transition(tr.t, tr.old, tr.new, tr.reason)

    def _drain_commands(self) -> None:
        while True:
            try:
                self.commands.get_nowait()
            except queue.Empty:
                return

    def _stop_motors(self) -> None:
        try:
            self.stage.stop()
        except Exception as exc:  # the port may be the thing that failed; E-stop is the next resort
            self.note(f"stage stop failed ({type(exc).__name__}: {exc}); trying the E-stop", "error")
            self._emergency_stop()

    def _emergency_stop(self) -> None:
        self.position_trusted = False
        try:
            self.stage.emergency_stop()
        except Exception as exc:
            self.note(f"stage E-stop failed ({type(exc).__name__}: {exc}); cut the motor power", "error")

    def note(self, message: str, level: str = "info", once: bool = False) -> None:
        """Log a line to the logger and the run file (``once``: only the first time this text comes)."""
        if once:
            if message in self._logged:
                return
            self._logged.add(message)
        getattr(log, "error" if level == "error" else "info")(message)
        if self.run is not None and not self.run.closed:
            self.run.log(message, level=level)

    def check_commands(self) -> None:
        """Act on queued operator commands (raises to end the protocol; blocks while holding)."""
        while True:
            try:
                cmd, reason = self.commands.get_nowait()
            except queue.Empty:
                return
            if cmd == "abort":
                raise AbortRequested(reason)
            if cmd == "estop":
                raise EStopRequested(f"E-stop: {reason}; stage position untrusted until re-referenced (home)")
            if cmd == "hold" and self.state == "running":
                self._stop_motors()
                self.machine.to("holding", reason)
                self._hold_loop()
                self._resend = True

    def _hold_loop(self) -> None:
        while True:
            try:
                cmd, reason = self.commands.get(timeout=self.settings.poll * 5)
            except queue.Empty:
                self.read(phase="hold")  # the watchdog and the ceiling stay on while holding
                continue
            if cmd == "abort":
                raise AbortRequested(reason)
            if cmd == "estop":
                raise EStopRequested(f"E-stop: {reason}; stage position untrusted until re-referenced (home)")
            if cmd == "go_on":
                self.machine.to("running", reason)
                return

    # -- the rig, one call at a time ---------------------------------------------------------------
    def read(self, phase: str, fresh: bool = False, status: StageStatus | None = None,
             stale_after: float | None = None) -> ForceReading:
        """One force reading, checked (ceiling, watchdog) and written to the run file.

        ``fresh``: wait (polling) for a reading with a new sequence number.  ``stale_after``: the stale
        window, s (default ``settings.stale_after``; shorter while the stage moves).
        """
        s = self.settings
        stale = s.stale_after if stale_after is None else stale_after
        deadline = time.monotonic() + stale
        while True:
            r = self.sensor.read()
            if not fresh or self._last_seq is None or r.seq != self._last_seq:
                break
            check_reading(r, time.monotonic(), s.ceiling, stale)
            if time.monotonic() > deadline:
                from knitrig.rig.control.safety import StaleSensorError

                raise StaleSensorError(f"force sensor: no new reading for {stale} s (watchdog limit "
                                       f"force_sensor.stale_after_s); check the amplifier and its cable")
            time.sleep(s.poll / 2)
        self._last_seq = r.seq
        self.last_reading = r
        self._record(phase, r, status)  # first: the reading that trips a limit is data too
        check_reading(r, time.monotonic(), s.ceiling, stale)
        return r

    def _record(self, phase: str, r: ForceReading, status: StageStatus | None = None, **extra: float) -> None:
        if self.run is None or self.run.closed:
            return
        n = self.settings.stitches
        row = dict(t=r.t, step=self.step, state=STATE_CODES[self.state], phase=PHASE_CODES[phase],
                   dx_set=self.setpoint[0], dy_set=self.setpoint[1], Fx=r.Fx, Fy=r.Fy, fx=r.Fx / n, fy=r.Fy / n,
                   f=math.hypot(r.Fx, r.Fy) / n, seq=r.seq)
        if status is not None:
            row.update(dx=status.dx, dy=status.dy)
        row.update(extra)
        self.run.append_sample(**row)

    def move(self, dx: float, dy: float, what: str) -> StageStatus:
        """Check the target against the soft limits, send it, and wait for motion done, watching the forces.

        A hold during the move stops it; on go-on the same target is sent again from where the stage is.
        """
        if not getattr(self.stage, "position_trusted", True):
            self.position_trusted = False  # the driver reset the controller while it may have been moving
        if not self.position_trusted:
            raise UntrustedPositionError("stage position is untrusted since an E-stop or a reset in motion; home "
                                         "the stage (or `knitrig unlock --position-known`) first")
        # to the micrometre: steps summed in floating point must not fall a hair outside a limit they reach
        dx, dy = round(dx, 6), round(dy, 6)
        check_target(dx, dy, self.stage.limits, what)
        self.setpoint = (dx, dy)
        self.check_commands()
        self._resend = False
        self.stage.move_to(dx, dy)
        return self._wait_motion(dx, dy, what)

    def _wait_motion(self, dx: float, dy: float, what: str) -> StageStatus:
        # while the stage moves the sensor is held to the shorter window: a silent sensor is noticed within
        # relaxation.blind_fraction of a step (the driver waits at most that long for a new sample too)
        stale = self.settings.stale_moving or self.settings.stale_after
        driver_window = getattr(self.sensor, "stale_after_s", None)
        if isinstance(driver_window, float) and stale < driver_window:
            self.sensor.stale_after_s = stale
        try:
            return self._wait_motion_watched(dx, dy, what, stale)
        finally:
            if isinstance(driver_window, float):
                self.sensor.stale_after_s = driver_window

    def _wait_motion_watched(self, dx: float, dy: float, what: str, stale: float) -> StageStatus:
        s = self.settings
        status = self.stage.status()
        distance = max(abs(dx - status.dx), abs(dy - status.dy))
        timeout = 5.0 + 3.0 * distance / s.max_speed
        deadline = time.monotonic() + timeout
        next_status = 0.0
        while True:
            self.check_commands()
            if self._resend:  # a hold stopped the move: the same target again, from where the stage is
                self._resend = False
                self.stage.move_to(dx, dy)
                deadline = time.monotonic() + timeout
            # the forces are read (and so watched) every poll, the stage asked at its own, slower rate
            if time.monotonic() >= next_status:
                status = self.stage.status()
                next_status = time.monotonic() + s.status_poll
            self.read(phase="move", status=status, stale_after=stale)
            if status.state == "alarm":
                raise SafetyError(f"stage reports alarm during the move to {what}; check the limit switches "
                                  f"and clear the alarm (the position may need re-referencing)")
            if (status.state == "idle" and abs(status.dx - dx) <= s.position_tolerance
                    and abs(status.dy - dy) <= s.position_tolerance):
                return status
            if time.monotonic() > deadline:
                raise SafetyError(f"stage did not reach {what} ({dx * 1e3:.3f}, {dy * 1e3:.3f}) mm within "
                                  f"{timeout:.1f} s (state {status.state!r}, at ({status.dx * 1e3:.3f}, "
                                  f"{status.dy * 1e3:.3f}) mm); check the stage")
            time.sleep(s.poll)

    def wait(self, seconds: float, phase: str = "settle") -> None:
        """Wait, reading (and so watching) the forces and acting on commands."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.check_commands()
            self.read(phase=phase)
            time.sleep(min(self.settings.poll, max(end - time.monotonic(), 0.0)))

    def settle(self) -> bool:
        """Mechanical settle, then force settle: |dF/dt| of both totals under the threshold, or the dwell cap.

        Returns True if the forces settled, False if the dwell cap ended the wait (logged).
        """
        s = self.settings
        self.wait(s.mechanical_settle)
        t0 = time.monotonic()
        ts: list[float] = []
        fs: list[tuple[float, float]] = []
        while True:
            self.check_commands()
            r = self.read(phase="settle", fresh=True)
            ts.append(r.t)
            fs.append((r.Fx, r.Fy))
            while len(ts) > 3 and ts[-1] - ts[1] >= s.settle_window:
                ts.pop(0)
                fs.pop(0)
            if len(ts) >= 4 and ts[-1] - ts[0] >= s.settle_window:
                t = np.asarray(ts) - ts[0]
                rate = np.polyfit(t, np.asarray(fs), 1)[0]
                if np.all(np.abs(rate) < s.force_rate):
                    self._settled_at = time.monotonic()
                    return True
            if time.monotonic() - t0 > s.dwell_cap:
                self.note(f"step {self.step}: forces not settled within the dwell cap {s.dwell_cap} s "
                          f"(|dF/dt| threshold {s.force_rate} N/s); averaging anyway")
                self._settled_at = time.monotonic()
                return False

    def average(self, status: StageStatus) -> StepReading:
        """Average ``average_readings`` fresh readings, look with the camera, record the step's row."""
        s = self.settings
        rs = [self.read(phase="average", fresh=True) for _ in range(s.average_readings)]
        Fx = float(np.mean([r.Fx for r in rs]))
        Fy = float(np.mean([r.Fy for r in rs]))
        n = s.stitches
        out = StepReading(self.step, rs[-1].t, self.setpoint[0], self.setpoint[1], status.dx, status.dy,
                          Fx, Fy, Fx / n, Fy / n, math.hypot(Fx, Fy) / n)
        out.lx, out.ly, out.lx_sigma, out.ly_sigma = self.look(status, t_record=out.t)
        if self.run is not None and not self.run.closed:
            self.run.append_sample(t=out.t, step=self.step, state=STATE_CODES[self.state], phase=PHASE_CODES["step"],
                                   dx_set=out.dx_set, dy_set=out.dy_set, dx=out.dx, dy=out.dy, Fx=Fx, Fy=Fy,
                                   fx=out.fx, fy=out.fy, f=out.f, lx=out.lx, ly=out.ly, lx_sigma=out.lx_sigma,
                                   ly_sigma=out.ly_sigma, seq=rs[-1].seq)
        return out

    def look(self, status: StageStatus | None = None, t_record: float | None = None
             ) -> tuple[float, float, float, float]:
        """Grab a frame taken after the last settle (kept in the run file as decimated), measure (lx, ly) with
        their sigma, m; reject a multiple of the previous look's lattice; flag a disagreement with dx / N, dy / N
        (``status``: the stage reading of the step).  The look is a row of the run file's ``looks``."""
        nan4 = (math.nan,) * 4
        if self.camera is None:
            self.note("no camera in this rig: lx, ly recorded as NaN", once=True)
            return nan4
        from knitrig.rig.control.looks import reject_multiple

        t_after = self._settled_at if math.isfinite(self._settled_at) else time.monotonic()
        grab_after = getattr(self.camera, "grab_after", None)
        try:
            frame = grab_after(t_after) if callable(grab_after) else self.camera.grab()
        except KnitrigError as exc:
            from knitrig.rig.drivers.opencv_camera import CameraStaleFrameError

            if not isinstance(exc, CameraStaleFrameError):
                raise
            self.note(f"step {self.step}: {exc}; lx, ly recorded as NaN", "warning")
            self._record_look(Look(reason=str(exc)[:160]), status, t_record, t_after)
            return nan4
        if self.run is not None and not self.run.closed and self.run.wants_frame(self.step):
            self.run.append_frame(frame.image, frame.t, self.step, frame.index)
        own = getattr(frame, "t_frame", None)
        look = Look(t_frame=math.nan if own is None else float(own), source_index=int(frame.index),
                    drained=int(getattr(frame, "drained", 0)))
        if self.measure is None:
            self.note(f"lx, ly recorded as NaN: {self.measure_missing_reason}", once=True)
            look.reason = self.measure_missing_reason[:160]
            self._record_look(look, status, t_record, t_after)
            return nan4
        try:
            got = self.measure(frame.image)
        except Exception as exc:  # an unreadable frame is a missing measurement, not a stopped rig
            self.note(f"step {self.step}: periodicity not measured ({type(exc).__name__}: {exc})", "warning")
            look.reason = f"{type(exc).__name__}: {exc}"[:160]
            self._record_look(look, status, t_record, t_after)
            return nan4
        if isinstance(got, Look):
            got.t_frame, got.source_index, got.drained = look.t_frame, look.source_index, look.drained
            look = got
        else:
            look.lx, look.ly, look.lx_sigma, look.ly_sigma = (float(v) for v in got)
            look.lattice_found = math.isfinite(look.lx) and math.isfinite(look.ly)
        reject_multiple(look, self.last_look)
        if look.reason and not look.lattice_found:
            self.note(f"step {self.step}: {look.reason}", "warning")
        if look.lattice_found:
            self.last_look = look
        self._record_look(look, status, t_record, t_after)
        return look.periods if look.lattice_found else nan4

    def _record_look(self, look: Look, status: StageStatus | None, t_record: float | None,
                     t_after: float) -> None:
        from knitrig.rig.control.looks import disagreement

        n, tol = self.settings.stitches, self.settings.lattice_tolerance
        t = time.monotonic() if t_record is None else t_record
        ex = ey = math.nan
        if status is not None:
            ex, ey = status.dx / n, status.dy / n
            rx, ry = disagreement(look, status.dx, status.dy, n)
            look.disagree = any(math.isfinite(r) and abs(r) > tol for r in (rx, ry))
            if look.disagree:
                self.disagreements.append(self.step)
                self.note(f"step {self.step}: the camera's lx = {look.lx * 1e3:.3f} mm, ly = {look.ly * 1e3:.3f} mm "
                          f"disagree with dx/N = {ex * 1e3:.3f} mm, dy/N = {ey * 1e3:.3f} mm by more than "
                          f"{tol:.0%} (camera.lattice_tolerance)", "warning")
        if math.isfinite(look.t_frame) and look.t_frame < t_after:
            self.note(f"step {self.step}: the camera's frame was taken {t_after - look.t_frame:.3f} s before the "
                      f"settle ended (a source that cannot be drained); lx, ly may be stale", "warning")
        if self.run is None or self.run.closed:
            return
        t_frame = look.t_frame
        self.run.append_look(t=t, step=self.step, source_index=look.source_index, t_frame=t_frame,
                             age=time.monotonic() - t_frame, after_settle=t_frame - t_after, drained=look.drained,
                             lattice_found=int(look.lattice_found), quality=look.quality, lx=look.lx, ly=look.ly,
                             lx_sigma=look.lx_sigma, ly_sigma=look.ly_sigma, lx_expected=ex, ly_expected=ey,
                             disagree=int(look.disagree), reason=look.reason)

    def confirm(self, k: int) -> bool:
        """True if ``k`` readings all have f < f_min, each ``confirm_interval`` s after the one before, and
        none differs from the first by more than a tenth of f_min per row.

        Spread over time, so that "holds for k readings" means the rest holds (a fabric still creeping, or a
        simulated cell still catching up, shows up in between), not k samples of the same instant.  Every
        reading taken meanwhile is written to the run file and watched (ceiling, staleness).
        """
        n, f_min = self.settings.stitches, self.settings.f_min
        first: ForceReading | None = None
        for i in range(k):
            if i:
                self.wait(self.settings.confirm_interval, phase="confirm")
            r = self.read(phase="confirm", fresh=True)
            if math.hypot(r.Fx, r.Fy) / n >= f_min:
                return False
            first = first or r
            # still moving by more than a tenth of f_min per row: not at rest yet, whatever its value
            if max(abs(r.Fx - first.Fx), abs(r.Fy - first.Fy)) / n > 0.1 * f_min:
                self.note(f"step {self.step}: force still changing during the confirmation; not at rest yet")
                return False
        return True

    def position(self) -> StageStatus:
        return self.stage.status()


__all__ = ["Session", "Settings", "StepReading", "Outcome", "AbortRequested", "EStopRequested",
           "ForceCeilingError", "SafetyError"]
