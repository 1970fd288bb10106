"""The plots of a run (``POST /v1/runs``): the figure functions and the FCD reading behind
them, on synthetic data (no SUMO is started; the scenarios' network files are read)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from service import plots
from service.sim.fcd import fcd_plot_data, route_axis, run_plots, vehicle_lengths
from service.sim.scenarios import get_scenario

PNG = b"\x89PNG\r\n\x1a\n"


def is_png(image: bytes, min_size: int = 5000) -> bool:
    return image.startswith(PNG) and len(image) > min_size


@pytest.mark.slow
def test_space_time_is_a_png() -> None:
    rng = np.random.default_rng(0)
    t = np.repeat(np.arange(100) * 0.5, 10)
    vehicle = [f"v{i}" for i in range(10)] * 100
    position = (np.tile(np.arange(10) * 26.0, 100) + 5.0 * t) % 260.0
    speed = rng.uniform(0, 10, t.size)
    controlled = [v in {"v0", "v1"} for v in vehicle]
    image = plots.run_space_time(
        t, position, speed, vehicle, controlled, title="ring", length_m=260.0, ring=True
    )
    assert is_png(image)
    # Not on a ring, nobody controlled: still a figure.
    assert is_png(plots.run_space_time(t, position, speed, vehicle, [False] * t.size, title="x"))


def test_space_time_without_samples_is_an_empty_figure_and_bad_input_raises() -> None:
    assert is_png(plots.run_space_time([], [], [], [], [], title="empty"), 2000)
    # Non-finite samples are dropped (here: all of them).
    nan = [math.nan, math.nan]
    assert is_png(plots.run_space_time([0, 1], nan, [1, 1], ["a", "a"], [1, 1], title="x"), 2000)
    with pytest.raises(ValueError, match="one entry per sample"):
        plots.run_space_time([0.0, 1.0], [0.0], [1.0, 1.0], ["a", "a"], [True, True], title="x")


@pytest.mark.slow
def test_distributions_is_a_png() -> None:
    rng = np.random.default_rng(1)
    groups = {
        "controlled": {
            "speed": rng.uniform(0, 10, 300),
            "time_headway": rng.uniform(1, 3, 300),
            "ttc": rng.lognormal(2, 1, 100),
        },
        "SUMO-driven": {
            "speed": rng.uniform(0, 12, 3000),
            "time_headway": [*rng.uniform(0.5, 4, 3000), math.inf],
            "ttc": [0.01, *rng.lognormal(2, 1.5, 1000), 1e6],
        },
    }
    assert is_png(plots.run_distributions(groups, title="x"))


@pytest.mark.slow
def test_distributions_of_empty_groups_is_an_empty_figure() -> None:
    assert is_png(plots.run_distributions({}, title="nothing"), 2000)
    groups = {"controlled": {}, "SUMO-driven": {"speed": [3.0, 4.0], "ttc": []}}
    assert is_png(plots.run_distributions(groups, title="sparse"), 2000)


def test_route_axis_of_the_scenarios() -> None:
    ring = route_axis(get_scenario("ring_road"))
    assert ring.ring and ring.route == ("e0", "e1", "e2", "e3")
    assert 255.0 < ring.length_m < 265.0  # the ring is ~260 m
    assert ring.offsets["e0"] == 0.0 and 0 < ring.offsets["e1"] < ring.offsets["e2"]
    # A junction lane sits right after the edge it leaves.
    assert ring.position(":n1_0_0", 0.1) == pytest.approx(ring.offsets["e0"] + 64.75 + 0.1)
    assert math.isnan(ring.position("nowhere_0", 1.0))

    highway = route_axis(get_scenario("highway_straight"))
    assert not highway.ring and highway.length_m == pytest.approx(5000.0, abs=1.0)
    assert highway.position("h1_2", 10.0) == pytest.approx(highway.offsets["h1"] + 10.0)
    # The merge's mainline joins the ego route (ramp -> acc) straight ahead: upstream of acc.
    merge = route_axis(get_scenario("highway_merge"))
    assert merge.offsets["main_in"] < merge.offsets["acc"]
    # The arterial's cross streets are not on its axis.
    urban = route_axis(get_scenario("urban_arterial"))
    assert math.isnan(urban.position("S1_J1_0", 5.0))


def write_fcd(
    path: Path,
    steps: list[tuple[float, list[tuple[str, str, float, float]]]],
    vtype: str = "ring_car",
) -> None:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<!-- a comment -->", "<fcd-export>"]
    for time, vehicles in steps:
        lines.append(f'    <timestep time="{time:.2f}">')
        for vid, lane, pos, speed in vehicles:
            lines.append(
                f'        <vehicle id="{vid}" x="0" y="0" angle="0" type="{vtype}" '
                f'speed="{speed}" pos="{pos}" lane="{lane}" slope="0"/>'
            )
        lines.append("    </timestep>")
    lines.append("</fcd-export>")
    path.write_text("\n".join(lines) + "\n")


def test_fcd_plot_data_on_the_ring(tmp_path: Path) -> None:
    info = get_scenario("ring_road")
    axis = route_axis(info)
    lengths = vehicle_lengths(info)
    assert lengths["ring_car"] == 4.5
    fcd = tmp_path / "fcd.xml"
    # a (controlled from t=1) 10 m behind b on e0; c on e3 near the end, closing in on a
    # across the ring's seam.
    step = [("a", "e0_0", 20.0, 6.0), ("b", "e0_0", 30.0, 4.0), ("c", "e3_0", 60.0, 8.0)]
    write_fcd(fcd, [(0.0, step), (0.5, step), (1.0, step), (1.5, [])])
    data = fcd_plot_data(str(fcd), axis, lengths, {"a": 1.0})
    assert data["frames"] == 4
    st = data["space_time"]
    assert len(st["t"]) == 9 and st["controlled"].count(True) == 1
    assert st["position"][2] == pytest.approx(axis.offsets["e3"] + 60.0)
    ctl, sumo = data["groups"]["controlled"], data["groups"]["SUMO-driven"]
    assert ctl["speed"] == [6.0] and len(sumo["speed"]) == 8
    # a follows b: gap 10 - 4.5 = 5.5 m, headway 5.5 / 6, TTC 5.5 / 2.
    assert ctl["time_headway"] == [pytest.approx(5.5 / 6.0)]
    assert ctl["ttc"] == [pytest.approx(5.5 / 2.0)]
    # c follows a across the ring's seam; b follows c (220 m ahead, within the look-ahead).
    gap_c = axis.length_m - (axis.offsets["e3"] + 60.0) + 20.0 - 4.5
    gap_b = axis.offsets["e3"] + 60.0 - 4.5 - 30.0
    assert pytest.approx(gap_c / 8.0) in sumo["time_headway"]
    assert pytest.approx(gap_c / 2.0) in sumo["ttc"]
    assert pytest.approx(gap_b / 4.0) in sumo["time_headway"]
    # Headways: a, b, c at t = 0 and 0.5, b and c at t = 1; TTCs: only a and c are closing.
    assert len(sumo["time_headway"]) == 8 and len(sumo["ttc"]) == 5
    # Thinning: at most one timestep per second.
    thin = fcd_plot_data(str(fcd), axis, lengths, {"a": 1.0}, min_interval_s=1.0)
    assert thin["frames"] == 2 and sorted(set(thin["space_time"]["t"])) == [0.0, 1.0]


def test_fcd_plot_data_on_an_open_road(tmp_path: Path) -> None:
    """Leaders on the same lane index across edges, none beyond 250 m or on another lane;
    a vehicle type the scenario does not define counts as 5 m long."""
    axis = route_axis(get_scenario("highway_straight"))
    fcd = tmp_path / "fcd.xml"
    vehicles = [
        ("far", "h0_0", 100.0, 30.0),  # the next on its lane is 300 m ahead
        ("ahead", "h0_0", 400.0, 30.0),  # the first of its lane within 250 m: nobody
        ("alone", "h0_1", 110.0, 30.0),  # alone on lane 1
        ("front", "h1_0", 10.0, 20.0),
        ("behind", "h0_0", 2450.0, 30.0),  # follows "front" across h0 -> h1
    ]
    write_fcd(fcd, [(60.0, vehicles)], vtype="unknown")
    data = fcd_plot_data(str(fcd), axis, {}, {})
    sumo = data["groups"]["SUMO-driven"]
    gap = axis.offsets["h1"] + 10.0 - 5.0 - 2450.0
    assert len(sumo["speed"]) == 5
    assert sumo["time_headway"] == [pytest.approx(gap / 30.0)]
    assert sumo["ttc"] == [pytest.approx(gap / 10.0)]
    assert data["groups"]["controlled"]["speed"] == []


@pytest.mark.slow
def test_run_plots_from_an_fcd_file(tmp_path: Path) -> None:
    fcd = tmp_path / "fcd.xml"
    steps = []
    for k in range(60):
        t = k * 0.5
        steps.append(
            (
                t,
                [
                    (f"ring{i:02d}", f"e{(i // 4) % 4}_0", (i % 4) * 15.0 + 1.0, 3.0 + (k % 5))
                    for i in range(16)
                ],
            )
        )
    write_fcd(fcd, steps)
    metrics = {"warmup_s": 0.0, "step_length": 0.5, "duration_s": 30.0, "seed": 3}
    vehicles = [{"id": "ring00", "controlled_from_s": 0.0}]
    figures = run_plots(str(fcd), "ring_road", metrics, vehicles)
    assert set(figures) == {"space_time.png", "distributions.png"}
    assert all(is_png(image) for image in figures.values())


def test_several_controllers_are_one_group_each(tmp_path: Path) -> None:
    info = get_scenario("ring_road")
    fcd = tmp_path / "fcd.xml"
    step = [("a", "e0_0", 20.0, 6.0), ("b", "e0_0", 30.0, 4.0), ("c", "e3_0", 60.0, 8.0)]
    write_fcd(fcd, [(0.0, step), (0.5, step)])
    data = fcd_plot_data(
        str(fcd),
        route_axis(info),
        vehicle_lengths(info),
        {"a": 0.0, "b": 0.0},
        group_of={"a": "ctl_one", "b": "ctl_two"},
    )
    assert list(data["groups"]) == ["ctl_one", "ctl_two", "SUMO-driven"]
    speeds = {name: group["speed"] for name, group in data["groups"].items()}
    assert speeds == {"ctl_one": [6.0, 6.0], "ctl_two": [4.0, 4.0], "SUMO-driven": [8.0, 8.0]}
    assert data["groups"]["ctl_one"]["time_headway"] == [pytest.approx(5.5 / 6.0)] * 2
    # run_plots splits by controller only when the run has several distinct ones.
    metrics = {"warmup_s": 0.0, "step_length": 0.5, "duration_s": 1.0, "seed": 0}
    vehicles = [{"id": "a", "controller": 0}, {"id": "b", "controller": 1}]
    figures = run_plots(str(fcd), "ring_road", metrics, vehicles, ["ctl_one", "ctl_two"])
    assert is_png(figures["distributions.png"])
