"""A long, silent step says what it is doing, on stderr only (stdout stays JSON with --json)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_status_on_the_default_mock_cold_says_it_builds_the_simulated_fabric(tmp_path: Path) -> None:
    from knitrig.sim.cache_location import kernel_cache_dir

    # cold: no relaxed cell cached yet; the compiled kernels come from the suite's own numba cache (what is
    # claimed here is the cell's build and its cache, and compiling every kernel again cost 30-50 s)
    env = {**os.environ, "KNITRIG_CACHE": str(tmp_path / "cache"), "NUMBA_CACHE_DIR": str(kernel_cache_dir())}
    out = subprocess.run([sys.executable, "-m", "knitrig.rig.cli.main", "status", "--json"], capture_output=True,
                         text=True, timeout=900, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["stage"]["state"] == "idle"  # stdout: the JSON alone
    lines = out.stderr.splitlines()
    building = next(i for i, ln in enumerate(lines) if ln.startswith("knitrig: building the simulated fabric"))
    built = next(i for i, ln in enumerate(lines) if ln.startswith("knitrig: simulated fabric built in "))
    started = next(i for i, ln in enumerate(lines) if ln.startswith("knitrig: starting the simulated fabric's"))
    ready = next(i for i, ln in enumerate(lines) if ln.startswith("knitrig: solver process ready in "))
    assert building < built < started < ready
    assert "first time only" in lines[building] and str(tmp_path / "cache") in lines[building]
    assert list((tmp_path / "cache").glob("jersey-cell-*.npz"))
    # and the next time it is not built again: "first time only" holds (the cached size is taken first, the
    # sizes before it, which did not fit, are not tried again)
    again = subprocess.run([sys.executable, "-m", "knitrig.rig.cli.main", "status", "--json"], capture_output=True,
                           text=True, timeout=900, env=env, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["stage"]["state"] == "idle"
    assert "building the simulated fabric" not in again.stderr
    assert "knitrig: simulated fabric read from the cache in " in again.stderr


@pytest.mark.slow
def test_relax_on_a_terminal_redraws_one_line_per_step_and_stdout_stays_json(tmp_path: Path) -> None:
    """stderr a real pty: the step line is redrawn in place (knitrig.sim.progress), the phase lines around it."""
    import os
    import pty
    import re
    import threading

    root = Path(__file__).resolve().parents[2]
    text = (root / "hardware_profiles" / "mock-elastic.toml").read_text(encoding="utf-8")
    text = re.sub(r'(?m)^fabric = "\w+"', 'fabric = "elastic"', text)
    profile = tmp_path / "mock-elastic.toml"
    profile.write_text(text.replace("width_px = 1280", "width_px = 640").replace("height_px = 1024", "height_px = 512"))
    main, child = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "knitrig.rig.cli.main", "relax", "--profile", str(profile),
                             "--start", "195,175", "--out", str(tmp_path / "runs"), "--json"],
                            stdout=subprocess.PIPE, stderr=child, text=True, cwd=tmp_path)
    os.close(child)
    chunks: list[bytes] = []

    def drain() -> None:  # read the terminal meanwhile, so that its buffer never fills
        while True:
            try:
                chunk = os.read(main, 65536)
            except OSError:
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
    err = b"".join(chunks).decode()
    assert proc.returncode == 0, err
    result = json.loads(stdout)  # stdout: the JSON alone
    assert result["converged"] is True
    steps = re.findall(r"\r\x1b\[2Krelax \[[#.]{30}\] +\d+% \d\d:\d\d elapsed: step +(\d+) ", err)
    assert [int(s) for s in steps] == list(range(result["steps"] + 1))  # one redraw per step, in place
    lines = err.replace("\r\n", "\n").split("\n")
    assert lines[0].startswith("knitrig: opening the rig of profile ")
    assert any(ln.startswith("knitrig: moving to the start (195, 175) mm") for ln in lines)
    # all the step drawings share one line of the terminal, ended once after the last step
    bar_lines = [ln for ln in lines if "relax [" in ln]
    assert len(bar_lines) == 1 and bar_lines[0].count("\x1b[2K") >= result["steps"] + 1
