"""The shipped Foxglove and PlotJuggler layouts (``layouts/``), generated from the topic tables, never by hand.

Both show one experiment's vehicles (``paper_flight``: 1 leader, followers 2 and 3): the errors and the collision
terms from ``/vehicle{k}/control/terms`` (bpe_quadrotor_interfaces/ControlTerms: a field by its name, one of
``ros.formation_msgs.TERMS_FIELDS``), the mission phase of every vehicle,
and the motion capture. The Foxglove layout adds a 3D panel with ``/formation/markers`` in the ``world`` frame and
each vehicle's state message.

Formats: Foxglove's layout file (``configById`` of panels keyed ``<Type>!<id>``, a ``layout`` tree of splits,
``globalVariables``, ``userNodes``, ``playbackConfig``: what Foxglove's "Import from file" reads); PlotJuggler's
layout XML (``tabbed_widget`` of ``Tab`` > ``Container`` > ``DockSplitter`` > ``DockArea`` > ``plot`` > ``curve``
named ``/topic/field``, and the ``Plugins`` section naming the topics).

    python -m bpe_quadrotor_ros.analysis.layouts            rewrite layouts/ (from the shipped paper_flight)
    python -m bpe_quadrotor_ros.analysis.layouts --check    exit 1 if layouts/ is out of date
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.ros.formation_msgs import TERMS_FIELDS
from bpe_quadrotor_ros.ros.marker_scene import MARKERS_TOPIC, PALETTE, WORLD_FRAME
from bpe_quadrotor_ros.supervision.mission import PHASE_CODES

ROOT = Path(__file__).resolve().parents[2]
LAYOUT_DIR = ROOT / "layouts"
FOXGLOVE_FILE = "foxglove_formation.json"
PLOTJUGGLER_FILE = "plotjuggler_formation.xml"
CONFIG = "paper_flight"
TERMS = "/vehicle{k}/control/terms"
STATE = "/vehicle{k}/state"
POSE = "/vehicle{k}/mocap/pose"
TWIST = "/vehicle{k}/mocap/twist"
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Series:
    """One plotted terms field: vehicle ``k``'s field ``name`` (an entry of ``TERMS_FIELDS``)."""

    k: int
    name: str

    def __post_init__(self) -> None:
        if self.name not in TERMS_FIELDS:
            raise ValueError(f"{self.name!r} is not a ControlTerms field")

    @property
    def label(self) -> str:
        """``v<k> <name>``: the series' name in the plot's legend."""
        return f"v{self.k} {self.name}"


@dataclass(frozen=True)
class PlotSpec:
    """A plot of terms fields: its id, title (with units and frame) and series."""

    id: str
    title: str
    series: tuple[Series, ...]


def plots(config: FormationConfig) -> tuple[PlotSpec, ...]:
    """The plots both layouts show, for the vehicles of ``config``."""
    ids = [int(a.id) for a in config.agents]
    followers = [int(a.id) for a in config.agents if a.role == "follower"]

    def vec(prefix: str, who: Sequence[int]) -> tuple[Series, ...]:
        return tuple(Series(k, f"{prefix}_{a}") for k in who for a in AXES)

    return (
        PlotSpec("position_error", "position error e_p = p - p* [m, NED]", vec("e_p", ids)),
        PlotSpec("velocity_error", "velocity error e_v = v - v* [m/s, NED]", vec("e_v", ids)),
        PlotSpec("collision_term", "collision term u_c [m/s^2, NED]", vec("u_c", followers)),
        PlotSpec("min_distance", "smallest neighbour distance [m] (the term acts below r + eps1)",
                 tuple(Series(k, "min_distance") for k in followers)),
        PlotSpec("phase", "mission phase (" + ", ".join(f"{c} {p.value}" for p, c in PHASE_CODES.items()) + ")",
                 tuple(Series(k, "phase") for k in ids)),
    )


def _hex(k: int, j: int = 0) -> str:
    r, g, b = PALETTE[(k + 3 * j) % len(PALETTE)]
    return f"#{round(r * 255):02x}{round(g * 255):02x}{round(b * 255):02x}"


