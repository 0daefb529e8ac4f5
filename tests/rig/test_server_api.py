"""The dashboard's REST API through httpx against a real uvicorn on 127.0.0.1: auth, runs, validation.

The run files are real HDF5 files written by :class:`knitrig.rig.runs.runfile.RunFile`.  This module's server has a
rig that cannot open (a port that is not there), so it also checks that the dashboard still serves the
runs and says why the rig is missing; the commands on the mock rig are in ``test_server_commands.py``.
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path

import h5py
import httpx
import pytest

from knitrig.rig.errors import TransportError
from knitrig.rig.profiles import load_profile
from knitrig.rig.runs.runfile import RunFile
from knitrig.rig.server.app import build_server
from knitrig.rig.server.harness import serve_in_thread

TOKEN = "t" * 32


def _unreachable_rig():
    raise TransportError("could not open port /dev/ttyKNITRIG-NOPE: no such device")


def _write_run(folder: Path, run_id: str, n: int, status: str) -> Path:
    rf = RunFile.create(folder, run_id=run_id, metadata={"protocol": "relaxation", "profile": {"name": "mock"}})
    t0 = time.monotonic()
    for i in range(n):
        rf.append_sample(t=t0 + 0.1 * i, step=i, state=2, phase=3, dx=0.2 - 1e-3 * i, dy=0.19, dx_set=0.2,
                         dy_set=0.19, Fx=1.0 / (i + 1), Fy=0.5, fx=0.02 / (i + 1), fy=0.01, f=0.03, seq=i)
    rf.append_transition(t0, "idle", "armed", "relaxation armed")
    rf.close(status, "test run", converged=status == "converged", steps=n)
    return rf.path


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    _write_run(runs, "run-20260101T000000Z-aaaaaa", 5, "converged")
    _write_run(runs, "run-20260102T000000Z-bbbbbb", 3, "aborted")
    (runs.parent / "secret.h5").write_bytes(b"not for the web")
    server = build_server(load_profile("mock-elastic"), runs, token=TOKEN, open_rig=_unreachable_rig)
    try:
        with serve_in_thread(server.app) as url:
            with httpx.Client(base_url=url, timeout=10.0) as client:
                yield client, server
    finally:
        server.close()


def auth(token: str = TOKEN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_status_says_why_the_rig_is_missing(served):
    client, _ = served
    r = client.get("/api/status")
    assert r.status_code == 200
    body = r.json()
    assert body["rig"]["connected"] is False
    assert "/dev/ttyKNITRIG-NOPE" in body["rig"]["error"]
    assert body["controller"]["state"] == "idle"
    assert body["force"]["f_min_mN"] == 8.0


def test_status_snapshots_are_numbered_by_the_server_not_by_its_clock(served):
    """The page orders status snapshots by (server_id, status_seq); t_unix is only for another server's."""
    client, server = served
    first, second = (client.get("/api/status").json() for _ in range(2))
    assert first["server_id"] == second["server_id"] == server.owner.server_id
    assert second["status_seq"] > first["status_seq"]


def test_runs_listed_newest_first_with_download_links(served):
    client, _ = served
    runs = client.get("/api/runs").json()["runs"]
    assert [r["id"] for r in runs] == ["run-20260102T000000Z-bbbbbb", "run-20260101T000000Z-aaaaaa"]
    assert [r["exit_status"] for r in runs] == ["aborted", "converged"]
    assert runs[1]["samples"] == 5
    assert runs[1]["hdf5_url"] == "/api/runs/run-20260101T000000Z-aaaaaa/hdf5"
    assert "path" not in runs[0]


def test_run_record_has_metadata_samples_and_transitions(served):
    client, _ = served
    body = client.get("/api/runs/run-20260101T000000Z-aaaaaa").json()
    assert body["metadata"]["protocol"] == "relaxation"
    assert body["metadata"]["profile"] == {"name": "mock"}
    assert body["samples"]["step"] == [0, 1, 2, 3, 4]
    assert body["samples"]["Fx"][1] == pytest.approx(0.5)
    assert body["units"]["dx"] == "m"
    assert body["transitions"][0]["to"] == "armed"
    assert body["summary"]["exit_status"] == "converged"


def test_hdf5_download_is_the_run_file(served, tmp_path):
    client, server = served
    r = client.get("/api/runs/run-20260101T000000Z-aaaaaa/hdf5")
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/x-hdf5"
    assert r.content == (server.runs_dir / "run-20260101T000000Z-aaaaaa.h5").read_bytes()
    (tmp_path / "x.h5").write_bytes(r.content)
    with h5py.File(tmp_path / "x.h5", "r") as h5:
        assert h5["samples"].shape == (5,)


