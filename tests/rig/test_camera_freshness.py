"""The camera's (lx, ly) is never silently stale or wrong: a frame taken after the settle (not a buffered one), every
look recorded with its own time and age, a lattice multiple rejected, a disagreement with dx / N flagged, and the
stored frames re-measurable by `knitrig periodicity` at their stored scale."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest

from knitrig.analysis.periodicity import measure_periodicity
from knitrig.rig.control.looks import Look, reject_multiple, whole_multiple
from knitrig.rig.control.relaxation import RelaxPlan, relax
from knitrig.rig.drivers.opencv_camera import OpencvCamera, open_from_config
from knitrig.rig.emulators.camera import EmulatedCapture, MjpegServer
from knitrig.rig.emulators.world import ElasticFabric, World
from knitrig.rig.profiles.models import OpencvCameraConfig

N = 50
PIXEL_MM = 0.2
# stale_after: a generous watchdog, the test is about the camera (measuring a frame on a loaded 2-core machine
# starves the emulated amplifier's thread for a while)
FAST = dict(settle_window=0.25, force_rate=0.05, mechanical_settle=0.05, poll=0.005, confirm_interval=0.05,
            stale_after=5.0)


def periods_mm(image: np.ndarray) -> tuple[float, float]:
    res = measure_periodicity(image, pixel_mm=PIXEL_MM)
    assert res.lattice_found, res.reason
    return res.lx_mm, res.ly_mm


def test_over_an_mjpeg_stream_the_frame_is_the_one_after_the_settle_not_a_buffered_one() -> None:
    """The 'six steps behind' of mock-wire: OpenCV's FFmpeg backend hands out the frames that waited in the
    stream's buffers; grab_after drains them."""
    world = World(ElasticFabric(), time_scale=1.0)
    world.set_spacing(N * 3.4e-3, N * 3.0e-3)
    source = EmulatedCapture(world, width_px=480, height_px=384, pixel_mm=PIXEL_MM, fps=30)
    with MjpegServer(source) as server:
        camera = open_from_config(OpencvCameraConfig(driver="opencv", connection=server.url))
        assert camera.reopen is not None  # a network stream
        try:
            assert periods_mm(camera.grab().image) == (pytest.approx(3.4, rel=0.02), pytest.approx(3.0, rel=0.02))
            # the operator's step: the fabric changes, the camera is not read meanwhile (settling), frames pile up
            # until the stream's buffers are full (the server blocks: no frame sent for half a second)
            deadline = time.monotonic() + 60
            sent, since = server.frames_sent, time.monotonic()
            while time.monotonic() < deadline and not (sent >= 10 and time.monotonic() - since > 0.5):
                time.sleep(0.05)
                if server.frames_sent != sent:
                    sent, since = server.frames_sent, time.monotonic()
            assert sent >= 10
            world.set_spacing(N * 4.0e-3, N * 3.6e-3)
            t_settled = time.monotonic()
            time.sleep(0.2)
            # the symptom is real here: the next frame in the stream is an old one
            stale = periods_mm(camera.grab().image)
            assert stale[0] == pytest.approx(3.4, rel=0.02), "the stream kept no buffered frame: the test shows nothing"
            index = camera.grab().index
            frame = camera.grab_after(t_settled)
            assert frame.t_frame is not None and frame.t_frame >= t_settled
            assert periods_mm(frame.image) == (pytest.approx(4.0, rel=0.02), pytest.approx(3.6, rel=0.02))
            assert frame.index > index and camera.reconnects == 1  # the frame count goes on across connections
            frame = camera.grab_after(time.monotonic())
            assert periods_mm(frame.image) == (pytest.approx(4.0, rel=0.02), pytest.approx(3.6, rel=0.02))
        finally:
            camera.close()


