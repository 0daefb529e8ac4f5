"""The command queue between the web layer and the one thread that owns the hardware.

:class:`RigOwner` runs a thread that alone calls the rig's roles (stage, force sensor, camera).  Between
protocols it polls the stage and the force sensor (``poll_hz``) and grabs a camera frame now and then; it
executes queued commands (``relax``, ``jog``, ``tare``, ``estop``) one by one, E-stop first.  While a
relaxation runs, the controller owns the loop; the roles it is given are observed (:class:`ObservedStage`,
:class:`ObservedForceSensor`, :class:`ObservedCamera`) so that every reading reaches the live feed the moment
it is taken, and ``abort``/``estop`` go straight to the controller, which accepts them from another thread.

The E-stop never waits in the queue: :meth:`RigOwner.estop` calls the stage's stop lane from the request's
thread, whatever the owner thread is doing (homing, a move, a jog, a tare), and answers once the stage has
confirmed the stop.  Jogs and homing are watched by the same interlocks as a protocol (force ceiling, sensor
watchdog), and neither a jog nor a relaxation is accepted while the position is untrusted.

Every snapshot and sample is in display units with the unit in the key (``dx_mm``, ``f_mN``).
"""

from __future__ import annotations

import concurrent.futures
import itertools
import math
import queue
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from knitrig.rig.errors import KnitrigError
from knitrig.rig.roles import ForceReading, Frame, StageStatus

Publish = Callable[[dict[str, Any]], None]

SETUP_STATES = frozenset({"idle", "done", "aborted", "fault"})


class CommandRejected(KnitrigError):
    """A command that cannot be carried out now (the rig is busy, not in set-up mode, or not connected)."""


class StopUnconfirmed(KnitrigError):
    """The E-stop was sent but the stage did not confirm that it stopped (HTTP 503: cut the motor power)."""


class RequestInvalid(KnitrigError):
    """A command whose values are well formed but not allowed (a target past a soft limit)."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(message)
        self.field = field_name


class Relaxation(Protocol):
    """What the owner needs of a running protocol (the adapter over :mod:`knitrig.rig.control`)."""

    run_id: str | None

    def run(self) -> Any:
        """Run to the end in the calling thread; return the outcome."""

    def abort(self, reason: str) -> None:
        """Stop at the next safe point (callable from any thread)."""

    def estop(self, reason: str) -> None:
        """Stop at once (callable from any thread)."""

    def hold(self, reason: str) -> None:
        """Pause with the motors stopped and energised (callable from any thread)."""

    def go_on(self, reason: str) -> None:
        """Go on after a hold (callable from any thread)."""

    @property
    def state(self) -> str: ...

    @property
    def step(self) -> int: ...


# build(rig_roles, params, on_transition) -> Relaxation
RelaxationFactory = Callable[[Any, dict[str, Any], Callable[[str, str, str], None]], Relaxation]


@dataclass(order=True)
class _Command:
    priority: int
    seq: int
    kind: str = field(compare=False)
    params: dict[str, Any] = field(compare=False, default_factory=dict)
    future: concurrent.futures.Future = field(compare=False, default_factory=concurrent.futures.Future)


def _mm(value_m: float | None) -> float | None:
    return None if value_m is None or not math.isfinite(value_m) else value_m * 1e3


class Readings:
    """The latest of everything the owner saw (thread-safe), and the publisher of samples."""

    def __init__(self, stitches: int, f_min_N: float, publish: Publish, sample_hz: float = 25.0) -> None:
        self.stitches = stitches
        self.f_min_N = f_min_N
        self._publish = publish
        self.sample_period = 1.0 / sample_hz
        self._last_sent = (-math.inf, None)
        self.frame_ready = threading.Event()
        self._lock = threading.Lock()
        self.status: StageStatus | None = None
        self.setpoint: tuple[float, float] | None = None
        self.force: ForceReading | None = None
        self.force_unix: float | None = None
        self.force_acquired_unix: float | None = None
        self.frame: Frame | None = None
        self.frame_unix: float | None = None
        self.samples = 0

    def stage(self, status: StageStatus) -> None:
        with self._lock:
            self.status = status

    def target(self, dx: float, dy: float) -> None:
        with self._lock:
            self.setpoint = (dx, dy)

    def reading(self, reading: ForceReading, state: str, step: int) -> None:
        """Keep a reading; publish it if it is new (sequence number) and the feed's rate allows."""
        now = time.time()
        # the driver stamps a reading with the monotonic clock when its line arrived: that instant, in unix time
        acquired = now - max(0.0, time.monotonic() - reading.t) if math.isfinite(reading.t) else now
        with self._lock:
            self.force, self.force_unix, self.force_acquired_unix = reading, now, acquired
            self.samples += 1
            last_t, last_seq = self._last_sent
            send = reading.seq != last_seq and now - last_t >= self.sample_period
            if send:
                self._last_sent = (now, reading.seq)
        if send:
            self._publish({"type": "sample", **self.sample(state, step)})

    def camera(self, frame: Frame) -> None:
        with self._lock:
            self.frame, self.frame_unix = frame, time.time()
        self.frame_ready.set()

    def sample(self, state: str, step: int) -> dict[str, Any]:
        """The newest reading in display units (one live-feed sample)."""
        with self._lock:
            st, sp, fr, t_unix = self.status, self.setpoint, self.force, self.force_acquired_unix
        out: dict[str, Any] = {
            "t_unix": t_unix, "state": state, "step": step,
            "dx_mm": _mm(st.dx) if st else None, "dy_mm": _mm(st.dy) if st else None,
            "dx_set_mm": _mm(sp[0]) if sp else None, "dy_set_mm": _mm(sp[1]) if sp else None,
            "Fx_N": None, "Fy_N": None, "fx_mN": None, "fy_mN": None, "f_mN": None,
            "f_min_mN": self.f_min_N * 1e3, "seq": None,
        }
        if fr is not None:
            fx, fy = fr.Fx / self.stitches, fr.Fy / self.stitches
            out.update({"Fx_N": fr.Fx, "Fy_N": fr.Fy, "fx_mN": fx * 1e3, "fy_mN": fy * 1e3,
                        "f_mN": math.hypot(fx, fy) * 1e3, "seq": fr.seq})
        return out


