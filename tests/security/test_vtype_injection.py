"""Finding 1 of the hardening review: a persona's ``params`` keys reached SUMO's vType XML
unescaped, so any account could make SUMO write a file wherever the service can write.

Reproduced first against the service as it was (201 and ``x.txt`` written), these now check
that such a request is refused with 422 before any SUMO starts and that no file changes.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from service.sim.vtype import CAR_FOLLOW_MODELS, VTYPE_PARAMS, check_params, vtype_xml

INJECTION = 'tau="1.2"/><edgeData id="p" file="x.txt" period'


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        # The server's log grows, and SQLite's journal files change on reads; the database's
        # content is checked through the API instead.
        if p.is_file()
        and not p.name.startswith("service-")
        and not p.name.endswith(("-shm", "-wal"))
    }


def test_unknown_keys_are_refused() -> None:
    for key in (INJECTION, "file", "id", "carFollowModel", "color", "", 'tau"'):
        with pytest.raises(ValueError, match="unknown vType parameter"):
            check_params({key: 1.0})


@pytest.mark.parametrize(
    "params",
    [
        {"tau": -1},
        {"decel": 0},
        {"maxSpeed": 0},
        {"minGap": -10},
        {"tau": float("nan")},
        {"accel": float("inf")},
        {"accel": True},
        {"accel": "2"},
        {"stepping": 0.0},
        {"stepping": 100},
    ],
)
def test_values_are_typed_and_bounded(params: dict) -> None:
    with pytest.raises(ValueError, match="parameter"):
        check_params(params)


def test_aliases_resolve_and_every_listed_attribute_has_sane_bounds() -> None:
    assert check_params({"T": 1.2, "a": 1.5, "b": 2.0, "s0": 2.0, "v0": 30}) == {
        "tau": 1.2, "accel": 1.5, "decel": 2.0, "minGap": 2.0, "maxSpeed": 30.0,
    }  # fmt: skip
    for name, spec in VTYPE_PARAMS.items():
        assert name.isascii() and name.isalnum(), name
        assert spec.low <= spec.high, name
    assert "IDM" in CAR_FOLLOW_MODELS


def test_the_xml_writer_escapes_and_refuses_element_names() -> None:
    text = vtype_xml({"id": "ego", "color": '1,0,0"/><edgeData file="x.txt'})
    root = ET.fromstring(text)
    assert [child.tag for child in root] == ["vType"]  # one element, nothing injected
    assert root[0].get("color") == '1,0,0"/><edgeData file="x.txt'
    with pytest.raises(ValueError, match="attribute name"):
        vtype_xml({'tau="1"/><edgeData file="x.txt" period': 1.0})


@pytest.mark.sumo
def test_the_worker_refuses_the_payload_before_sumo_starts(tmp_path: Path, monkeypatch) -> None:
    from service.errors import InvalidInput
    from service.sim.worker import SessionProcess

    monkeypatch.chdir(tmp_path)
    with pytest.raises(InvalidInput, match="unknown vType parameter"):
        SessionProcess.start(
            "leader_replay", ego={"model": "IDM", "params": {INJECTION: 1.0}, "autopilot": True}
        )
    assert not (tmp_path / "x.txt").exists()


@pytest.mark.sumo
@pytest.mark.slow
def test_the_service_refuses_the_payload_and_no_file_changes(service) -> None:  # type: ignore[no-untyped-def]
    with service.client() as client:
        driver = client.create_driver("victim")
    before = _tree_digest(service.data_dir)
    headers = {"Authorization": f"Bearer {service.admin_key}"}
    import httpx

    with httpx.Client(base_url=service.url, headers=headers, timeout=60) as http:
        persona = http.post(
            f"/v1/drivers/{driver.id}/demonstrations/persona",
            json={"duration_s": 5, "params": {INJECTION: 1.0}},
        )
        assert persona.status_code == 422, persona.text
        assert persona.json()["error"] == "invalid_input"
        job = http.post(
            "/v1/jobs",
            json={"kind": "record", "driver_id": driver.id, "duration_s": 5,
                  "params": {INJECTION: 1.0}},
        )  # fmt: skip
        assert job.status_code == 422, job.text
        for bad in ({"tau": -1}, {"decel": 0}, {"maxSpeed": 0}, {"minGap": -10}):
            answer = http.post(
                f"/v1/drivers/{driver.id}/demonstrations/persona",
                json={"duration_s": 5, "params": bad},
            )
            assert answer.status_code == 422, (bad, answer.text)
            assert next(iter(bad)) in answer.text
        assert http.get("/v1/demonstrations").json()["count"] == 0
        assert http.get("/v1/jobs").json()["count"] == 0
    assert _tree_digest(service.data_dir) == before
    assert not list(Path.cwd().rglob("x.txt"))
