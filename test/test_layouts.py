"""The shipped layouts (``layouts/``): generated from the topic tables, well formed, the same plots in both tools.

Whether what they name exists in a real recording is checked on a flight in test_viz_flight.py.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from bpe_quadrotor_ros.analysis.layouts import FOXGLOVE_FILE, LAYOUT_DIR, PLOTJUGGLER_FILE, main, rendered
from bpe_quadrotor_ros.ros.formation_msgs import TERMS_FIELDS
from bpe_quadrotor_ros.ros.marker_scene import MARKERS_TOPIC

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
TERMS_PATH = re.compile(r"(/vehicle\d+/control/terms)[./](\w+)")


def foxglove() -> dict[str, Any]:
    return dict(json.loads((LAYOUT_DIR / FOXGLOVE_FILE).read_text()))


def plotjuggler() -> ET.Element:
    return ET.fromstring((LAYOUT_DIR / PLOTJUGGLER_FILE).read_text())


def foxglove_series(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Every plotted or state series of the Foxglove layout."""
    return [s for panel, cfg in doc["configById"].items() if panel.split("!")[0] in ("Plot", "StateTransitions")
            for s in cfg["paths"]]


def terms_refs(paths: list[str]) -> set[tuple[str, str]]:
    """(terms topic, field name) of every path naming a terms field."""
    return {(m.group(1), m.group(2)) for p in paths if (m := TERMS_PATH.fullmatch(p))}


def test_shipped_layouts_are_the_generated_ones() -> None:
    for name, text in rendered().items():
        assert (LAYOUT_DIR / name).read_text() == text, f"{name}: run python -m bpe_quadrotor_ros.analysis.layouts"
    assert main(["--check"]) == 0


def test_foxglove_layout_has_the_3d_markers_plots_and_states() -> None:
    doc = foxglove()
    assert set(doc) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    kinds = [p.split("!")[0] for p in doc["configById"]]
    assert kinds.count("3D") == 1 and kinds.count("Plot") >= 3 and "StateTransitions" in kinds
    three_d = next(cfg for p, cfg in doc["configById"].items() if p.startswith("3D!"))
    assert three_d["topics"] == {MARKERS_TOPIC: {"visible": True}} and three_d["followTf"] == "world"
    states = {cfg["topicPath"] for p, cfg in doc["configById"].items() if p.startswith("RawMessages!")}
    assert states == {f"/vehicle{k}/state" for k in (1, 2, 3)}

    def leaves(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(doc["layout"])) == sorted(doc["configById"])  # every panel placed once


def test_foxglove_labels_name_the_field_they_plot() -> None:
    series = foxglove_series(foxglove())
    assert series
    for s in series:
        m = TERMS_PATH.fullmatch(s["value"])
        assert m is not None, s["value"]
        k, name = re.fullmatch(r"v(\d+) (\w+)", s["label"]).groups()  # type: ignore[union-attr]
        assert m.group(1) == f"/vehicle{k}/control/terms" and m.group(2) == name and name in TERMS_FIELDS


def test_plotjuggler_layout_shows_the_same_terms_plots() -> None:
    root = plotjuggler()
    curves = [c.attrib["name"] for c in root.iter("curve")]
    fox = terms_refs([s["value"] for s in foxglove_series(foxglove())])
    assert terms_refs(curves) == fox
    tabs = [t.attrib["tab_name"] for t in root.iter("Tab")]
    assert tabs == ["errors", "collision", "phase", "motion capture"]
    for splitter in root.iter("DockSplitter"):
        sizes = [float(x) for x in splitter.attrib["sizes"].split(";")]
        assert len(sizes) == int(splitter.attrib["count"]) == len(list(splitter))
        assert abs(sum(sizes) - 1.0) < 1e-4
    plugin = next(p for p in root.iter("plugin") if p.attrib["ID"] == "ROS2 Topic Subscriber")
    selected = plugin.find("selected_topics")
    assert selected is not None
    topics = set(selected.attrib["value"].split(";"))
    assert {t for t, _ in fox} <= topics and MARKERS_TOPIC in topics


def test_flying_doc_says_where_the_layouts_are() -> None:
    text = (ROOT / "docs" / "flying.md").read_text()
    for name in (FOXGLOVE_FILE, PLOTJUGGLER_FILE):
        assert f"layouts/{name}" in text
    assert "share/bpe_quadrotor_ros/layouts" in text