class ObservedStage:
    """A stage role that reports every target and readback to :class:`Readings`; otherwise the stage itself."""

    def __init__(self, stage: Any, readings: Readings) -> None:
        self._stage = stage
        self._readings = readings

    def move_to(self, dx: float, dy: float) -> None:
        self._stage.move_to(dx, dy)
        self._readings.target(dx, dy)

    def wait_until_idle(self, timeout: float) -> StageStatus:
        st = self._stage.wait_until_idle(timeout)
        self._readings.stage(st)
        return st

    def status(self) -> StageStatus:
        st = self._stage.status()
        self._readings.stage(st)
        return st

    def __getattr__(self, name: str) -> Any:  # stop, emergency_stop, home, limits, close, driver extras
        return getattr(self._stage, name)


class ObservedForceSensor:
    """A force-sensor role whose every reading becomes a live-feed sample at the moment it is taken."""

    def __init__(self, sensor: Any, readings: Readings, where: Callable[[], tuple[str, int]]) -> None:
        self._sensor = sensor
        self._readings = readings
        self._where = where
        self.lock = threading.Lock()  # never two reads at once (the controller's and the feed's)
        self.last_read = 0.0

    def read(self) -> ForceReading:
        with self.lock:
            reading = self._sensor.read()
            self.last_read = time.monotonic()
        state, step = self._where()
        self._readings.reading(reading, state, step)
        return reading

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sensor, name)


class ObservedCamera:
    """A camera role whose frames are kept as the latest frame for the dashboard."""

    def __init__(self, camera: Any, readings: Readings) -> None:
        self._camera = camera
        self._readings = readings
        self.lock = threading.Lock()  # the controller's grabs and the idle grabs never overlap

    def grab(self) -> Frame:
        with self.lock:
            frame = self._camera.grab()
        self._readings.camera(frame)
        return frame

    def grab_after(self, t_after: float, timeout_s: float | None = None) -> Frame:
        """The camera's first frame taken after ``t_after`` (see the driver's ``grab_after``), observed too."""
        with self.lock:
            inner = getattr(self._camera, "grab_after", None)
            frame = inner(t_after, timeout_s) if callable(inner) else self._camera.grab()
        self._readings.camera(frame)
        return frame

    def __getattr__(self, name: str) -> Any:
        return getattr(self._camera, name)


@dataclass
class ObservedRig:
    """The rig as handed to a controller: the same devices, observed."""

    stage: ObservedStage
    force_sensor: ObservedForceSensor
    camera: ObservedCamera | None
    profile: Any
    world: Any = None


