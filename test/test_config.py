"""The experiment YAML loader: every validation rule names the file, the key path and the reason."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest

from bpe_quadrotor_ros.config.checks import gain_condition_warnings, validate_gains
from bpe_quadrotor_ros.config.parse import parse_config
from bpe_quadrotor_ros.config.paths import config_dir, resolve_config
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.params import Gains
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve, LinearThrustCurve, QuadraticThrustCurve
from bpe_quadrotor_ros.errors import ConfigError, TopologyError

pytestmark = pytest.mark.unit

SRC = "test.yaml"

BASE: dict[str, Any] = {
    "name": "unit",
    "defaults": {
        "gains": {"kp": 5.5, "kd": 5.2, "n": 5.0, "ko": 0.4, "k_yaw": 1.0},
        "vehicle": {
            "mass": 0.41,
            "thrust_curve": {"type": "arctan", "a": 12.38808, "b": 0.0143, "c": -0.5449, "d": 6.22994},
        },
    },
    "agents": [
        {"id": 1, "role": "leader", "gains": {"kp": 2.0, "kd": 3.0}},
        {"id": 2, "role": "follower", "neighbours": [1]},
        {"id": 3, "role": "follower", "neighbours": [1, 2]},
    ],
    "collision": {"r": 0.1, "eps1": 0.5, "eps2": 0.1},
    "safety": {"geofence_min": [-2.0, -3.0, -2.6], "geofence_max": [2.0, 3.0, 0.5]},
    "mission": {"duration_s": 130.0},
    "trajectory": {"scenario": "paper_flight"},
}


def cfg(**changes: Any) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    data.update(changes)
    return data


def with_agents(*agents: dict[str, Any], trajectory: dict[str, Any] | None = None) -> dict[str, Any]:
    n = len(agents)
    traj = trajectory or {"agents": {i: {"type": "static", "point": [float(i), 0.0, -1.0]} for i in range(1, n + 1)}}
    return cfg(agents=list(agents), trajectory=traj)


def L(i: int = 1, **kw: Any) -> dict[str, Any]:  # reads like the graph
    return {"id": i, "role": "leader", **kw}


def F(i: int, *nbrs: int, **kw: Any) -> dict[str, Any]:
    return {"id": i, "role": "follower", "neighbours": list(nbrs), **kw}


def rejects(data: Any, pattern: str, exc: type[Exception] = ConfigError) -> str:
    with pytest.raises(exc, match=pattern) as info:
        parse_config(data, SRC)
    assert str(info.value).startswith(f"{SRC}:"), str(info.value)
    return str(info.value)


# --------------------------------------------------------------------------------------------------------------
def test_base_parses_into_frozen_records() -> None:
    c = parse_config(BASE, SRC)
    assert isinstance(c, FormationConfig)
    assert c.n == 3 and c.leader.id == 1 and [a.id for a in c.followers] == [2, 3]
    assert c.agent(3).neighbours == (1, 2)
    assert c.leader.gains == Gains(kp=2.0, kd=3.0, n=5.0, ko=0.4, k_yaw=1.0)  # defaults merged under own
    assert c.agent(2).gains == Gains(kp=5.5, kd=5.2, n=5.0, ko=0.4, k_yaw=1.0)
    assert isinstance(c.agent(2).vehicle.thrust_curve, ArctanThrustCurve)
    assert c.agent(2).vehicle.thrust_curve_spec["type"] == "arctan"
    assert c.collision.eps1 == 0.5 and c.rates.control_hz == 33.0 and c.mission.duration_s == 130.0
    assert c.sim.dt == 0.01 and c.safety.staleness_s == 0.3
    assert c.trajectory.ids == (1, 2, 3)
    assert c.raw is BASE or c.raw == BASE
    with pytest.raises(AttributeError):
        c.name = "x"  # type: ignore[misc]


def test_unknown_agent_id_names_known_ids_and_file() -> None:
    c = parse_config(BASE, SRC)
    with pytest.raises(ConfigError, match=r"test\.yaml: no agent with id 7; known ids \[1, 2, 3\]"):
        c.agent(7)


def test_thrust_curve_types() -> None:
    data = cfg()
    data["agents"][1]["vehicle"] = {"thrust_curve": {"type": "linear", "hover_throttle": 0.4}}
    data["agents"][2]["vehicle"] = {"mass": 0.5, "thrust_curve": {"type": "quadratic", "max_thrust_n": 15.0}}
    c = parse_config(data, SRC)
    lin = c.agent(2).vehicle.thrust_curve
    assert isinstance(lin, LinearThrustCurve) and lin.mass == pytest.approx(0.41)  # mass from the vehicle
    assert isinstance(c.agent(3).vehicle.thrust_curve, QuadraticThrustCurve) and c.agent(3).vehicle.mass == 0.5


# ------------------------------------------------------------------------------------------- YAML and files
def test_malformed_yaml_names_file_and_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("name: x\nagents:\n  - {id: 1, role: leader\nmission: {duration_s: 1.0}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: malformed YAML: line \d+, column \d+"):
        load_config(p)


def test_not_a_mapping_and_empty_and_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"list\.yaml: the document must be a mapping"):
        load_config(p)
    e = tmp_path / "empty.yaml"
    e.write_text("# nothing\n")
    with pytest.raises(ConfigError, match=r"empty\.yaml: the file is empty"):
        load_config(e)
    with pytest.raises(ConfigError, match=r"nope\.yaml: cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_load_config_from_a_file_names_the_file_in_errors(tmp_path: Path) -> None:
    import yaml

    p = tmp_path / "mine.yaml"
    data = cfg()
    data["collision"]["eps1"] = 0.05
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"mine\.yaml: collision\.eps1, eps2: need 0 < eps2 < eps1 \(.*E2"):
        load_config(p)
    p.write_text(yaml.safe_dump(cfg()))
    assert load_config(p).source == str(p)


# ------------------------------------------------------------------------------------------- keys and types
@pytest.mark.parametrize(
    ("path", "bad_key", "suggestion"),
    [
        ((), "colision", "collision"),
        (("collision",), "esp1", "eps1"),
        (("defaults", "gains"), "kpp", "kp"),
        (("defaults", "vehicle"), "mas", "mass"),
        (("mission",), "duration", "duration_s"),
        (("safety",), "geofence_mn", "geofence_min"),
        (("sim",), "sed", "seed"),
        (("rates",), "xyz", None),
    ],
)
def test_unknown_keys_are_errors_with_the_closest_known_key(
    path: tuple[str, ...], bad_key: str, suggestion: str | None
) -> None:
    data = cfg()
    node = data
    for k in path:
        node = node.setdefault(k, {})
    node[bad_key] = 1.0
    key_path = ".".join((*path, bad_key))
    msg = rejects(data, rf"test\.yaml: {key_path}: unknown key")
    if suggestion:
        assert f"did you mean '{suggestion}'" in msg
    else:
        assert "did you mean" not in msg


@pytest.mark.parametrize("old_key", ["takeoff_altitude_m", "settle_s"])
def test_removed_mission_keys_are_unknown(old_key: str) -> None:
    data = cfg()
    data["mission"][old_key] = 1.0
    rejects(data, rf"test\.yaml: mission\.{old_key}: unknown key")


def test_unknown_keys_in_agents_and_thrust_curve() -> None:
    data = cfg()
    data["agents"][2]["neighbors"] = [1]
    rejects(data, r"agents\[2\]\.neighbors: unknown key \(did you mean 'neighbours'\?\)")
    data = cfg()
    data["agents"][1]["gains"] = {"k_p": 1.0}
    rejects(data, r"agents\[1\]\.gains\.k_p: unknown key \(did you mean 'kp'\?\)")
    data = cfg()
    data["defaults"]["vehicle"]["thrust_curve"]["e"] = 1.0
    rejects(data, r"defaults\.vehicle\.thrust_curve\.e: unknown key")


@pytest.mark.parametrize("key", ["name", "agents", "mission", "trajectory"])
def test_missing_required_top_level_keys(key: str) -> None:
    data = cfg()
    del data[key]
    rejects(data, rf"test\.yaml: {key}: required key is missing")


def test_missing_required_nested_keys() -> None:
    data = cfg(mission={"rms_window_start_s": 1.0})
    rejects(data, r"mission\.duration_s: required key is missing")
    data = cfg()
    del data["defaults"]["gains"]["kd"]
    rejects(data, r"agents\[1\]\.gains\.kd: required key is missing \(here or in defaults\.gains\)")
    data = cfg()
    del data["defaults"]["vehicle"]["mass"]
    rejects(data, r"agents\[0\]\.vehicle\.mass: required key is missing")
    data = cfg()
    del data["agents"][1]["role"]
    rejects(data, r"agents\[1\]\.role: required key is missing")


@pytest.mark.parametrize(
    ("mutate", "pattern"),
    [
        (lambda d: d["collision"].update(r=True), r"collision\.r: expected a number, got bool"),
        (lambda d: d["collision"].update(r="0.1"), r"collision\.r: expected a number, got str"),
        (lambda d: d["mission"].update(duration_s=float("inf")), r"mission\.duration_s: must be finite"),
        (lambda d: d["defaults"]["gains"].update(kp=float("nan")), r"gains\.kp: must be finite"),
        (lambda d: d["agents"][1].update(id=2.0), r"agents\[1\]\.id: expected an integer, got float"),
        (lambda d: d["agents"][1].update(id=True), r"agents\[1\]\.id: expected an integer, got bool"),
        (lambda d: d["agents"][2].update(neighbours=1), r"agents\[2\]\.neighbours: expected a list"),
        (lambda d: d["agents"][2].update(neighbours=[1.0]), r"agents\[2\]\.neighbours\[0\]: expected an integer"),
        (lambda d: d["agents"][1].update(role="boss"), r"agents\[1\]\.role: unknown value 'boss'"),
        (lambda d: d.update(name=3), r"name: expected a string"),
        (lambda d: d.update(agents=[]), r"agents: expected a non-empty list"),
        (lambda d: d.update(collision=[1]), r"collision: expected a mapping"),
        (lambda d: d["safety"].update(geofence_min=[0.0, 0.0]), r"safety\.geofence_min: expected 3 numbers"),
        (lambda d: d["safety"].update(geofence_min=[3.0, -3.0, -3.0]), r"safety\.geofence_min: x = 3 must be below"),
        (
            lambda d: d["sim"].update(seed=1.5) if "sim" in d else d.update(sim={"seed": 1.5}),
            r"sim\.seed: expected an integer",
        ),
        (lambda d: d.update(rates={"control_hz": 0.0}), r"rates\.control_hz: must be > 0"),
        (lambda d: d.update(sim={"dt": -0.01}), r"sim\.dt: must be > 0"),
        (lambda d: d.update(safety={"staleness_s": 0}), r"safety\.staleness_s: must be > 0"),
        (lambda d: d.update(limits={"max_tilt_deg": 95.0}), r"limits\.max_tilt_deg: must be in \(0, 90\)"),
        (lambda d: d["defaults"]["vehicle"].update(mass=0.0), r"vehicle\.mass: must be > 0"),
        (
            lambda d: d["defaults"]["vehicle"].update(mass=2.0),
            r"full thrust 15\.\d+ N does not exceed the hover thrust",
        ),
        (
            lambda d: d["defaults"]["vehicle"].update(thrust_curve={"type": "linear", "hover_throttle": 1.5}),
            r"thrust_curve\.hover_throttle: must be in \(0, 1\)",
        ),
        (
            lambda d: d["defaults"]["vehicle"].update(thrust_curve={"type": "cubic"}),
            r"thrust_curve\.type: unknown value 'cubic'",
        ),
        (lambda d: d["defaults"]["vehicle"].update(thrust_curve={"type": "quadratic"}), r"max_thrust_n: required key"),
    ],
)
def test_wrong_types_and_ranges(mutate: Any, pattern: str) -> None:
    data = cfg()
    mutate(data)
    rejects(data, pattern)


@pytest.mark.parametrize(
    ("gain", "value", "pattern"),
    [
        ("kp", 0.0, r"kp: must be > 0"),
        ("kd", -1.0, r"kd: must be > 0"),
        ("n", 0.0, r"n: must be > 0"),
        ("ko", -0.1, r"ko: must be >= 0"),
        ("k_yaw", -1.0, r"k_yaw: must be >= 0"),
    ],
)
def test_non_positive_gains_are_refused(gain: str, value: float, pattern: str) -> None:
    data = cfg()
    data["agents"][2]["gains"] = {gain: value}
    rejects(data, rf"agents\[2\]\.gains\.{pattern}")


def test_zero_ko_and_k_yaw_are_allowed() -> None:
    data = cfg()
    data["agents"][2]["gains"] = {"ko": 0.0, "k_yaw": 0.0}
    assert parse_config(data, SRC).agent(3).gains.ko == 0.0


def test_eps_ordering_cites_e2() -> None:
    rejects(
        cfg(collision={"eps1": 0.1, "eps2": 0.5}),
        r"collision\.eps1, eps2: need 0 < eps2 < eps1 \(.*E2",
    )
    rejects(cfg(collision={"eps1": 0.5, "eps2": 0.0}), r"erratum E2")


def test_validate_gains_for_in_flight_changes() -> None:
    g = validate_gains(Gains(kp=1.0, kd=2.0, n=3.0), "follower.gains")
    assert g == Gains(kp=1.0, kd=2.0, n=3.0)
    assert validate_gains({"kp": 1, "kd": 2, "n": 3, "ko": 0.5}, "node").ko == 0.5
    with pytest.raises(ConfigError, match=r"node\.kd: must be > 0"):
        validate_gains({"kp": 1.0, "kd": 0.0, "n": 3.0}, "node")
    with pytest.raises(ConfigError, match=r"node\.kp: expected a number, got bool"):
        validate_gains({"kp": True, "kd": 1.0, "n": 3.0}, "node")
    with pytest.raises(ConfigError, match=r"node\.kpp: unknown key"):
        validate_gains({"kpp": 1.0, "kp": 1.0, "kd": 1.0, "n": 3.0}, "node")


# ------------------------------------------------------------------------------------------- ids and topology
def test_ids_must_be_exactly_one_to_n() -> None:
    rejects(with_agents(L(1), F(3, 1)), r"agents: ids must be exactly 1\.\.2, got \[1, 3\]")
    rejects(with_agents(L(1), F(2, 1), F(2, 1)), r"agents\[2\]\.id: duplicate id 2 \(also agents\[1\]\)")


def test_no_leader_and_second_leader() -> None:
    rejects(with_agents(F(1, 2), F(2, 1)), r"agents: no agent has role 'leader'", TopologyError)
    rejects(with_agents(L(1), L(2), F(3, 1)), r"agents\[1\]\.role: a second leader \(ids \[1, 2\]\)", TopologyError)


def test_leader_with_neighbours() -> None:
    rejects(
        with_agents(L(1, neighbours=[2]), F(2, 1)),
        r"agents\[0\]\.neighbours: the leader \(id 1\) senses nobody",
        TopologyError,
    )


def test_follower_without_neighbour() -> None:
    rejects(with_agents(L(1), F(2)), r"agents\[1\]\.neighbours: follower 2 has no neighbour", TopologyError)
    rejects(with_agents(L(1), {"id": 2, "role": "follower"}), r"agents\[1\]\.neighbours: follower 2 has no neighbour")


def test_neighbour_that_does_not_exist_and_self_loop_and_duplicate() -> None:
    rejects(
        with_agents(L(1), F(2, 5)), r"agents\[1\]\.neighbours: neighbour 5 of agent 2 does not exist", TopologyError
    )
    rejects(
        with_agents(L(1), F(2, 1, 2)), r"agents\[1\]\.neighbours: follower 2 lists itself \(self-loop\)", TopologyError
    )
    rejects(with_agents(L(1), F(2, 1, 1)), r"agents\[1\]\.neighbours: duplicate neighbour", TopologyError)


def test_cycle_is_named() -> None:
    msg = rejects(with_agents(L(1), F(2, 1, 4), F(3, 2), F(4, 3)), r"cycle", TopologyError)
    assert "2 -> 4 -> 3 -> 2" in msg and "no renumbering can fix it" in msg


def test_higher_numbered_neighbour_suggests_the_renumbering() -> None:
    # 2 senses 3, 3 senses 1: a valid tree, badly numbered; swapping 2 and 3 fixes it.
    msg = rejects(
        with_agents(L(1), F(2, 3), F(3, 1)),
        r"agents\[1\]\.neighbours: agent 2 senses \[3\], a higher number",
        TopologyError,
    )
    assert "renumber old->new: 1->1, 2->3, 3->2" in msg


def test_leader_must_be_agent_one_with_renumbering() -> None:
    msg = rejects(with_agents(F(1, 3), F(2, 1), L(3)), r"agents\[2\]: the leader must be agent 1", TopologyError)
    assert "renumber old->new: 1->2, 2->3, 3->1" in msg


def test_cycle_reported_before_renumbering() -> None:
    msg = rejects(with_agents(F(1, 2), F(2, 1), L(3)), r"cycle 1 -> 2 -> 1", TopologyError)
    assert "renumber old->new" not in msg


def test_topology_errors_are_config_errors() -> None:
    assert issubclass(TopologyError, ConfigError)


def test_e5_both_s1_topologies_are_accepted() -> None:
    for n4 in ([2, 3], [1, 3]):
        data = cfg(
            agents=[L(1), F(2, 1), F(3, 2), F(4, *n4)],
            trajectory={"scenario": "paper_s1"},
            safety={"geofence_min": [-5.0, -5.0, -5.0], "geofence_max": [5.0, 25.0, 5.0]},
            mission={"duration_s": 82.0},
        )
        assert parse_config(data, SRC).agent(4).neighbours == tuple(n4)


# ------------------------------------------------------------------------------------------- trajectory block
def test_trajectory_agents_must_match_agent_ids() -> None:
    traj = {"agents": {1: {"type": "static", "point": [0, 0, -1]}, 2: {"type": "static", "point": [1, 0, -1]}}}
    rejects(
        cfg(trajectory=traj), r"trajectory: agents defines agents \[1, 2\] but the formation has agents \[1, 2, 3\]"
    )
    rejects(cfg(trajectory={"scenario": "paper_s1"}), r"trajectory: scenario 'paper_s1' defines agents \[1, 2, 3, 4\]")


def test_unknown_scenario_lists_the_known_ones() -> None:
    rejects(
        cfg(trajectory={"scenario": "paper_flght"}),
        r"trajectory\.scenario: unknown scenario 'paper_flght' \(did you mean 'paper_flight'\?\); "
        r"known: paper_s1, paper_s2, paper_flight",
    )


def test_bad_trajectory_block_names_the_key() -> None:
    traj = {"agents": {i: {"type": "static", "point": [0, 0, -1]} for i in (1, 2)}}
    traj["agents"][3] = {"type": "linear", "start": [0, 0, -1], "velocty": [0, 0, 0]}
    rejects(cfg(trajectory=traj), r"trajectory\.agents\.3\.velocty: unknown key \(did you mean 'velocity'\?\)")


def test_trajectory_leaving_the_geofence_is_refused() -> None:
    msg = rejects(
        cfg(safety={"geofence_min": [-1.0, -3.0, -2.6], "geofence_max": [2.0, 3.0, 0.5]}),
        r"safety: the desired trajectory of agent 3 leaves the geofence",
    )
    assert "desired extent" in msg


# ------------------------------------------------------------------------------------------- gain condition
def test_gain_condition_warns_for_the_flight_gains_without_refusing() -> None:
    c = parse_config(BASE, SRC)  # loads: a warning is never a refusal
    warnings = gain_condition_warnings(c)
    assert len(warnings) == 2  # one per follower, none for the leader
    assert "agent 2 (N_i = 1)" in warnings[0] and "k_p = 5.5 is not in (0, 3.852)" in warnings[0]
    assert "agent 3 (N_i = 2)" in warnings[1] and "k_p = 5.5 is not in (0, 1.982)" in warnings[1]
    assert all(w.startswith(f"{SRC}:") for w in warnings)


def test_gain_condition_holds_for_the_simulation_gains_and_checks_kd() -> None:
    data = cfg()
    data["defaults"]["gains"] = {"kp": 1.9, "kd": 3.0, "n": 20.0}
    assert gain_condition_warnings(parse_config(data, SRC)) == []
    data["agents"][1]["gains"] = {"kd": 0.9}
    warnings = gain_condition_warnings(parse_config(data, SRC))
    assert len(warnings) == 1 and "k_d = 0.9 is not > 1" in warnings[0]


# ------------------------------------------------------------------------------------------- shipped configs
def test_config_dir_and_resolve_config(tmp_path: Path) -> None:
    d = config_dir()
    assert (d / "paper_flight.yaml").is_file()
    assert resolve_config("paper_flight") == d / "paper_flight.yaml"
    assert resolve_config("paper_s1.yaml") == d / "paper_s1.yaml"
    own = tmp_path / "own.yaml"
    own.write_text("name: x\n")
    assert resolve_config(str(own)) == own
    with pytest.raises(ConfigError, match=r"paper_s9: no such config file; shipped configs: .*paper_flight"):
        resolve_config("paper_s9")


def test_config_dir_falls_back_to_the_source_tree(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "ament_index_python.packages", None)  # import fails
    assert config_dir() == Path(__file__).resolve().parent.parent / "config"
