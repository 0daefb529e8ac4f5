"""`knitrig relax` end to end: bad input refused before anything moves, the JSON contract, crash safety."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from knitrig.rig.cli.main import main as knitrig
from knitrig.rig.runs import catalog

ROOT = Path(__file__).resolve().parents[2]
KEYS = {"dx_mm", "dy_mm", "lx_mm", "ly_mm", "fx_mN", "fy_mN", "converged", "steps", "seconds", "run_file"}


def elastic_profile(tmp_path: Path, **replace: str) -> Path:
    """The mock profile with the elastic fabric and a smaller camera frame (faster steps)."""
    text = (ROOT / "hardware_profiles" / "mock-elastic.toml").read_text(encoding="utf-8")
    text = re.sub(r'(?m)^fabric = "\w+"', 'fabric = "elastic"', text)
    edits = {"width_px = 1280": "width_px = 640", "height_px = 1024": "height_px = 512", **replace}
    for old, new in edits.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "mock-elastic.toml"
    path.write_text(text, encoding="utf-8")
    return path


def run_cli(*args: str, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "knitrig.rig.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.mark.parametrize("args, words", [
    (["--start", "210"], "--start '210' is not DX,DY in mm"),
    (["--start", "a,b"], "--start 'a,b' is not DX,DY in mm"),
    (["--start", "350,190"], "--start dx = 350.000 mm lies outside the soft travel limits"),
    (["--start", "200,40"], "--start dy = 40.000 mm lies outside the soft travel limits"),
    (["--profile", "nosuchrig"], "no hardware profile named 'nosuchrig'"),
    (["--fmin", "-1"], "--fmin -1.0 mN is out of range"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_opens(tmp_path, capsys, args, words) -> None:
    out_dir = tmp_path / "runs"
    assert knitrig(["relax", *args, "--out", str(out_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("knitrig: error: ") and words in err[0], err
    assert not out_dir.exists()  # refused before the run folder (and so before any device) was touched


def test_unwritable_out_is_refused_before_the_rig_opens(tmp_path, capsys, monkeypatch) -> None:
    from knitrig.rig import assembly

    def no_rig(*a, **k):
        raise AssertionError("the rig was opened although the run folder is unusable")

    monkeypatch.setattr(assembly, "open_rig", no_rig)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert knitrig(["relax", "--out", str(blocker / "runs")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot be created" in err[0] and "--out DIR" in err[0]


@pytest.mark.slow
def test_relax_json_contract_and_run_file(tmp_path) -> None:
    profile = elastic_profile(tmp_path)
    r = run_cli("relax", "--profile", str(profile), "--start", "195,175", "--out", str(tmp_path / "runs"), "--json")
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    # the contract's keys, and beside them the count of steps whose camera disagreed with dx/N, dy/N
    assert set(result) == KEYS | {"lattice_disagreements"} and result["lattice_disagreements"] == 0
    assert result["converged"] is True and result["steps"] >= 1
    assert "step   0" in r.stderr and "f_min 8.0" in r.stderr  # the live progress line went to stderr
    assert np.hypot(result["fx_mN"], result["fy_mN"]) < 8.0
    # the elastic fabric at rest under 8 mN: lx = dx / N, and the camera measured the same
    assert result["lx_mm"] == pytest.approx(result["dx_mm"] / 50, rel=0.01)
    assert result["ly_mm"] == pytest.approx(result["dy_mm"] / 50, rel=0.01)
    s = catalog.summarise(result["run_file"])
    assert s["exit_status"] == "converged" and s["steps"] == result["steps"] and s["frames"] == result["steps"] + 1
    assert s["dx_mm"] == pytest.approx(result["dx_mm"])
    r2 = run_cli("runs", "show", Path(result["run_file"]).stem, "--dir", str(tmp_path / "runs"), "--json")
    assert r2.returncode == 0 and json.loads(r2.stdout)["transitions"][-1]["to"] == "done"


@pytest.mark.slow
def test_not_converged_exits_non_zero(tmp_path) -> None:
    profile = elastic_profile(tmp_path)
    r = run_cli("relax", "--profile", str(profile), "--start", "240,215", "--max-steps", "1", "--gain", "1",
                "--out", str(tmp_path / "runs"), "--json")
    assert r.returncode == 1
    result = json.loads(r.stdout)
    assert result["converged"] is False and result["steps"] == 1
    assert "not converged after 1 steps" in r.stderr and "give a larger --max-steps" in r.stderr


@pytest.mark.slow
def test_sigkill_mid_relax_keeps_every_sample_up_to_a_second_before(tmp_path) -> None:
    """Watch the run file from outside while `knitrig relax` writes it; SIGKILL it; reopen it."""
    profile = elastic_profile(tmp_path, **{"max_step_mm = 5.0": "max_step_mm = 1.0",
                                                 "max_speed_mm_s = 10.0": "max_speed_mm_s = 2.0"})
    out_dir = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "knitrig.rig.cli.main", "relax", "--profile", str(profile), "--out",
                            str(out_dir), "--json"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    seen: list[tuple[float, np.ndarray]] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            files = list(out_dir.glob("*.h5")) if out_dir.is_dir() else []
            if files:
                try:
                    with h5py.File(files[0], "r", libver="latest", swmr=True) as h5:
                        ds = h5["samples"]
                        ds.refresh()
                        seen.append((time.monotonic(), ds[:]))
                except OSError:
                    pass  # the file is being created
            if seen and seen[-1][0] - seen[0][0] > 3.0 and len(seen[-1][1]) > 20:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the relaxation ended before it could be killed"
        while_alive = catalog.summarise(files[0])
        kill_t = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    before = [rows for t, rows in seen if t <= kill_t - 1.0]
    assert before and len(before[-1]) > 0
    path = next(out_dir.glob("*.h5"))
    s = catalog.summarise(path)
    assert (while_alive["exit_status"], while_alive["writer_alive"]) == ("running", True)
    # the writer died with the file open: shown as interrupted, the file itself still says running
    assert (s["exit_status"], s["writer_alive"]) == ("interrupted", False)
    assert f"the writer (pid {proc.pid} on " in s["reason"]
    with h5py.File(path, "r", libver="latest", swmr=True) as h5:
        assert h5["status"][0]["exit_status"] == b"running"
    rows = catalog.samples(path)
    n = len(before[-1])
    assert len(rows) >= len(seen[-1][1]) >= n
    assert rows[:n].tobytes() == before[-1].tobytes()  # bit for bit (NaN fields included)
    assert catalog.transitions(path)[-1]["to"] == "running"


@pytest.mark.slow
def test_ctrl_c_aborts_cleanly_with_the_run_file_closed(tmp_path) -> None:
    profile = elastic_profile(tmp_path, **{"max_step_mm = 5.0": "max_step_mm = 1.0",
                                                 "max_speed_mm_s = 10.0": "max_speed_mm_s = 2.0"})
    out_dir = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "knitrig.rig.cli.main", "relax", "--profile", str(profile), "--out",
                            str(out_dir), "--json"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (out_dir.is_dir() and list(out_dir.glob("*.h5"))):
            time.sleep(0.05)
        time.sleep(1.5)  # well into the relaxation
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr  # the exit-status table: interrupted by Ctrl-C
    assert "relax ended aborted: operator interrupt (Ctrl-C)" in stderr
    assert json.loads(stdout)["converged"] is False
    s = catalog.summarise(next(out_dir.glob("*.h5")))
    assert s["exit_status"] == "aborted" and catalog.transitions(s["path"])[-1]["to"] == "aborted"


def test_within_limits_clips_a_step_to_the_travel_limits() -> None:
    from knitrig.rig.control.relaxation import within_limits

    limits = ((0.120, 0.205), (0.050, 0.098))
    target, clipped = within_limits(np.array([0.19322, 0.09485]), np.array([-0.001, 0.00396]), limits)
    assert clipped == ["dy"] and target.tolist() == [0.19222, 0.098]
    target, clipped = within_limits(np.array([0.19, 0.09]), np.array([0.001, -0.001]), limits)
    assert clipped == [] and target.tolist() == [0.191, 0.089]
    _, clipped = within_limits(np.array([0.205, 0.050]), np.array([0.002, -0.002]), limits)
    assert clipped == ["dx", "dy"]


@pytest.mark.slow
def test_a_rest_beyond_the_travel_limit_ends_the_run_there_not_in_a_fault(tmp_path) -> None:
    """The elastic fabric rests at dy = 150 mm (f_min is reached near 163 mm); with the y travel starting at 180 mm
    the steps towards rest are clipped to the limit, the stage stops there and the run ends not converged, naming
    the limit and the profile field (it used to fault on the first step past the limit, the run lost)."""
    y_axis = "[stage.y]              # Y sets dy, the spacing along the wales\nsteps_per_mm = 80.0\ntravel_mm = "
    profile = elastic_profile(tmp_path, **{y_axis + "[100.0, 300.0]": y_axis + "[180.0, 300.0]"})
    r = run_cli("relax", "--profile", str(profile), "--start", "210,190", "--out", str(tmp_path / "runs"), "--json")
    assert r.returncode == 1, r.stderr
    result = json.loads(r.stdout)
    assert result["converged"] is False and result["steps"] >= 1
    assert result["dy_mm"] == pytest.approx(180.0, abs=0.05) and result["fy_mN"] > 8.0
    assert "the fabric's rest lies beyond the soft travel limit at dy = 180.000 mm" in r.stderr
    assert "stage.y.travel_mm" in r.stderr and "fault" not in r.stderr
    s = catalog.summarise(result["run_file"])
    assert s["exit_status"] not in ("fault", "converged")