def test_csv_download_has_every_sample_with_units(served):
    client, _ = served
    r = client.get("/api/runs/run-20260102T000000Z-bbbbbb/csv")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0][0] == "t [s since start]"
    assert len(rows) == 1 + 3
    assert float(rows[2][rows[0].index("Fx [N]")]) == pytest.approx(0.5)


@pytest.mark.parametrize("bad", ["..%2Fsecret", "%2E%2E", "run-1.h5", "a%00b", "..", "-x", "a" * 200,
                                 "..%2F..%2Fetc%2Fpasswd"])
def test_run_ids_cannot_leave_the_runs_folder(served, bad):
    client, _ = served
    for suffix in ("", "/hdf5", "/csv"):
        r = client.get(f"/api/runs/{bad}{suffix}")
        assert r.status_code in (404, 422), (bad, suffix, r.status_code)
        assert b"not for the web" not in r.content


def test_unknown_run_is_404_naming_it(served):
    client, _ = served
    r = client.get("/api/runs/run-20990101T000000Z-cccccc")
    assert r.status_code == 404
    assert "run-20990101T000000Z-cccccc" in r.json()["detail"]


@pytest.mark.parametrize("path", ["/api/relax", "/api/abort", "/api/estop", "/api/jog", "/api/tare", "/api/home",
                                  "/api/hold", "/api/resume"])
def test_every_post_needs_the_token(served, path):
    client, _ = served
    assert client.post(path, json={}).status_code == 401
    r = client.post(path, json={}, headers=auth("wrong-token-wrong-token"))
    assert r.status_code == 401
    assert r.headers["www-authenticate"] == "Bearer"
    assert client.post(path, json={}, headers={"Authorization": f"Basic {TOKEN}"}).status_code == 401


def test_malformed_bodies_get_422_with_field_and_reason(served):
    client, _ = served
    r = client.post("/api/relax", json={"start_mm": [210.0], "f_min_mN": 8}, headers=auth())
    assert r.status_code == 422
    fields = {e["field"] for e in r.json()["errors"]}
    assert "start_mm" in fields or "start_mm.1" in fields
    r = client.post("/api/relax", json={"f_min_mN": -1}, headers=auth())
    assert r.status_code == 422
    assert r.json()["errors"][0]["field"] == "f_min_mN"
    assert "greater than 0" in r.json()["errors"][0]["reason"]
    r = client.post("/api/jog", json={"ddx_mm": "far"}, headers=auth())
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "ddx_mm"
    r = client.post("/api/jog", json={"ddx_mm": 1, "speed": 3}, headers=auth())
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "speed"
    r = client.post("/api/tare", content=b"{not json", headers={**auth(), "Content-Type": "application/json"})
    assert r.status_code == 422


def test_start_outside_the_travel_limits_is_422_naming_the_axis(served):
    client, _ = served
    r = client.post("/api/relax", json={"start_mm": [210.0, 999.0]}, headers=auth())
    assert r.status_code == 422
    err = r.json()["errors"][0]
    assert err["field"] == "start_mm.1"
    assert "[100.0, 300.0]" in err["reason"]


def test_commands_without_a_rig_are_refused_but_estop_is_accepted(served):
    client, _ = served
    r = client.post("/api/relax", json={}, headers=auth())
    assert r.status_code == 409
    assert "not connected" in r.json()["detail"]
    for _ in range(2):  # idempotent
        r = client.post("/api/estop", headers=auth())
        assert r.status_code == 200
        assert r.json()["estopped"] is True
    assert client.get("/api/status").json()["rig"]["estopped"] is True


def test_openapi_and_page_are_served(served):
    client, _ = served
    schema = client.get("/openapi.json").json()
    for path in ("/api/status", "/api/runs", "/api/runs/{run_id}", "/api/relax", "/api/abort", "/api/estop",
                 "/api/jog", "/api/tare"):
        assert path in schema["paths"], path
    assert client.get("/docs").status_code == 200
    page = client.get("/")
    assert page.status_code == 200 and "<canvas" in page.text


def test_a_request_for_another_host_name_is_refused(served):
    client, _ = served  # a DNS-rebinding page addresses 127.0.0.1 under its own name
    assert client.get("/api/status", headers={"Host": "evil.example:8000"}).status_code == 400
    assert client.get("/api/status", headers={"Host": "localhost"}).status_code == 200
