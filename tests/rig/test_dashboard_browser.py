"""The dashboard page in a real headless Chromium (Debian's, driven by Playwright) against a real uvicorn.

Start a relaxation on the mock rig from the page (through the confirmation), watch the plot and the state
update, abort, and find the run in the list; a screenshot goes to ``test-artifacts/``.  Without Chromium
the test is skipped, unless ``KNITRIG_REQUIRE_BROWSER=1`` (CI), where a missing browser is a failure.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

import pytest

from knitrig.rig.server.app import build_server
from knitrig.rig.server.harness import mock_profile, open_mock_rig, serve_in_thread

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TOKEN = "b" * 32


def _browser_or_skip():
    path = CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium")
    if path is None:
        if os.environ.get("KNITRIG_REQUIRE_BROWSER") == "1":
            pytest.fail("KNITRIG_REQUIRE_BROWSER=1 but Debian's chromium is not installed (apt-get install chromium)")
        pytest.skip("Debian's chromium is not installed (apt-get install chromium); .ci/run installs it")
    return path


@pytest.fixture(scope="module")
def dashboard(tmp_path_factory):
    executable = _browser_or_skip()
    from playwright.sync_api import sync_playwright

    profile = mock_profile(f"srv-page-{uuid.uuid4().hex[:6]}")
    server = build_server(profile, tmp_path_factory.mktemp("runs"), token=TOKEN,
                          open_rig=lambda: open_mock_rig(profile))
    try:
        with serve_in_thread(server.app) as url, sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=executable, args=ARGS)
            try:
                yield browser, url, server
            finally:
                browser.close()
    finally:
        server.close()


@pytest.mark.slow
def test_relax_abort_and_the_run_list_in_a_real_browser(dashboard):
    browser, url, server = dashboard
    page = browser.new_page(viewport={"width": 1280, "height": 1100})
    requests: list[str] = []
    errors: list[str] = []
    page.on("request", lambda r: requests.append(r.url))
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    try:
        page.goto(f"{url}/#token={TOKEN}")
        page.wait_for_function("document.getElementById('conn').textContent === 'live'")
        assert page.locator("#estop").is_visible()
        page.wait_for_function("+document.getElementById('fplot').dataset.points > 5")  # the idle feed is plotted
        page.wait_for_function("+(document.getElementById('lattice').dataset.nodes || 0) > 10")  # lattice drawn
        assert page.locator("#state").inner_text() == "idle"

        page.fill("#start-dx", "222")
        page.fill("#start-dy", "195")
        page.click("#relax")
        dialog = page.locator("#confirm")
        dialog.wait_for(state="visible")
        assert "(222, 195) mm" in page.locator("#confirm-text").inner_text()
        page.click("#confirm-ok")
        page.wait_for_function("document.getElementById('state').textContent === 'running'", timeout=30_000)
        page.wait_for_function("+document.getElementById('traj').dataset.points > 3", timeout=30_000)
        page.wait_for_function("document.getElementById('dx_set').textContent.startsWith('222.000')",
                               timeout=30_000)
        run_id = server.owner.run_id
        assert run_id
        points_running = int(page.locator("#fplot").get_attribute("data-points"))
        page.wait_for_function(f"+document.getElementById('fplot').dataset.points > {points_running}")
        assert page.locator("#abort").is_enabled()
        assert page.locator("[data-jog]").first.is_disabled()  # no jogging while a protocol runs

        page.click("#abort")
        page.wait_for_function("document.getElementById('state').textContent === 'aborted'", timeout=30_000)
        row = page.locator(f"#runs tr[data-run='{run_id}']")
        row.wait_for(timeout=30_000)
        page.wait_for_function(
            f"document.querySelector(\"#runs tr[data-run='{run_id}']\").children[2].textContent === 'aborted'",
            timeout=30_000)
        assert row.locator("a", has_text="HDF5").get_attribute("href") == f"/api/runs/{run_id}/hdf5"
        csv = page.request.get(url + row.locator("a", has_text="CSV").get_attribute("href"))
        assert csv.status == 200 and csv.text().startswith("t [s since start]")
        page.wait_for_function("+document.getElementById('traj').dataset.curve > 10", timeout=60_000)  # elastica

        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True)
        assert (ARTIFACTS / "dashboard.png").stat().st_size > 10_000
        foreign = [u for u in requests if not (u.startswith(url) or u.startswith("data:")
                                               or u.startswith(url.replace("http", "ws")))]
        assert foreign == [], foreign  # no CDN: the page needs nothing from elsewhere
        assert errors == [], errors
    finally:
        page.close()


def test_without_the_token_the_page_says_so_and_nothing_moves(dashboard):
    browser, url, server = dashboard
    page = browser.new_page()
    try:
        page.goto(url + "/")
        page.evaluate("localStorage.removeItem('knitrig-token')")
        page.reload()
        page.wait_for_function("document.getElementById('conn').textContent === 'live'")
        page.fill("#token", "")
        assert server.owner.estopped is False
        page.click("#estop")
        page.wait_for_function("document.getElementById('banner').textContent.includes('token')")
        assert "missing bearer token" in page.locator("#banner").inner_text()
        assert server.owner.estopped is False  # the server refused it (401): nothing was stopped
    finally:
        page.close()


def test_the_buttons_follow_the_state_and_an_older_status_is_ignored(dashboard):
    """The buttons agree with the state shown beside them whichever message set it; a status snapshot that
    arrives after a newer one (the 2 s poll and a command's refresh crossing on a loaded host) is dropped.
    Before this, a late idle snapshot disabled Abort while a sample said 'running' (a CI failure of the test
    above)."""
    browser, url, server = dashboard
    page = browser.new_page()
    try:
        page.goto(f"{url}/#token={TOKEN}")
        page.wait_for_function("window.knitrig.status !== null && !window.knitrig.status.controller.busy"
                               " && window.knitrig.status.rig.setup_mode")
        # one evaluate, so that the page's own 2 s poll cannot land between a step and its check
        got = page.evaluate("""() => {
            const controls = () => ({state: document.getElementById('state').textContent,
                abort: !document.getElementById('abort').disabled, relax: !document.getElementById('relax').disabled,
                jog: !document.querySelector('[data-jog]').disabled});
            const out = {idle: controls()};
            setState('running', 1);  // as a sample or a transition sets it
            out.running = controls();
            // older by the server's count, though its clock reads later (a clock stepped back since): dropped
            const old = structuredClone(window.knitrig.status);
            old.status_seq -= 1; old.t_unix += 3600; old.controller.state = 'idle'; old.controller.busy = false;
            applyStatus(old);
            out.after_older = controls();
            const newer = structuredClone(window.knitrig.status);
            newer.status_seq += 1; newer.t_unix -= 3600; newer.controller.state = 'idle'; newer.controller.busy = false;
            applyStatus(newer);
            out.after_newer = controls();
            return out;
        }""")
        idle = {"state": "idle", "abort": False, "relax": True, "jog": True}
        running = {"state": "running", "abort": True, "relax": False, "jog": False}
        assert got["idle"] == {**idle, "state": got["idle"]["state"]}  # idle, or aborted by the test above
        assert got["idle"]["state"] in ("idle", "aborted", "done")
        assert got["running"] == running  # Abort acts and jogging stops at once, without waiting for a poll
        assert got["after_older"] == running  # an older idle snapshot does not undo it
        assert got["after_newer"] == idle  # a newer one applies
    finally:
        page.close()


def test_the_api_docs_render_offline(dashboard):
    browser, url, _ = dashboard
    page = browser.new_page()
    requests: list[str] = []
    page.on("request", lambda r: requests.append(r.url))
    try:
        page.goto(url + "/docs")
        page.wait_for_selector(".opblock-summary-path[data-path='/api/relax']", timeout=30_000)
        assert page.locator(".opblock").count() >= 8
        assert [u for u in requests if not (u.startswith(url) or u.startswith("data:"))] == []
    finally:
        page.close()


@pytest.mark.slow
def test_a_page_opened_mid_run_draws_the_run_so_far(dashboard):
    """Reloading the page mid-run keeps the run's plot: GET /api/history fills in what came before it opened."""
    import time

    import httpx

    browser, url, server = dashboard
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=url, timeout=30) as client:
        r = client.post("/api/relax", json={"start_mm": [215.0, 190.0]}, headers=headers)
        assert r.status_code == 202, r.text
        deadline = time.monotonic() + 60
        while client.get("/api/status").json()["controller"]["step"] < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        # hold the run, so that it is still under way however long the page takes to open (the elastic fabric
        # converges in ~10 steps: on a loaded host it finished before the page read its history)
        assert client.post("/api/hold", headers=headers).status_code == 200
        while client.get("/api/status").json()["controller"]["state"] != "holding" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert client.get("/api/status").json()["controller"]["state"] == "holding"
        opened = time.time()
        page = browser.new_page(viewport={"width": 1280, "height": 1100})
        try:
            page.goto(f"{url}/#token={TOKEN}")
            page.wait_for_function("window.knitrig.history !== null && window.knitrig.history.samples > 10",
                                   timeout=30_000)
            got = page.evaluate("({h: window.knitrig.history, first: window.knitrig.samples[0].t_unix,"
                                " traj: +document.getElementById('traj').dataset.points || 0})")
            page.wait_for_function("+document.getElementById('traj').dataset.points > 10", timeout=30_000)
        finally:
            page.close()
            assert client.post("/api/abort", headers=headers).status_code == 200
    assert got["h"]["run_id"] == server.owner.run_id or got["h"]["run_id"] == server.owner.last_run_id
    assert got["h"]["running"] is True
    assert got["first"] < opened - 0.5  # samples from before the page opened: the run's own start