def _foxglove_path(s: Series) -> str:
    return f"{TERMS.format(k=s.k)}.{s.name}"


def _split(items: Sequence[Any], direction: str) -> Any:
    """A balanced tree of equal splits over ``items`` (Foxglove's mosaic layout)."""
    if len(items) == 1:
        return items[0]
    half = len(items) // 2
    return {"first": _split(items[:half], direction), "second": _split(items[half:], direction),
            "direction": direction, "splitPercentage": round(100.0 * half / len(items), 3)}


def foxglove_layout(config: FormationConfig) -> dict[str, Any]:
    """The Foxglove layout of ``config``'s vehicles (a JSON object)."""
    ids = [int(a.id) for a in config.agents]
    panels: dict[str, Any] = {
        "3D!formation": {
            "followTf": WORLD_FRAME,
            "followMode": "follow-none",
            "cameraState": {"distance": 9.0, "perspective": True, "phi": 55.0, "thetaOffset": -30.0,
                            "target": [0.0, 0.0, 1.0], "targetOffset": [0.0, 0.0, 0.0],
                            "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0, "near": 0.05, "far": 500.0},
            "scene": {"enableStats": False},
            "transforms": {},
            "topics": {MARKERS_TOPIC: {"visible": True}},
            "layers": {"grid": {"visible": True, "layerId": "foxglove.Grid", "instanceId": "grid",
                                "frameId": WORLD_FRAME, "size": 10, "divisions": 20, "lineWidth": 1,
                                "color": "#248eff80", "position": [0, 0, 0], "rotation": [0, 0, 0]}},
        },
    }
    for p in plots(config):
        series = [{"value": _foxglove_path(s), "label": s.label, "enabled": True, "timestampMethod": "receiveTime",
                   "color": _hex(s.k, AXES.index(s.name[-1]) if s.name[-2:] in ("_x", "_y", "_z") else 0)}
                  for s in p.series]
        if p.id == "phase":
            states = [{"value": str(c), "label": ph.value} for ph, c in PHASE_CODES.items()]
            panels["StateTransitions!phase"] = {
                "title": p.title, "isSynced": True, "showPoints": False,
                "paths": [{**s, "customStates": {"type": "discrete", "states": states}} for s in series],
            }
        else:
            panels[f"Plot!{p.id}"] = {
                "title": p.title, "paths": series, "showLegend": True, "legendDisplay": "floating",
                "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True, "xAxisVal": "timestamp",
            }
    for k in ids:
        panels[f"RawMessages!state{k}"] = {"topicPath": f"{STATE.format(k=k)}", "diffEnabled": False,
                                           "expansion": "all", "fontSize": 11}
    plot_ids = [f"Plot!{p.id}" for p in plots(config) if p.id != "phase"]
    right = _split([_split(plot_ids, "column"),
                    {"first": "StateTransitions!phase", "second": _split([f"RawMessages!state{k}" for k in ids],
                                                                          "row"),
                     "direction": "column", "splitPercentage": 40.0}], "column")
    return {
        "configById": panels,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"first": "3D!formation", "second": right, "direction": "row", "splitPercentage": 45.0},
    }


def _pj_curve(name: str, color: str) -> str:
    return f"<curve name={quoteattr(name)} color={quoteattr(color)}/>"


def _pj_area(title: str, curves: Sequence[str], mode: str = "TimeSeries") -> list[str]:
    return [f"<DockArea name={quoteattr(title)}>",
            f" <plot style=\"Lines\" mode=\"{mode}\" flip_x=\"false\" flip_y=\"false\">",
            "  <range left=\"0\" right=\"1\" top=\"1\" bottom=\"-1\"/>", "  <limitY/>",
            *(f"  {c}" for c in curves), " </plot>", "</DockArea>"]


def _pj_tab(name: str, areas: Sequence[list[str]]) -> list[str]:
    sizes = ";".join(f"{1.0 / len(areas):.6f}" for _ in areas)
    body = [f" {line}" for area in areas for line in area]
    return [f"<Tab tab_name={quoteattr(name)} containers=\"1\">", " <Container>",
            f"  <DockSplitter orientation=\"-\" count=\"{len(areas)}\" sizes=\"{sizes}\">",
            *(f"  {line}" for line in body), "  </DockSplitter>", " </Container>", "</Tab>"]