def test_on_the_in_process_emulator_the_frame_is_taken_after_the_settle() -> None:
    world = World(ElasticFabric(), time_scale=1.0)
    camera = OpencvCamera(EmulatedCapture(world, width_px=320, height_px=256, pixel_mm=PIXEL_MM, fps=20))
    camera.grab()
    for _ in range(5):
        t_settled = time.monotonic()
        frame = camera.grab_after(t_settled)
        # by the emulator's own frame clock (frame k is taken at k / fps after it started)
        assert frame.t_frame is not None and frame.t_frame >= t_settled
        assert frame.t_frame - t_settled <= 1.0 / 20 + 0.5  # not a frame from far in the future either (loaded CPU)


def test_a_video_file_has_no_now_and_is_read_in_order(tmp_path) -> None:
    path = str(tmp_path / "clip.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for k in range(3):
        writer.write(np.full((48, 64, 3), 40 * k, np.uint8))
    writer.release()
    camera = OpencvCamera(cv2.VideoCapture(path), is_file=True)
    frames = [camera.grab_after(time.monotonic()) for _ in range(3)]
    assert [f.index for f in frames] == [0, 1, 2] and all(f.t_frame is None for f in frames)


@pytest.mark.parametrize(("value", "reference", "k"), [
    (3.8, 1.9, 2), (11.799, 3.933, 3), (3.9, 3.8, 0), (5.7, 3.8, 0), (7.5, 3.8, 2), (2.0, 3.8, 0),
    (math.nan, 1.0, 0), (1.0, 0.0, 0),
])
def test_whole_multiple(value, reference, k) -> None:
    assert whole_multiple(value, reference) == k


def test_a_lattice_multiple_of_the_previous_look_is_rejected() -> None:
    previous = Look(lattice_found=True, lx=3.93e-3, ly=1.90e-3, lx_sigma=1e-6, ly_sigma=1e-6)
    doubled = reject_multiple(Look(lattice_found=True, lx=3.95e-3, ly=3.80e-3), previous)
    assert not doubled.lattice_found and math.isnan(doubled.lx) and math.isnan(doubled.ly)
    assert "ly = 3.800 mm is 2 x the previous frame's 1.900 mm" in doubled.reason
    tripled = reject_multiple(Look(lattice_found=True, lx=11.799e-3, ly=1.9e-3), previous)
    assert not tripled.lattice_found and "lx = 11.799 mm is 3 x" in tripled.reason
    moved = reject_multiple(Look(lattice_found=True, lx=3.80e-3, ly=1.95e-3), previous)
    assert moved.lattice_found and moved.lx == 3.80e-3 and moved.reason == ""


def fast_camera_profile(factory, **more):
    return factory("mock-elastic", **{"emulator.fabric": "elastic", "camera.width_px": 480, "camera.height_px": 384,
                                      "camera.pixel_mm": 0.4, "relaxation.max_step_mm": 10.0, **more})


def looks_of(run_file: str) -> np.ndarray:
    import h5py

    with h5py.File(run_file, "r") as h5:
        return h5["looks"][()]


@pytest.mark.slow
def test_every_look_is_recorded_with_its_own_time_and_agrees_with_dx_over_n(
        knitrig_open_rig, knitrig_profile_factory, knitrig_session) -> None:
    rig = knitrig_open_rig(fast_camera_profile(knitrig_profile_factory))
    session = knitrig_session(rig, **FAST)
    out = relax(session, RelaxPlan(start=(0.210, 0.190), max_step=10e-3))
    assert out.converged, out.reason
    looks = looks_of(out.run_file)
    assert list(looks["step"]) == list(range(out.steps + 1))  # one look per step
    assert np.all(looks["lattice_found"] == 1) and np.all(np.isfinite(looks["quality"]))
    assert np.all(looks["after_settle"] >= 0)  # every frame taken after its step's settle
    assert np.all(looks["age"] >= 0) and np.all(np.isfinite(looks["t_frame"]))
    # the elastic fabric is drawn at exactly lx = dx / N: the camera agrees, nothing flagged
    assert np.all(np.abs(looks["lx"] / looks["lx_expected"] - 1) < 0.02)
    assert np.all(np.abs(looks["ly"] / looks["ly_expected"] - 1) < 0.02)
    assert np.all(looks["disagree"] == 0) and session.disagreements == []


@pytest.mark.slow
def test_a_camera_that_disagrees_with_dx_over_n_is_flagged_and_warned(
        knitrig_open_rig, knitrig_profile_factory, knitrig_session) -> None:
    # the profile says 0.4 mm per pixel, the camera really films at 0.5: every lx, ly comes out 0.8 x
    profile = fast_camera_profile(knitrig_profile_factory,
                                  **{"camera.connection": "emu://camera?world=mock&pixel_mm=0.5"})
    rig = knitrig_open_rig(profile)
    session = knitrig_session(rig, **FAST)
    out = relax(session, RelaxPlan(start=(0.210, 0.190), max_step=10e-3))
    looks = looks_of(out.run_file)
    assert len(looks) >= 2 and np.all(looks["disagree"] == 1)
    assert np.all(np.abs(looks["lx"] / looks["lx_expected"] - 0.8) < 0.02)
    assert session.disagreements == list(range(out.steps + 1))
    from knitrig.rig.runs import catalog

    events = [e["message"] for e in catalog.events(out.run_file)]
    assert any("disagree with dx/N" in m and "camera.lattice_tolerance" in m for m in events)


@pytest.mark.slow
def test_stored_frames_are_re_measured_at_their_stored_scale(
        knitrig_open_rig, knitrig_profile_factory, knitrig_session, capsys) -> None:
    import json

    import h5py

    from knitrig.rig.cli.main import main

    # 0.1 mm per camera pixel: periods of ~40 px, ~20 px binned, so the session bins the stored frames 2 x 2
    profile = fast_camera_profile(knitrig_profile_factory, **{"camera.width_px": 640, "camera.height_px": 512,
                                                              "camera.pixel_mm": 0.1})
    rig = knitrig_open_rig(profile)
    session = knitrig_session(rig, **FAST)
    out = relax(session, RelaxPlan(start=(0.210, 0.190), max_step=10e-3))
    looks = looks_of(out.run_file)
    with h5py.File(out.run_file, "r") as f:
        assert f["frames/image"].attrs["binning"] == 2 and f["frames/image"].shape[1:] == (256, 320)
    capsys.readouterr()
    assert main(["periodicity", f"{out.run_file}:-1", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["pixel_mm"] == pytest.approx(0.2)  # 0.1 mm per camera pixel, binned 2 x 2
    # the stored (binned) frame gives the live measurement's periods, in mm
    assert rec["lx_mm"] == pytest.approx(looks["lx"][-1] * 1e3, rel=0.02)
    assert rec["ly_mm"] == pytest.approx(looks["ly"][-1] * 1e3, rel=0.02)


@pytest.mark.slow
def test_over_mock_wire_every_step_sees_the_fabric_after_its_own_settle(knitrig_wire_rig, knitrig_session) -> None:
    """The issue's symptom: over mock-wire's MJPEG stream lx ran ~6 steps behind dx / N.  The other process's
    fabric is drawn at exactly lx = dx / N, so every step's look must agree with its own step's spacing."""
    rig = knitrig_wire_rig
    assert rig.camera.reopen is not None  # an MJPEG URL
    session = knitrig_session(rig, **{**FAST, "average_readings": 4})
    out = relax(session, RelaxPlan(start=(0.215, 0.195), max_step=10e-3))
    assert out.converged, out.reason
    looks = looks_of(out.run_file)
    assert list(looks["step"]) == list(range(out.steps + 1)) and out.steps >= 3
    assert np.all(looks["lattice_found"] == 1) and np.all(looks["after_settle"] >= 0)
    assert np.all(np.abs(looks["lx"] / looks["lx_expected"] - 1) < 0.02), looks[["lx", "lx_expected"]]
    assert np.all(np.abs(looks["ly"] / looks["ly_expected"] - 1) < 0.02), looks[["ly", "ly_expected"]]
    assert session.disagreements == []
