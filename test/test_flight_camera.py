"""A lockstep flight on camera bearings: ``config/paper_flight_camera.yaml`` on mock vehicles, real processes, DDS, UDP.

The camera file with its spawn points removed (every vehicle starts under its slot, facing its neighbours; the
paper's spawn row makes follower 3 pass beneath its leader, docs/cameras.md), flown ``DURATION`` s in lockstep
with ``--reference none``. Asserted: every mission ends with success; the followers flew on the cameras (bearing
topics recorded, the summary's ``cameras`` section with the collision term off) and kept their neighbours in view;
each follower's final error is below ``FINAL_BOUND_M``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import Allocator, finish_flight

from bpe_quadrotor_ros.config.paths import config_dir
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.fly_cli import child_environment

pytestmark = pytest.mark.flight

pytest.importorskip("rosgraph_msgs.msg")

DURATION = 10.0
FINAL_BOUND_M = 0.15
IN_VIEW_MIN = 0.9
FLIGHT_TIMEOUT_S = 400.0


def slots_config(path: Path) -> Path:
    """The camera experiment without spawn points, each follower facing the mean of its neighbours' slots."""
    src = config_dir() / "paper_flight_camera.yaml"
    data = yaml.safe_load(src.read_text())
    cfg = load_config(src)
    p0 = cfg.trajectory.sample(0.0)[0]
    row = {int(a.id): k for k, a in enumerate(cfg.agents)}
    for a in data["agents"]:
        a.pop("spawn", None)
        nb = a.get("neighbours") or []
        if nb:
            d = [p0[row[j]] - p0[row[a["id"]]] for j in nb]
            a["yaw_deg"] = math.degrees(math.atan2(sum(math.sin(math.atan2(v[1], v[0])) for v in d),
                                                   sum(math.cos(math.atan2(v[1], v[0])) for v in d)))
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _fly(config: Path, out: Path) -> tuple[int, str, dict[str, Any]]:
    with Allocator() as lease:
        cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", str(config), "--duration", str(DURATION),
               "--out", str(out), "--clock", "lockstep", "--domain-id", str(lease.domain()), "--port-offset",
               str(lease.port_offset(3)), "--no-plots", "--reference", "none"]
        fly = subprocess.Popen(cmd, env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, start_new_session=True)
        text, timed_out = finish_flight(fly, FLIGHT_TIMEOUT_S)
    if timed_out:
        pytest.fail(f"camera flight timed out after {FLIGHT_TIMEOUT_S} s:\n{text[-3000:]}")
    return fly.returncode, text, json.loads((out / "summary.json").read_text())


def test_formation_flies_on_camera_bearings(tmp_path: Path) -> None:
    rc, text, summary = _fly(slots_config(tmp_path / "camera_slots.yaml"), tmp_path / "run")
    assert rc == 0, text[-3000:]
    topics = summary["topics"]
    for edge in ("2/bearing/vehicle1", "3/bearing/vehicle1", "3/bearing/vehicle2"):
        assert topics.get(f"/vehicle{edge}", 0) > 20 * DURATION, (edge, topics)
    for k in (1, 2, 3):
        assert topics.get(f"/vehicle{k}/velocity", 0) > 0
    cams = summary["cameras"]
    assert cams["bearing_source"] == "topic" and cams["collision_term"].startswith("off")
    for edge, v in cams["edges"].items():
        assert v["in_view_fraction"] >= IN_VIEW_MIN, (edge, v)
        assert v["fresh_fraction"] == 1.0, (edge, v)
    for k, f in summary["followers"].items():
        assert f["final_position_error_m"] < FINAL_BOUND_M, (k, f)