class RigOwner:
    """The one thread that owns the hardware, and the queue the web layer talks to it through.

    Parameters
    ----------
    open_rig : callable
        Called once in the owner thread; returns the rig (``stage``, ``force_sensor``, ``camera``, ``profile``).
    relaxation : RelaxationFactory
        Builds a relaxation protocol on the observed rig.
    publish : callable
        Where live messages go (the :class:`knitrig.rig.server.live.LiveHub`).
    profile : Profile
        The hardware profile (limits, N, f_min, defaults of a relaxation).
    poll_hz, frame_hz, sample_hz : float
        Rates of the idle poll, of the frames sent to the dashboard, and the cap of the live samples.
    lattice : callable, optional
        ``image -> dict`` (``origin_px``, ``a1_px``, ``a2_px``): the detected lattice drawn over the frame.
    frame_width : int
        Width of the JPEG frames sent to the dashboard, px.
    """

    def __init__(self, open_rig: Callable[[], Any], relaxation: RelaxationFactory | None, publish: Publish,
                 profile: Any, poll_hz: float = 20.0, frame_hz: float = 2.0, sample_hz: float = 25.0,
                 lattice: Callable[[Any], dict[str, Any] | None] | None = None, frame_width: int = 480) -> None:
        self._open_rig = open_rig
        self._relaxation_factory = relaxation
        self._publish = publish
        self.profile = profile
        self.poll_period = 1.0 / poll_hz
        self.frame_period = 1.0 / frame_hz
        self.lattice = lattice
        self.frame_width = frame_width
        self.jpeg: bytes | None = None
        self.frame_info: dict[str, Any] | None = None
        self.readings = Readings(profile.sample.stitches, profile.sample.f_min_mN * 1e-3, publish, sample_hz)
        self._relax_future: concurrent.futures.Future | None = None
        self._queue: queue.PriorityQueue[_Command] = queue.PriorityQueue()
        self._seq = itertools.count(1)
        # Status snapshots are ordered by this count within one server (the page drops an older one that
        # arrives late); a clock step would reorder them by t_unix.  server_id tells one server's count from
        # the next one's after a restart.
        self._status_seq = itertools.count(1)
        self.server_id = uuid.uuid4().hex[:12]
        self._lock = threading.RLock()
        self._stopping = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._camera_thread: threading.Thread | None = None
        self._feed_thread: threading.Thread | None = None
        self.rig: ObservedRig | None = None
        self.error: str | None = None
        self.controller_state = "idle"
        self.controller_step = 0
        self.controller_reason = ""
        self.run_id: str | None = None
        self.last_run_id: str | None = None
        self.estopped = False
        self.position_trusted = True
        self._jogging = False  # a dashboard jog is under way: the idle poll watches the interlocks
        self._next_stage_poll = 0.0
        self._estop_seq = 0
        self._active: Relaxation | None = None
        self._pending_relax = False
        self.events: list[dict[str, Any]] = []

    # -- life ---------------------------------------------------------------------------------------
    def start(self, timeout: float = 30.0) -> RigOwner:
        """Start the owner thread and wait until the rig is open (or failed to open)."""
        self._thread = threading.Thread(target=self._main, name="rig-owner", daemon=True)
        self._thread.start()
        self._frames = threading.Thread(target=self._frame_loop, name="rig-frames", daemon=True)
        self._frames.start()
        self._ready.wait(timeout)
        return self

    def close(self, timeout: float = 10.0) -> None:
        """Abort a running protocol, stop the thread, release the devices."""
        active = self._active
        if active is not None:
            active.abort("the server is shutting down")
        self._stopping.set()
        self.readings.frame_ready.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._frames.join(timeout)

    # -- what the web layer calls -------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        return self._active is not None or self._pending_relax

    @property
    def setup_mode(self) -> bool:
        """Jogging and taring are allowed: connected, no protocol armed or running."""
        return self.rig is not None and not self.busy and self.controller_state in SETUP_STATES

    def limits_mm(self) -> tuple[tuple[float, float], tuple[float, float]]:
        return (tuple(self.profile.stage.x.travel_mm), tuple(self.profile.stage.y.travel_mm))  # type: ignore

    def snapshot(self) -> dict[str, Any]:
        """The whole status: rig, positions, forces against f_min, controller."""
        sample = self.readings.sample(self.controller_state, self.controller_step)
        st = self.readings.status
        (xlo, xhi), (ylo, yhi) = self.limits_mm()
        f = sample["f_mN"]
        return {
            "rig": {
                "profile": self.profile.name,
                "connected": self.rig is not None,
                "error": self.error,
                "stage_state": st.state if st else None,
                "estopped": self.estopped,
                "position_trusted": self.position_trusted,
                "setup_mode": self.setup_mode,
                "stitches": self.profile.sample.stitches,
                "limits_mm": {"dx": [xlo, xhi], "dy": [ylo, yhi]},
                "start_mm": list(self.profile.relaxation.start_mm),
            },
            "position": {k: sample[k] for k in ("dx_mm", "dy_mm", "dx_set_mm", "dy_set_mm")},
            "force": {
                **{k: sample[k] for k in ("Fx_N", "Fy_N", "fx_mN", "fy_mN", "f_mN", "f_min_mN", "seq", "t_unix")},
                "below_f_min": None if f is None else bool(f < sample["f_min_mN"]),
            },
            "controller": {
                "state": self.controller_state,
                "step": self.controller_step,
                "max_steps": self.profile.relaxation.max_steps,
                "reason": self.controller_reason,
                "run_id": self.run_id,
                "last_run_id": self.last_run_id,
                "busy": self.busy,
            },
            "t_unix": time.time(),
            "server_id": self.server_id,
            "status_seq": next(self._status_seq),
        }

    def relax(self, start_mm: tuple[float, float] | None, f_min_mN: float | None,
              resume: bool = False) -> dict[str, Any]:
        """Queue a relaxation from ``start_mm`` (default: the profile's) down to ``f_min_mN``.

        ``resume``: from where the fabric is now instead, a new segment linked to the last run (no move).
        """
        start = tuple(start_mm) if start_mm is not None else tuple(self.profile.relaxation.start_mm)
        for i, (axis, (lo, hi)) in enumerate(zip(("dx", "dy"), self.limits_mm(), strict=True)):
            if not lo <= start[i] <= hi:
                raise RequestInvalid(f"start_mm.{i}", f"start {axis} = {start[i]} mm lies outside the soft travel "
                                     f"limits [{lo}, {hi}] mm; choose a start inside them")
        if self._relaxation_factory is None:
            raise CommandRejected("no relaxation controller is available in this server")
        with self._lock:
            self._check_connected()
            if self.busy:
                raise CommandRejected(f"a protocol is already {self.controller_state} (run {self.run_id}); "
                                      f"abort it first")
            self._pending_relax = True
        params = {"start_mm": start, "f_min_mN": f_min_mN or self.profile.sample.f_min_mN, "resume": resume}
        cmd = self._submit("relax", params)
        try:
            return cmd.future.result(timeout=30.0)
        except concurrent.futures.TimeoutError:
            return {"command": "relax", "accepted": True, "run_id": self.run_id}

    def abort(self) -> dict[str, Any]:
        """Stop a running protocol at its next safe point; a no-op when none runs."""
        active = self._active
        if active is None:
            self._note("command", "abort: no protocol running")
            return {"command": "abort", "accepted": True, "aborting": False, "state": self.controller_state}
        active.abort("operator abort from the dashboard")
        self._note("command", "abort requested")
        return {"command": "abort", "accepted": True, "aborting": True, "run_id": self.run_id}

    def hold(self) -> dict[str, Any]:
        """Pause the running protocol (motors stopped and energised) until :meth:`resume`."""
        active = self._active
        if active is None or self.controller_state != "running":
            raise CommandRejected(f"nothing to hold: the controller is {self.controller_state}")
        active.hold("operator hold from the dashboard")
        self._note("command", "hold requested")
        return {"command": "hold", "accepted": True, "run_id": self.run_id}

    def resume(self) -> dict[str, Any]:
        """Go on with a held protocol."""
        active = self._active
        if active is None or self.controller_state != "holding":
            raise CommandRejected(f"nothing to resume: the controller is {self.controller_state}, not holding")
        active.go_on("operator resume from the dashboard")
        self._note("command", "resume requested")
        return {"command": "resume", "accepted": True, "run_id": self.run_id}

    def estop(self, reason: str = "E-stop from the dashboard") -> dict[str, Any]:
        """Emergency stop, in every state, idempotent: the stage's stop lane at once, from this thread.

        The stop bytes go out whatever the owner thread is doing; a running protocol is told too (it ends
        in ``fault``).  Returns once the stage reported that it stopped, with its readback.

        Raises
        ------
        StopUnconfirmed
            The stage did not confirm the stop (HTTP 503).
        """
        with self._lock:
            self.estopped = True
            self.position_trusted = False
            self._jogging = False
            self._estop_seq = next(self._seq)
            active = self._active
        self._note("command", "E-stop")
        marker = getattr(self._relaxation_factory, "note_estop", None)
        if callable(marker):  # the controller must not trust the position either until it is re-referenced
            marker()
        if active is not None:
            queue_estop = getattr(active, "queue_estop", None)
            (queue_estop or active.estop)(reason)
        if self.rig is None:
            return {"command": "estop", "accepted": True, "estopped": True, "confirmed": False,
                    "state": self.controller_state, "detail": "the rig is not connected: nothing to stop"}
        try:
            st = self.rig.stage.emergency_stop()
        except Exception as exc:  # noqa: BLE001 (any failure of the stop lane is the same answer: not confirmed)
            self._note("fault", f"E-stop not confirmed: {exc}")
            raise StopUnconfirmed(f"E-stop sent but not confirmed: {exc}") from None
        out: dict[str, Any] = {"command": "estop", "accepted": True, "estopped": True, "confirmed": True,
                               "state": self.controller_state}
        if st is not None:
            self.readings.stage(st)
            out["stage"] = {"state": st.state, "dx_mm": st.dx * 1e3, "dy_mm": st.dy * 1e3}
        return out

    def unlock(self, confirm_position_known: bool) -> dict[str, Any]:
        """Trust the position again without homing (GRBL ``$X``), on the operator's explicit confirmation."""
        if not confirm_position_known:
            raise RequestInvalid("confirm_position_known", "unlock trusts the stage position without homing: send "
                                 "confirm_position_known = true only if the position is known (else home)")
        with self._lock:
            self._check_setup()
        cmd = self._submit("unlock", {})
        return cmd.future.result(timeout=30.0)

    def jog(self, ddx_mm: float, ddy_mm: float) -> dict[str, Any]:
        """Move by (ddx, ddy) mm from the present readback; set-up mode only, inside the soft limits."""
        with self._lock:
            self._check_setup()
        cmd = self._submit("jog", {"ddx_mm": ddx_mm, "ddy_mm": ddy_mm})
        return cmd.future.result(timeout=30.0)

    def home(self) -> dict[str, Any]:
        """Run the homing cycle (re-references the position after an E-stop); set-up mode only."""
        with self._lock:
            self._check_setup()
        cmd = self._submit("home", {})
        return cmd.future.result(timeout=120.0)

    def tare(self, samples: int) -> dict[str, Any]:
        """Zero both force channels on the present load; set-up mode only."""
        with self._lock:
            self._check_setup()
        cmd = self._submit("tare", {"samples": samples})
        return cmd.future.result(timeout=30.0)

    # -- internals ----------------------------------------------------------------------------------
    def _check_connected(self) -> None:
        if self.rig is None:
            raise CommandRejected(f"the rig is not connected ({self.error or 'still opening'}); "
                                  f"check the profile and restart `knitrig serve`")

    def _check_setup(self) -> None:
        self._check_connected()
        if not self.setup_mode:
            raise CommandRejected(f"not in set-up mode: a protocol is {self.controller_state} "
                                  f"(run {self.run_id}); abort it first")

    def _submit(self, kind: str, params: dict[str, Any], priority: int = 1) -> _Command:
        cmd = _Command(priority, next(self._seq), kind, params)
        self._queue.put(cmd)
        return cmd

    def _note(self, kind: str, message: str, **extra: Any) -> None:
        event = {"type": "event", "kind": kind, "message": message, "t_unix": time.time(), **extra}
        with self._lock:
            self.events.append(event)
            del self.events[:-200]
        self._publish(event)

    def _where(self) -> tuple[str, int]:
        active = self._active
        if active is not None:
            try:
                self.controller_step = int(active.step)
            except Exception:  # noqa: BLE001 (the step is cosmetic; a failing adapter must not stop control)
                pass
        return self.controller_state, self.controller_step

    def _on_transition(self, old: str, new: str, reason: str) -> None:
        self.controller_state = new
        self.controller_reason = reason
        active = self._active
        if active is not None:
            try:
                self.controller_step = int(active.step)
            except Exception:  # noqa: BLE001 (the step is cosmetic; a failing adapter must not stop control)
                pass
        if new == "armed" and active is not None:
            self.run_id = getattr(active, "run_id", None)
        self._note("transition", f"{old} -> {new}: {reason}", **{"from": old, "to": new, "reason": reason,
                                                                  "run_id": self.run_id})
        future = self._relax_future
        if new == "armed" and future is not None and not future.done():
            future.set_result({"command": "relax", "accepted": True, "run_id": self.run_id})

    def _main(self) -> None:
        try:
            rig = self._open_rig()
            readings = self.readings
            self.rig = ObservedRig(
                stage=ObservedStage(rig.stage, readings),
                force_sensor=ObservedForceSensor(rig.force_sensor, readings, self._where),
                camera=ObservedCamera(rig.camera, readings) if getattr(rig, "camera", None) is not None else None,
                profile=getattr(rig, "profile", self.profile),
                world=getattr(rig, "world", None),
            )
            self._raw_rig = rig
            listeners = getattr(rig.stage, "status_listeners", None)
            if isinstance(listeners, list):  # every report the driver reads (a homing cycle's too) is shown
                listeners.append(readings.stage)
        except Exception as exc:  # noqa: BLE001 (shown to the operator; the server keeps serving)
            self.error = f"{type(exc).__name__}: {exc}"
            self._note("fault", f"the rig did not open: {self.error}")
            self._ready.set()
            self._serve_without_rig()
            return
        self._ready.set()
        if self.rig.camera is not None:
            # grabbing a frame can take a good part of a second: between protocols it has its own thread, so
            # that the force and position poll keeps its rate (the camera is a device of its own)
            self._camera_thread = threading.Thread(target=self._camera_loop, name="rig-camera", daemon=True)
            self._camera_thread.start()
        self._feed_thread = threading.Thread(target=self._feed_loop, name="rig-feed", daemon=True)
        self._feed_thread.start()
        try:
            while not self._stopping.is_set():
                try:
                    cmd = self._queue.get(timeout=self.poll_period)
                except queue.Empty:
                    cmd = None
                if cmd is not None:
                    self._execute(cmd)
                    continue
                self._poll()
        finally:
            for thread in (self._camera_thread, self._feed_thread):
                if thread is not None:
                    thread.join(5.0)
            self._release()

    def _feed_loop(self) -> None:
        """Keep the live feed at its rate while a protocol is busy elsewhere (a camera grab, a measurement).

        The controller reads the forces only in some phases of a step; in the others (a grab and the
        periodicity fit take most of a second) this thread reads the sensor, under the same lock, so that
        two reads never overlap.  The sensor streams: a reading taken here only makes the controller's next
        fresh read wait for the next sample.  These readings go to the live feed, not to the run file.
        """
        assert self.rig is not None
        sensor = self.rig.force_sensor
        period = self.readings.sample_period
        while not self._stopping.wait(period / 2):
            if self._active is None or time.monotonic() - sensor.last_read < 2 * period:
                continue
            try:
                sensor.read()
            except Exception:  # noqa: BLE001, S112 (the controller sees and handles the same device error)
                continue

    def _camera_loop(self) -> None:
        assert self.rig is not None and self.rig.camera is not None
        while not self._stopping.is_set():
            t0 = time.monotonic()
            if not self.busy:  # during a protocol the controller grabs its own frames (one per step)
                try:
                    self.rig.camera.grab()
                except Exception as exc:  # noqa: BLE001
                    self._poll_failed("camera", exc)
            self._stopping.wait(max(0.05, self.frame_period - (time.monotonic() - t0)))

    def _serve_without_rig(self) -> None:
        while not self._stopping.is_set():
            try:
                cmd = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            if cmd.kind == "estop":
                cmd.future.set_result({"estopped": True})
            else:
                cmd.future.set_exception(CommandRejected(f"the rig is not connected ({self.error})"))

    def _poll(self) -> None:
        assert self.rig is not None
        now = time.monotonic()
        # the stage at its own rate (stage.status_poll_hz, GRBL advises ~5 Hz), the forces at the poll's
        if now >= self._next_stage_poll:
            self._next_stage_poll = now + 1.0 / float(getattr(self.profile.stage, "status_poll_hz", 10.0))
            try:
                st = self.rig.stage.status()
            except Exception as exc:  # noqa: BLE001
                self._poll_failed("stage/force", exc)
                return
            if self._jogging and st.state not in ("run", "jog", "home"):
                self._jogging = False
        try:
            reading = self.rig.force_sensor.read()
            if self._jogging:  # the interlocks of a protocol watch a jog too
                from knitrig.rig.control.safety import check_reading

                fs = self.profile.force_sensor
                check_reading(reading, time.monotonic(), fs.ceiling_N, fs.stale_after_s)
            if self.error and self.error.startswith("poll"):
                self.error = None
        except Exception as exc:  # noqa: BLE001
            if self._jogging:
                self._interlock_trip("jog", exc)
            self._poll_failed("stage/force", exc)

    def _interlock_trip(self, what: str, exc: BaseException) -> None:
        """A motion outside a protocol tripped an interlock: the stop lane, the position untrusted."""
        with self._lock:
            self._jogging = False
            self.estopped = True
            self.position_trusted = False
        marker = getattr(self._relaxation_factory, "note_estop", None)
        if callable(marker):
            marker()
        try:
            self.rig.stage.emergency_stop()  # type: ignore[union-attr]
            stopped = "the stage was E-stopped"
        except Exception as stop_exc:  # noqa: BLE001
            stopped = f"the E-stop was not confirmed ({stop_exc}): cut the motor power"
        self.controller_reason = f"{what} stopped by an interlock: {exc}"
        self._note("fault", f"{what} stopped by an interlock: {type(exc).__name__}: {exc}; {stopped}; the position "
                   f"is untrusted until home or unlock")

    def _poll_failed(self, what: str, exc: Exception) -> None:
        msg = f"poll {what}: {type(exc).__name__}: {exc}"
        if msg != self.error:
            self.error = msg
            self._note("fault", msg)
        time.sleep(min(1.0, 5 * self.poll_period))

    def _release(self) -> None:
        rig = getattr(self, "_raw_rig", None)
        if rig is None:
            return
        closer = getattr(rig, "close", None)
        if callable(closer):
            closer()
            return
        for name in ("camera", "force_sensor", "stage"):
            dev = getattr(rig, name, None)
            if dev is not None:
                try:
                    dev.close()
                except Exception:  # noqa: BLE001, S110 (closing at shutdown: nothing left to tell)
                    pass

    def _execute(self, cmd: _Command) -> None:
        try:
            handler = getattr(self, f"_do_{cmd.kind}")
            result = handler(cmd)
        except Exception as exc:  # noqa: BLE001 (the error goes back to the request that asked)
            if not cmd.future.done():
                cmd.future.set_exception(exc)
            self._note("fault", f"{cmd.kind} failed: {exc}")
            return
        if not cmd.future.done():
            cmd.future.set_result(result)

    def _do_jog(self, cmd: _Command) -> dict[str, Any]:
        assert self.rig is not None
        from knitrig.rig.control.guard import MotionRefused, check_motion_start

        if self._estop_seq > cmd.seq:
            raise CommandRejected("an E-stop came after this jog; send it again")
        if not self.position_trusted or not getattr(self.rig.stage, "position_trusted", True):
            raise CommandRejected("the stage position is untrusted since an E-stop or a reset in motion: home the "
                                  "stage (POST /api/home) or confirm it (POST /api/unlock) before jogging")
        st = self.rig.stage.status()
        dx = st.dx + cmd.params["ddx_mm"] * 1e-3
        dy = st.dy + cmd.params["ddy_mm"] * 1e-3
        for i, (axis, value, (lo, hi)) in enumerate((("dx", dx, self.limits_mm()[0]), ("dy", dy, self.limits_mm()[1]))):
            if not lo <= value * 1e3 <= hi:
                raise RequestInvalid(("ddx_mm", "ddy_mm")[i], f"jog to {axis} = {value * 1e3:.3f} mm would leave "
                                     f"the soft travel limits [{lo}, {hi}] mm; jog by less")
        fs = self.profile.force_sensor
        try:
            check_motion_start(self.rig.force_sensor.read(), time.monotonic(), fs.ceiling_N, fs.stale_after_s,
                               (dx - st.dx, dy - st.dy))
        except MotionRefused as exc:
            raise CommandRejected(str(exc)) from None
        self._jogging = True
        self.rig.stage.move_to(dx, dy)
        self._note("command", f"jog to ({dx * 1e3:.3f}, {dy * 1e3:.3f}) mm")
        return {"command": "jog", "accepted": True, "dx_set_mm": dx * 1e3, "dy_set_mm": dy * 1e3}

    def _do_tare(self, cmd: _Command) -> dict[str, Any]:
        assert self.rig is not None
        ox, oy = self.rig.force_sensor.tare(cmd.params["samples"])
        self._note("command", f"tare: offsets {ox:.6g} N, {oy:.6g} N")
        return {"command": "tare", "accepted": True, "offsets_N": [ox, oy]}

    def _do_home(self, cmd: _Command) -> dict[str, Any]:
        assert self.rig is not None
        homer = getattr(self._relaxation_factory, "home", None)
        if callable(homer):
            homer(self.rig)
        else:
            from knitrig.rig.control.guard import MotionGuard

            fs = self.profile.force_sensor
            with MotionGuard(self.rig.stage, self.rig.force_sensor, fs.ceiling_N,
                             self.profile.moving_stale_after_s()) as guard:
                try:
                    self.rig.stage.home()
                except Exception:
                    if guard.tripped is None:
                        raise
            guard.raise_if_tripped("homing")
        with self._lock:
            if self._estop_seq > cmd.seq:  # an E-stop during the cycle: it did not re-reference anything
                raise CommandRejected("homing was stopped by an E-stop; home again")
            self.estopped = False
            self.position_trusted = True
        self._note("command", "homed: the position is re-referenced")
        return {"command": "home", "accepted": True}

    def _do_unlock(self, cmd: _Command) -> dict[str, Any]:
        assert self.rig is not None
        unlocker = getattr(self._relaxation_factory, "unlock", None)
        if callable(unlocker):
            unlocker(self.rig)
        else:
            unlock = getattr(self.rig.stage, "unlock", None)
            if callable(unlock):
                unlock()
        with self._lock:
            self.estopped = False
            self.position_trusted = True
        self._note("command", "unlocked on the operator's word that the position is known")
        return {"command": "unlock", "accepted": True}

    def _do_relax(self, cmd: _Command) -> dict[str, Any]:
        assert self.rig is not None and self._relaxation_factory is not None
        if self._estop_seq > cmd.seq:
            self._pending_relax = False
            raise CommandRejected("an E-stop came after this relaxation was asked for; start it again")
        try:
            protocol = self._relaxation_factory(self.rig, cmd.params, self._on_transition)
        except Exception:
            self._pending_relax = False
            raise
        with self._lock:
            self._active = protocol
            self._relax_future = cmd.future
            self._pending_relax = False
            self.controller_step = 0
            self.run_id = None
            self.estopped = False
        try:
            protocol.run()
        except Exception as exc:  # noqa: BLE001 (e.g. refused at arming: the request that asked is told)
            if not cmd.future.done():
                cmd.future.set_exception(exc)
            self._note("fault", f"relaxation not run: {type(exc).__name__}: {exc}")
        finally:
            with self._lock:
                self.controller_state = protocol.state
                self.controller_step = int(getattr(protocol, "step", self.controller_step))
                self.last_run_id = getattr(protocol, "run_id", None) or self.run_id
                self._active = None
                self._relax_future = None
            self._note("run_end", f"run {self.last_run_id} ended {protocol.state}", run_id=self.last_run_id,
                       state=protocol.state)
        return {"command": "relax", "accepted": True, "run_id": self.last_run_id, "state": protocol.state}

    def _frame_loop(self) -> None:
        """Encode the newest frame as a small JPEG (with the detected lattice) and publish it, at frame_hz."""
        import cv2
        import numpy as np

        last_index = None
        while not self._stopping.is_set():
            self.readings.frame_ready.wait(1.0)
            self.readings.frame_ready.clear()
            frame = self.readings.frame
            if frame is None or frame.index == last_index or self._stopping.is_set():
                continue
            last_index = frame.index
            t0 = time.monotonic()
            try:
                image = np.asarray(frame.image)
                if image.dtype == np.uint16:
                    image = (image >> 8).astype(np.uint8)
                h, w = image.shape[:2]
                scale = min(1.0, self.frame_width / w)
                small = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))),
                                   interpolation=cv2.INTER_AREA) if scale < 1 else image
                ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 80])
                if not ok:
                    continue
                lattice = None
                if self.lattice is not None:
                    try:
                        lattice = self.lattice(image)
                    except Exception as exc:  # noqa: BLE001 (an unreadable frame has no lattice, the feed goes on)
                        lattice = {"error": f"{type(exc).__name__}: {exc}"}
                info = {"type": "frame", "index": frame.index, "t_unix": self.readings.frame_unix,
                        "width": small.shape[1], "height": small.shape[0], "source_width": w, "source_height": h,
                        "scale": scale, "lattice": lattice}
                self.jpeg = buf.tobytes()
                self.frame_info = info
                import base64

                self._publish({**info, "jpeg_b64": base64.b64encode(self.jpeg).decode("ascii")})
            except Exception as exc:  # noqa: BLE001
                self._note("fault", f"frame encoding failed: {type(exc).__name__}: {exc}")
            self._stopping.wait(max(0.0, self.frame_period - (time.monotonic() - t0)))