def plotjuggler_layout(config: FormationConfig) -> str:
    """The PlotJuggler layout of ``config``'s vehicles (XML text)."""
    ids = [int(a.id) for a in config.agents]
    by_id = {p.id: p for p in plots(config)}

    def area(plot_id: str) -> list[str]:
        p = by_id[plot_id]
        return _pj_area(p.title, [_pj_curve(f"{TERMS.format(k=s.k)}/{s.name}",
                                            _hex(s.k, AXES.index(s.name[-1]) if s.name[-2:] in ("_x", "_y", "_z")
                                                 else 0)) for s in p.series])

    xy = [f"<curve name={quoteattr(POSE.format(k=k) + '/pose/position/[x;y]')} color={quoteattr(_hex(k))} "
          f"curve_x={quoteattr(POSE.format(k=k) + '/pose/position/x')} "
          f"curve_y={quoteattr(POSE.format(k=k) + '/pose/position/y')}/>" for k in ids]
    altitude = [_pj_curve(POSE.format(k=k) + "/pose/position/z", _hex(k)) for k in ids]
    tabs = [
        _pj_tab("errors", [area("position_error"), area("velocity_error")]),
        _pj_tab("collision", [area("collision_term"), area("min_distance")]),
        _pj_tab("phase", [area("phase")]),
        _pj_tab("motion capture", [_pj_area("paths from above: x east, y north [m, world ENU]", xy, "XYPlot"),
                                   _pj_area("altitude z up [m, world ENU]", altitude)]),
    ]
    topics = sorted({TERMS.format(k=k) for k in ids} | {POSE.format(k=k) for k in ids}
                    | {TWIST.format(k=k) for k in ids} | {STATE.format(k=k) for k in ids} | {MARKERS_TOPIC})
    settings = ["<use_header_stamp value=\"false\"/>", "<discard_large_arrays value=\"true\"/>",
                "<max_array_size value=\"500\"/>", "<boolean_strings_to_number value=\"true\"/>",
                "<remove_suffix_from_strings value=\"true\"/>",
                f"<selected_topics value={quoteattr(';'.join(topics))}/>"]
    lines = [
        "<?xml version='1.0' encoding='UTF-8'?>",
        "<root>",
        " <tabbed_widget parent=\"main_window\" name=\"Main Window\">",
        *(f"  {line}" for tab in tabs for line in tab),
        "  <currentTabIndex index=\"0\"/>",
        " </tabbed_widget>",
        " <use_relative_time_offset enabled=\"1\"/>",
        " <Plugins>",
        "  <plugin ID=\"DataLoad MCAP\"/>",
        "  <plugin ID=\"ROS2 Topic Subscriber\">",
        *(f"   {s}" for s in settings),
        "  </plugin>",
        " </Plugins>",
        " <customMathEquations/>",
        " <snippets/>",
        "</root>",
    ]
    return "\n".join(lines) + "\n"


def rendered(config: FormationConfig | None = None) -> dict[str, str]:
    """File name -> text of every shipped layout (default: the shipped ``paper_flight``)."""
    config = config or load_config(resolve_config(CONFIG))
    return {FOXGLOVE_FILE: json.dumps(foxglove_layout(config), indent=2) + "\n",
            PLOTJUGGLER_FILE: plotjuggler_layout(config)}


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrite ``layouts/`` (or, with ``--check``, exit 1 if it is out of date)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 if a file differs")
    args = parser.parse_args(argv)
    stale = []
    for name, text in rendered().items():
        path = LAYOUT_DIR / name
        if path.is_file() and path.read_text() == text:
            continue
        stale.append(name)
        if not args.check:
            LAYOUT_DIR.mkdir(exist_ok=True)
            path.write_text(text)
    if args.check and stale:
        print(f"layouts: out of date: {', '.join(stale)} (python -m bpe_quadrotor_ros.analysis.layouts)",
              file=sys.stderr)
        return 1
    print("layouts: " + (f"wrote {', '.join(stale)}" if stale else "up to date"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
