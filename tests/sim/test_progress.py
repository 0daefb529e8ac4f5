"""The progress display of the long commands (knitrig.sim.progress): a bar on a terminal, plain lines elsewhere,
always on stderr, so that ``--json`` leaves stdout one JSON document.

The commands run as subprocesses with stderr a pipe (plain lines) or a real pty (the bar redrawn in place).
"""

from __future__ import annotations

import io
import json
import os
import pty
import re
import select
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from knitrig.sim.progress import Progress, log_fraction, say

KNITRIG = [sys.executable, "-m", "knitrig.rig.cli.main"]


class _Clock:
    """A monotonic clock the test moves by hand (the display throttles on time)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_plain_lines_are_throttled_but_the_last_is_always_shown(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    monkeypatch.setattr("knitrig.sim.progress.time.monotonic", clock)
    out = io.StringIO()
    bar = Progress("sweep", total=4, unit="tasks", stream=out, every_s=2.0)
    bar.update(done=0)
    clock.now += 0.5
    bar.update(done=1)  # within 2 s of the last line: not shown yet
    clock.now += 2.0
    bar.update(done=2, partial=0.5, text="relaxations start-0000 step 3")
    bar.update(done=4)  # the last: shown at once
    bar.close()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()
    assert [re.search(r"(\d)/4 tasks", ln).group(1) for ln in lines] == ["0", "2", "4"]
    assert lines[1].endswith(": relaxations start-0000 step 3")
    assert "[" + "#" * 19 + "." * 11 + "]" in lines[1]  # 2.5 of 4 tasks: the task in progress moves the bar
    assert lines[2].count("#") == 30


def test_an_update_held_back_by_the_throttle_is_shown_on_close(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    monkeypatch.setattr("knitrig.sim.progress.time.monotonic", clock)
    out = io.StringIO()
    bar = Progress("sim relax", stream=out, every_s=2.0)
    bar.update(fraction=0.0, text="step 0")
    bar.update(fraction=0.4, text="step 1")
    bar.close()
    assert out.getvalue().splitlines()[-1].endswith(": step 1")
    assert len(out.getvalue().splitlines()) == 2


def test_log_fraction_runs_from_the_first_force_to_the_threshold() -> None:
    assert log_fraction(100.0, 100.0, 1.0) == 0.0
    assert log_fraction(10.0, 100.0, 1.0) == pytest.approx(0.5)
    assert log_fraction(0.5, 100.0, 1.0) == 1.0
    assert log_fraction(200.0, 100.0, 1.0) == 0.0  # a force that rose: the bar does not go below empty


def _pty_text_stream() -> tuple[io.TextIOWrapper, int]:
    main, child = pty.openpty()
    return io.TextIOWrapper(os.fdopen(child, "wb", buffering=0), encoding="utf-8", write_through=True), main


def _read_all(fd: int, deadline_s: float = 5.0) -> str:
    data = b""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if not ready:
            break
        try:
            chunk = os.read(fd, 65536)
        except OSError:
            break
        if not chunk:
            break
        data += chunk
    return data.decode()


def test_on_a_terminal_the_bar_is_redrawn_in_place_and_say_keeps_it(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    monkeypatch.setattr("knitrig.sim.progress.time.monotonic", clock)
    stream, main = _pty_text_stream()
    try:
        bar = Progress("model terminal", total=3, unit="points", stream=stream)
        assert bar.tty
        bar.update(done=1)
        clock.now += 1.0
        say("building the cell ...", stream)
        bar.update(done=3)
        bar.close()
        text = _read_all(main)
    finally:
        stream.close()
        os.close(main)
    # each drawing clears the line first; say() takes the bar off its line, prints, and draws it again
    assert text.count("\r\x1b[2K") >= 4
    assert "\x1b[2Kknitrig: building the cell ...\r\n" in text  # the pty turns \n into \r\n
    assert text.rstrip("\r\n").endswith("3/3 points 00:01 elapsed, 00:00 left")
    assert text.endswith("\n")  # the line ends when the bar closes


def _stderr_lines(stderr: str, prefix: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith(prefix)]


@pytest.mark.slow
def test_model_terminal_shows_progress_per_point_on_stderr_and_json_on_stdout() -> None:
    env = {**os.environ, "KNITRIG_PROGRESS_EVERY_S": "0"}  # a line per point: the test sees every one
    out = subprocess.run([*KNITRIG, "model", "terminal", "--mu", "0.5", "--json"], capture_output=True, text=True,
                         timeout=600, env=env)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["tan_theta_M"] == pytest.approx(2 ** -0.5)  # stdout: one JSON document
    lines = _stderr_lines(out.stderr, "model terminal: sampling the elastica curve [")
    done = [int(re.search(r"\] (\d+)/241 points", ln).group(1)) for ln in lines]
    assert done == list(range(1, 242))  # one plain line per solved point, in order
    assert "\r" not in out.stderr and "\x1b" not in out.stderr  # not a terminal: no redraws


@pytest.mark.slow
def test_sim_relax_shows_each_step_against_the_threshold(tmp_path: Path) -> None:
    env = {**os.environ, "KNITRIG_PROGRESS_EVERY_S": "0"}
    # the test suite's usual small cell (tests/sim/test_cell_commands.py): a few increments to 5 mN
    out = subprocess.run([*KNITRIG, "sim", "relax", "--lx", "3.492", "--ly", "1.843", "--f-threshold", "5",
                          "--json"], capture_output=True, text=True, timeout=900, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["converged"] is True
    assert any(ln.startswith(("knitrig: building the cell 3.492 x 1.843 mm", "knitrig: reading the relaxed cell"))
               for ln in out.stderr.splitlines())
    lines = _stderr_lines(out.stderr, "sim relax [")
    steps = [int(re.search(r"step (\d+)/400 f ", ln).group(1)) for ln in lines]
    # one line per recorded state of the trajectory (the start, then every accepted step)
    assert steps == list(range(len(data["trajectory"]["lx_mm"])))
    first, last = lines[0], lines[-1]
    assert "  0%" in first and "100%" in last and "(to 5)" in last
    f_last = float(re.search(r"f ([0-9.e+-]+) mN", last).group(1))
    assert f_last == pytest.approx(abs(complex(data["rest"]["fx_mN"], data["rest"]["fy_mN"])), rel=1e-3)


@pytest.mark.slow
def test_model_terminal_on_a_terminal_draws_one_bar_and_stdout_stays_json() -> None:
    main, child = pty.openpty()
    proc = subprocess.Popen([*KNITRIG, "model", "terminal", "--mu", "0.5", "--json"], stdout=subprocess.PIPE,
                            stderr=child, text=True)
    os.close(child)
    chunks: list[bytes] = []

    def drain() -> None:  # read the terminal while the command writes, so that its buffer never fills
        while True:
            try:
                chunk = os.read(main, 65536)
            except OSError:  # EIO: the command closed its end
                return
            if not chunk:
                return
            chunks.append(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        stdout, _ = proc.communicate(timeout=600)
        reader.join(timeout=30)
    finally:
        os.close(main)
    text = b"".join(chunks).decode()
    assert proc.returncode == 0, text
    assert json.loads(stdout)["method"] == "shooting"
    assert "\r\x1b[2Kmodel terminal: sampling the elastica curve [" in text
    # one bar redrawn in place: a single line end, after the last drawing (241/241)
    assert text.count("\n") == 1 and re.search(r"241/241 points [^\r]*\r?\n$", text)


@pytest.mark.slow
def test_sim_relax_says_when_the_start_is_built_elsewhere(tmp_path: Path) -> None:
    """(0.38 l, 0.22 l) is a size where the initial curve does not fit: the first command finds that out and builds
    a cell nearby; the second knows it from the cache and says where the start comes from."""
    from knitrig.sim.cache_location import kernel_cache_dir

    env = {**os.environ, "KNITRIG_CACHE": str(tmp_path / "cache"), "NUMBA_CACHE_DIR": str(kernel_cache_dir())}
    cmd = [*KNITRIG, "sim", "relax", "--lx", "3.686", "--ly", "2.134", "--max-steps", "1", "--json"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env, cwd=tmp_path)
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env, cwd=tmp_path)
    assert first.returncode == again.returncode == 1, (first.stderr, again.stderr)  # one step: not at rest
    assert "knitrig: building the cell 3.686 x 2.134 mm" in first.stderr
    assert "knitrig: the initial curve does not fit 3.686 x 2.134 mm: starting from a cell of a nearby size" \
        in again.stderr
    assert json.loads(first.stdout)["built_at_mm"] == json.loads(again.stdout)["built_at_mm"] != [3.686, 2.134]
