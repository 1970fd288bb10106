"""Lane geometry for drawing scenarios: parsed from the .net.xml, no SUMO loaded."""

from __future__ import annotations

import math

from service.sim.scenarios import get_scenario, net_geometry
from tests.conftest import ADMIN_KEY


def test_ring_road_lanes_form_a_ring() -> None:
    geometry = net_geometry(get_scenario("ring_road"))
    points = [p for lane in geometry.lanes if not lane["internal"] for p in lane["shape"]]
    radii = [math.hypot(x, y) for x, y in points]
    # A ring of ~260 m has a radius of ~41 m; a straight strip would spread far wider.
    assert min(radii) > 40 and max(radii) < 43
    assert {lane["edge"] for lane in geometry.lanes if not lane["internal"]} == {
        "e0",
        "e1",
        "e2",
        "e3",
    }
    assert not geometry.truncated


def test_highway_has_three_lanes_per_edge() -> None:
    geometry = net_geometry(get_scenario("highway_straight"))
    indexes = {lane["index"] for lane in geometry.lanes if not lane["internal"]}
    assert indexes == {0, 1, 2}
    assert geometry.boundary[2] - geometry.boundary[0] > 4000


def test_route_answers_geometry(app_client) -> None:  # type: ignore[no-untyped-def]
    headers = {"Authorization": f"Bearer {ADMIN_KEY}"}
    body = app_client.get("/v1/scenarios/ring_road", headers=headers).json()
    assert body["name"] == "ring_road"
    assert len(body["geometry"]["lanes"]) >= 4
    assert all(len(lane["shape"]) >= 2 for lane in body["geometry"]["lanes"])
    listing = app_client.get("/v1/scenarios", headers=headers).json()
    assert "geometry" not in listing["data"][0]
