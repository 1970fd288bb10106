"""A run's replay bundle: the scenario's network, routes built from the run's FCD output, the
FCD itself and a ``.sumocfg`` that opens in ``sumo-gui`` (or ``sumo``) with no other file.

Every vehicle of the FCD becomes a ``<vehicle>`` that departs when it first appears, where
it appears (lane, position, speed), along the edges it drove; the controlled vehicles are
red. SUMO's own car-following then drives them, so the replay shows the run's traffic, not
the controllers' exact trajectories: those are the FCD (``fcd.xml``), which SUMO's
``tools/fcdReplay.py`` moves vehicle by vehicle. Pure Python (no libsumo): the API process
builds bundles.
"""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from typing import Any
from xml.sax.saxutils import quoteattr

from service.sim.scenarios import get_scenario

__all__ = ["BUNDLE_CONFIG", "bundle_zip", "routes_from_fcd"]

BUNDLE_CONFIG = "bundle.sumocfg"
CONTROLLED_COLOR = "1,0,0"


@dataclass
class _Trip:
    depart: float
    lane: str
    pos: float
    speed: float
    vtype: str
    edges: list[str] = field(default_factory=list)


def _trips(fcd: bytes) -> tuple[dict[str, _Trip], float, float]:
    """Each vehicle's first appearance and its edges, in one streaming pass."""
    trips: dict[str, _Trip] = {}
    begin = end = None
    time = 0.0
    for event, elem in ET.iterparse(io.BytesIO(fcd), events=("start", "end")):
        if event == "start":
            if elem.tag == "timestep":
                time = float(elem.get("time", "0"))
                begin = time if begin is None else begin
                end = time
            continue
        if elem.tag == "vehicle":
            vid, lane = str(elem.get("id")), str(elem.get("lane", ""))
            edge = lane.rsplit("_", 1)[0]
            trip = trips.get(vid)
            if trip is None:
                trip = trips[vid] = _Trip(
                    time,
                    lane,
                    float(elem.get("pos", "0")),
                    float(elem.get("speed", "0")),
                    str(elem.get("type", "")),
                )
            if lane and not edge.startswith(":") and (not trip.edges or trip.edges[-1] != edge):
                trip.edges.append(edge)
            elem.clear()
    return trips, begin or 0.0, end or 0.0


def _vtypes(info: Any) -> dict[str, str]:
    """The scenario's vType definitions (XML), by id: the replayed vehicles' types."""
    types: dict[str, str] = {}
    for path in [*info.route_files, *info.additional_files]:
        for vtype in ET.parse(path).getroot().iter("vType"):
            types.setdefault(str(vtype.get("id")), ET.tostring(vtype, encoding="unicode").strip())
    return types


def routes_from_fcd(fcd: bytes, info: Any, controlled: set[str]) -> tuple[str, float, float]:
    """(the routes file, the first and the last FCD time) of a run."""
    trips, begin, end = _trips(fcd)
    types = _vtypes(info)
    used = {trip.vtype for trip in trips.values() if trip.vtype in types}
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    lines += [f"    {types[name]}" for name in sorted(used)]
    order = sorted(trips.items(), key=lambda item: (item[1].depart, item[0]))
    for vid, trip in order:
        if not trip.edges:
            continue  # seen only on junctions: nothing to drive along
        on_junction = trip.lane.startswith(":")  # then it starts at its next edge
        attrs = {
            "id": vid,
            "depart": f"{trip.depart:.3f}",
            "departLane": "best" if on_junction else trip.lane.rsplit("_", 1)[-1],
            "departPos": "base" if on_junction else f"{max(trip.pos, 0.0):.3f}",
            "departSpeed": f"{max(trip.speed, 0.0):.3f}",
        }
        if trip.vtype in types:
            attrs["type"] = trip.vtype
        if vid in controlled:
            attrs["color"] = CONTROLLED_COLOR
        text = " ".join(f"{k}={quoteattr(v)}" for k, v in attrs.items())
        lines.append(f"    <vehicle {text}>")
        lines.append(f"        <route edges={quoteattr(' '.join(trip.edges))}/>")
        lines.append("    </vehicle>")
    lines.append("</routes>")
    return "\n".join(lines) + "\n", begin, end


def _config(begin: float, end: float, step_length: float) -> str:
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- A Persona run: sumo-gui -c {BUNDLE_CONFIG} (the FCD output is fcd.xml) -->
<configuration>
    <input>
        <net-file value="net.net.xml"/>
        <route-files value="routes.rou.xml"/>
    </input>
    <time>
        <begin value="{begin:g}"/>
        <end value="{end + step_length:g}"/>
        <step-length value="{step_length:g}"/>
    </time>
    <processing>
        <step-method.ballistic value="true"/>
        <!-- Vehicles start where the run had them, however close: the run's situation. -->
        <insertion-checks value="none"/>
        <ignore-route-errors value="true"/>
        <time-to-teleport value="-1"/>
        <collision.action value="warn"/>
    </processing>
    <report>
        <no-step-log value="true"/>
    </report>
</configuration>
"""


def bundle_zip(
    fcd: bytes, scenario: str, controlled: set[str], *, step_length: float, extra: dict[str, bytes]
) -> bytes:
    """The zip: ``bundle.sumocfg``, ``net.net.xml``, ``routes.rou.xml``, ``fcd.xml`` and
    ``extra`` files (e.g. the run's metrics), all at the top level."""
    info = get_scenario(scenario)
    routes, begin, end = routes_from_fcd(fcd, info, controlled)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(BUNDLE_CONFIG, _config(begin, end, step_length))
        archive.write(info.net_file, "net.net.xml")
        archive.writestr("routes.rou.xml", routes)
        archive.writestr("fcd.xml", fcd)
        for name, data in extra.items():
            archive.writestr(name, data)
    return buffer.getvalue()
