"""An already-parsed experiment mapping -> a validated :class:`~bpe_quadrotor_ros.config.schema.FormationConfig`.

:func:`parse_config` checks every section against the schema (:mod:`bpe_quadrotor_ros.config.schema`). Every problem
is a :class:`~bpe_quadrotor_ros.errors.ConfigError` of the form ``"<file>: <key path>: <reason>"`` (graph problems a
:class:`~bpe_quadrotor_ros.errors.TopologyError`): unknown keys (with the closest known key), missing keys, wrong
types (a bool is not a number), non-finite numbers, bad gains, a sensing graph that is not a leader-follower tree
numbered as docs/control.md requires (with the renumbering that fixes it), eps ordering (docs/control.md E2),
trajectory ids that do not match the agents, a desired trajectory that leaves the geofence, spawn points outside the
geofence or too close to another vehicle's start, numbers outside their sane range (every rate, duration, step and
count has one, given in the error). A message is one line of at most :data:`MAX_MESSAGE_CHARS` characters.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from bpe_quadrotor_ros.config.checks import _check_topology, _vehicle, validate_gains
from bpe_quadrotor_ros.config.fields import _MSG_CHARS, _choice, _int, _num, _params, _section, _str, short
from bpe_quadrotor_ros.config.schema import (
    BEARING_SOURCES,
    MAX_AGENTS,
    MAX_CAMERA_RANGE_M,
    MAX_CAMERAS,
    MAX_DISTANCE_M,
    MAX_DT_S,
    MAX_DURATION_S,
    MAX_MOCAP_ACCEL,
    MAX_MOCAP_SPEED,
    MAX_PIXELS,
    MAX_RATE_HZ,
    MAX_SEED,
    MAX_STALENESS_S,
    MAX_STOP_TIME_S,
    MAX_TAU_S,
    MAX_WAIT_S,
    MAX_YAW_GAIN,
    MIN_DT_S,
    MIN_SPAWN_SEPARATION_M,
    ON_FAILURE_CHOICES,
    ROLES,
    AgentConfig,
    CameraConfig,
    FormationConfig,
    MissionConfig,
    PreflightConfig,
    RatesConfig,
    SafetyConfig,
    SimConfig,
)
from bpe_quadrotor_ros.config.trajectory_specs import build_formation_trajectory, check_keys, spec_str, spec_vector
from bpe_quadrotor_ros.control.params import GAIN_NAMES, REQUIRED_GAINS, CollisionParams, Limits
from bpe_quadrotor_ros.control.trajectory import FormationTrajectory
from bpe_quadrotor_ros.errors import ConfigError

GEOFENCE_CHECK_DT_S = 0.05  # desired trajectories are sampled this finely to check they stay in the geofence
_GEOFENCE_CHUNK = 20_000  # samples per block of the geofence check (bounded memory for long missions)
MAX_MESSAGE_CHARS = 400  # a whole error message (the geofence one, the longest, is about 250)


_TOP_REQUIRED = ("name", "agents", "mission", "trajectory")
_TOP_OPTIONAL = ("description", "defaults", "collision", "limits", "rates", "safety", "sim", "preflight", "cameras")
_CAMERA_KEYS = ("mounts", "hfov_deg", "vfov_deg", "range_m", "rate_hz", "width_px", "pixel_std_px", "latency_s",
                "dropout", "body_radius_m", "bearing_source", "yaw_gain", "yaw_margin_deg",
                "latency_compensation", "predict_max_s")
_AGENT_KEYS = ("id", "role", "neighbours", "gains", "vehicle", "yaw_deg", "spawn")


def _agents(data: Mapping[str, Any], where: str) -> tuple[tuple[AgentConfig, ...], dict[int, int]]:
    defaults = _section(data, "defaults", where, (), ("gains", "vehicle"))
    dgains = defaults.get("gains") or {}
    check_keys(dgains, f"{where}defaults.gains", (), GAIN_NAMES)
    dvehicle = defaults.get("vehicle") or {}
    check_keys(dvehicle, f"{where}defaults.vehicle", (), ("mass", "thrust_curve"))

    raw_agents = data["agents"]
    if not isinstance(raw_agents, list) or not raw_agents:
        raise ConfigError(f"{where}agents: expected a non-empty list of agents, got {short(raw_agents)}")
    if len(raw_agents) > MAX_AGENTS:
        raise ConfigError(f"{where}agents: at most {MAX_AGENTS} agents (MAVLink system ids), got {len(raw_agents)}")
    agents: list[AgentConfig] = []
    index: dict[int, int] = {}
    for k, spec in enumerate(raw_agents):
        w = f"{where}agents[{k}]"
        check_keys(spec, w, ("id", "role"), _AGENT_KEYS[2:])
        agent_id = _int(spec["id"], f"{w}.id")
        if agent_id in index:
            raise ConfigError(f"{w}.id: duplicate id {agent_id} (also agents[{index[agent_id]}])")
        index[agent_id] = k
        role = spec_str(spec["role"], f"{w}.role", ROLES)
        nbrs_raw = spec.get("neighbours", [])
        if nbrs_raw is None:
            nbrs_raw = []
        if not isinstance(nbrs_raw, list):
            raise ConfigError(f"{w}.neighbours: expected a list of agent ids, got {short(nbrs_raw)}")
        nbrs = tuple(_int(j, f"{w}.neighbours[{m}]") for m, j in enumerate(nbrs_raw))
        own_gains = spec.get("gains") or {}
        check_keys(own_gains, f"{w}.gains", (), GAIN_NAMES)
        merged = {**dgains, **own_gains}
        for g in REQUIRED_GAINS:
            if g not in merged:
                raise ConfigError(f"{w}.gains.{g}: required key is missing (here or in defaults.gains)")
        gains = validate_gains(merged, f"{w}.gains")
        vehicle = _vehicle(dvehicle, spec.get("vehicle") or {}, f"{w}.vehicle", where)
        yaw = _num(spec, "yaw_deg", w, 0.0)
        spawn = None
        if "spawn" in spec:
            xy = spec_vector(spec["spawn"], f"{w}.spawn", 2)  # finite numbers, [x, y]
            spawn = (float(xy[0]), float(xy[1]))
        agents.append(AgentConfig(id=agent_id, role=role, neighbours=nbrs, gains=gains, vehicle=vehicle, yaw_deg=yaw,
                                  spawn=spawn))
    ids = sorted(index)
    if ids != list(range(1, len(ids) + 1)):
        raise ConfigError(f"{where}agents: ids must be exactly 1..{len(ids)}, got {ids}")
    agents.sort(key=lambda a: a.id)
    _check_topology(agents, index, where)
    return tuple(agents), index


def _vec3(
    spec: Mapping[str, Any], key: str, where: str, default: tuple[float, float, float]
) -> tuple[float, float, float]:
    if key not in spec:
        return default
    v = spec_vector(spec[key], f"{where}.{key}", 3)
    return (float(v[0]), float(v[1]), float(v[2]))


def _check_spawns(agents: Sequence[AgentConfig], index: Mapping[int, int], traj: FormationTrajectory,
                  safety: SafetyConfig, collision: CollisionParams, where: str) -> None:
    """Spawn points inside the geofence's x-y box, and no vehicle with one too close to another's floor start.

    Pairs of two vehicles without a spawn point are not checked: they start under their slots (a stacked formation
    may put two slots above one another).
    """
    p0 = traj.sample(0.0)[0]
    start = {a.id: a.spawn if a.spawn is not None else (float(p0[r][0]), float(p0[r][1]))
             for r, a in enumerate(agents)}
    for a in agents:
        if a.spawn is None:
            continue
        for axis, v, lo, hi in zip("xy", a.spawn, safety.geofence_min, safety.geofence_max, strict=False):
            if not lo <= v <= hi:
                raise ConfigError(
                    f"{where}agents[{index[a.id]}].spawn: {axis} = {v:g} m is outside the geofence "
                    f"({axis} in [{lo:g}, {hi:g}] m, safety.geofence_min/max)"
                )
    need = max(MIN_SPAWN_SEPARATION_M, collision.r)
    for m, a in enumerate(agents):
        for b in agents[m + 1:]:
            if a.spawn is None and b.spawn is None:
                continue
            d = math.dist(start[a.id], start[b.id])
            if d < need or d <= collision.r:
                first, other = (a, b) if a.spawn is not None else (b, a)
                what = "its spawn" if other.spawn is not None else "its slot at t = 0 (no spawn)"
                raise ConfigError(
                    f"{where}agents[{index[first.id]}].spawn: {list(first.spawn or ())} is {d:.3f} m from agent "
                    f"{other.id} ({what} {list(start[other.id])}); vehicles must stand at least {need:g} m apart"
                )


def _check_geofence(traj: FormationTrajectory, safety: SafetyConfig, duration_s: float, where: str) -> None:
    """The desired trajectories over [0, duration] must stay inside the geofence (else the mission would abort)."""
    k = max(2, math.ceil(duration_s / GEOFENCE_CHECK_DT_S) + 1)
    t_all = np.linspace(0.0, duration_s, k)
    lo, hi = np.array(safety.geofence_min), np.array(safety.geofence_max)
    p_min, p_max = np.full(3, np.inf), np.full(3, -np.inf)
    first: tuple[float, int, list[float]] | None = None
    for start in range(0, k, _GEOFENCE_CHUNK):  # blocks: memory stays bounded on a day-long mission
        t = t_all[start : start + _GEOFENCE_CHUNK]
        p = traj.sample_many(t)[0]  # (k, n, 3)
        p_min, p_max = np.minimum(p_min, p.min(axis=(0, 1))), np.maximum(p_max, p.max(axis=(0, 1)))
        outside = np.any((p < lo) | (p > hi), axis=2)  # (k, n)
        if first is None and np.any(outside):
            ti, ai = np.argwhere(outside)[0]
            first = (float(t[ti]), int(ai), np.round(p[ti, ai], 3).tolist())
    if first is not None:
        t_out, ai, p_out = first
        raise ConfigError(
            f"{where}safety: the desired trajectory of agent {traj.ids[ai]} leaves the geofence "
            f"{list(safety.geofence_min)}..{list(safety.geofence_max)} at t = {t_out:.2f} s "
            f"(p* = {p_out} m NED); desired extent over the mission: "
            f"min {np.round(p_min, 3).tolist()}, max {np.round(p_max, 3).tolist()}"
        )


def _bool(section: Mapping[str, Any], key: str, where: str, default: bool) -> bool:
    value = section.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(f"{where}.{key}: expected true or false, got {short(value)}")
    return value


def _cameras(data: Mapping[str, Any], where: str, staleness_s: float) -> CameraConfig:
    """The ``cameras`` section (absent: no cameras)."""
    if "cameras" not in data:
        return CameraConfig()
    c = _section(data, "cameras", where, (), _CAMERA_KEYS)
    cw = f"{where}cameras"
    d = CameraConfig()
    mounts_spec = c.get("mounts", [{"yaw_deg": 0.0, "pitch_deg": 0.0}])
    if not isinstance(mounts_spec, list) or not 1 <= len(mounts_spec) <= MAX_CAMERAS:
        raise ConfigError(f"{cw}.mounts: expected a list of 1 to {MAX_CAMERAS} mappings "
                          f"{{yaw_deg, pitch_deg}}, got {short(mounts_spec)}")
    mounts = []
    for k, m in enumerate(mounts_spec):
        mw = f"{cw}.mounts[{k}]"
        mm = check_keys(m, mw, (), ("yaw_deg", "pitch_deg"))
        mounts.append((_num(mm, "yaw_deg", mw, 0.0, lo=-180.0, lo_strict=False, hi=180.0, unit="deg"),
                       _num(mm, "pitch_deg", mw, 0.0, lo=-90.0, lo_strict=False, hi=90.0, unit="deg")))
    hfov = _num(c, "hfov_deg", cw, d.hfov_deg, lo=0.0, hi=179.0, unit="deg")
    margin = _num(c, "yaw_margin_deg", cw, d.yaw_margin_deg, lo=0.0, lo_strict=False, hi=90.0, unit="deg")
    if not margin < hfov / 2.0:
        raise ConfigError(f"{cw}.yaw_margin_deg: must be below half the horizontal field of view "
                          f"({hfov / 2.0:g} deg), got {margin:g}")
    cams = CameraConfig(
        enabled=True,
        mounts=tuple(mounts),
        hfov_deg=hfov,
        vfov_deg=_num(c, "vfov_deg", cw, d.vfov_deg, lo=0.0, hi=179.0, unit="deg"),
        range_m=_num(c, "range_m", cw, d.range_m, lo=0.0, hi=MAX_CAMERA_RANGE_M, unit="m"),
        rate_hz=_num(c, "rate_hz", cw, d.rate_hz, lo=0.0, hi=MAX_RATE_HZ, unit="Hz"),
        width_px=_num(c, "width_px", cw, d.width_px, lo=0.0, hi=MAX_PIXELS, unit="px"),
        pixel_std_px=_num(c, "pixel_std_px", cw, d.pixel_std_px, lo=0.0, lo_strict=False, hi=MAX_PIXELS, unit="px"),
        latency_s=_num(c, "latency_s", cw, d.latency_s, lo=0.0, lo_strict=False, hi=MAX_STALENESS_S, unit="s"),
        dropout=_num(c, "dropout", cw, d.dropout, lo=0.0, lo_strict=False, hi=0.99),
        body_radius_m=_num(c, "body_radius_m", cw, d.body_radius_m, lo=0.0, lo_strict=False, hi=MAX_DISTANCE_M,
                           unit="m"),
        bearing_source=_choice(c, "bearing_source", cw, "topic", BEARING_SOURCES),
        yaw_gain=_num(c, "yaw_gain", cw, d.yaw_gain, lo=0.0, lo_strict=False, hi=MAX_YAW_GAIN, unit="1/s"),
        yaw_margin_deg=margin,
        latency_compensation=_bool(c, "latency_compensation", cw, d.latency_compensation),
        predict_max_s=_num(c, "predict_max_s", cw, d.predict_max_s, lo=0.0, lo_strict=False, hi=MAX_STALENESS_S,
                           unit="s"),
    )
    if cams.bearing_source == "topic" and cams.latency_s >= staleness_s:
        raise ConfigError(f"{cw}.latency_s: {cams.latency_s:g} s is not below safety.staleness_s "
                          f"({staleness_s:g} s): every camera bearing would be stale")
    return cams


def parse_config(data: Mapping[str, Any], source: str) -> FormationConfig:
    """Validate an already-parsed experiment mapping.

    Args:
        data: the YAML document as a mapping.
        source: file name (or any label) used as the prefix of every error message.

    Raises:
        ConfigError: ``"<source>: <key path>: <reason>"`` on one line of at most :data:`MAX_MESSAGE_CHARS`
            characters; TopologyError for graph problems.
    """
    try:
        return _parse_config(data, source)
    except ConfigError as exc:
        # A backstop for helpers that quote a whole value (config.trajectory_specs'): the file, key and reason come
        # first, so cutting the tail keeps them. The value itself is bounded by the loader's expansion limits.
        msg = " ".join(str(exc).split())
        if len(msg) <= MAX_MESSAGE_CHARS:
            raise
        raise type(exc)(msg[: MAX_MESSAGE_CHARS - 5] + " ...)") from None


def _parse_config(data: Mapping[str, Any], source: str) -> FormationConfig:
    where = f"{source}: "
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: the document must be a mapping, got {type(data).__name__}")
    # Top-level keys without the "<key path>." prefix of check_keys, which would read "<source>: .key".
    for key in data:
        if not isinstance(key, str) or key not in _TOP_REQUIRED + _TOP_OPTIONAL:
            known = list(_TOP_REQUIRED + _TOP_OPTIONAL)
            label = (
                (key if len(key) <= _MSG_CHARS else key[:_MSG_CHARS] + "...") if isinstance(key, str) else short(key)
            )
            close = difflib.get_close_matches(label, known, n=1, cutoff=0.6)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"{where}{label}: unknown key{hint}; known keys: {', '.join(known)}")
    for key in _TOP_REQUIRED:
        if key not in data:
            raise ConfigError(f"{where}{key}: required key is missing")
    name = _str(data["name"], f"{where}name")
    if "description" in data:
        _str(data["description"], f"{where}description")

    agents, agent_index = _agents(data, where)

    c = _section(data, "collision", where, (), ("r", "eps1", "eps2", "z_floor"))
    cw = f"{where}collision"
    dc = CollisionParams()
    collision = _params(
        CollisionParams,
        cw,
        r=_num(c, "r", cw, dc.r),
        eps1=_num(c, "eps1", cw, dc.eps1),
        eps2=_num(c, "eps2", cw, dc.eps2),
        z_floor=_num(c, "z_floor", cw, dc.z_floor),
    )

    lm = _section(data, "limits", where, (), ("max_accel", "max_tilt_deg"))
    lw = f"{where}limits"
    dl = Limits()
    limits = _params(
        Limits,
        lw,
        max_accel=_num(lm, "max_accel", lw, dl.max_accel),
        max_tilt_deg=_num(lm, "max_tilt_deg", lw, dl.max_tilt_deg),
    )

    r = _section(data, "rates", where, (), ("control_hz", "mocap_hz"))
    rw = f"{where}rates"
    rates = RatesConfig(
        control_hz=_num(r, "control_hz", rw, RatesConfig.control_hz, lo=0.0, hi=MAX_RATE_HZ, unit="Hz"),
        mocap_hz=_num(r, "mocap_hz", rw, RatesConfig.mocap_hz, lo=0.0, hi=MAX_RATE_HZ, unit="Hz"),
    )

    s = _section(data, "safety", where, (),
                 ("staleness_s", "geofence_min", "geofence_max", "hold_before_land_s", "on_failure",
                  "geofence_stop_time_s", "mocap_max_speed", "mocap_max_accel", "mocap_max_velocity_error",
                  "mocap_max_attitude_error_deg"))
    sw = f"{where}safety"
    ds = SafetyConfig()
    safety = SafetyConfig(
        staleness_s=_num(s, "staleness_s", sw, ds.staleness_s, lo=0.0, hi=MAX_STALENESS_S, unit="s"),
        geofence_min=_vec3(s, "geofence_min", sw, ds.geofence_min),
        geofence_max=_vec3(s, "geofence_max", sw, ds.geofence_max),
        hold_before_land_s=_num(
            s, "hold_before_land_s", sw, ds.hold_before_land_s, lo=0.0, lo_strict=False, hi=MAX_WAIT_S, unit="s"
        ),
        on_failure=_choice(s, "on_failure", sw, ds.on_failure, ON_FAILURE_CHOICES),
        geofence_stop_time_s=_num(s, "geofence_stop_time_s", sw, ds.geofence_stop_time_s, lo=0.0, lo_strict=False,
                                  hi=MAX_STOP_TIME_S, unit="s"),
        mocap_max_speed=_num(s, "mocap_max_speed", sw, ds.mocap_max_speed, lo=0.0, hi=MAX_MOCAP_SPEED, unit="m/s"),
        mocap_max_accel=_num(s, "mocap_max_accel", sw, ds.mocap_max_accel, lo=0.0, hi=MAX_MOCAP_ACCEL,
                             unit="m/s^2"),
        mocap_max_velocity_error=_num(s, "mocap_max_velocity_error", sw, ds.mocap_max_velocity_error, lo=0.0,
                                      hi=MAX_MOCAP_SPEED, unit="m/s"),
        mocap_max_attitude_error_deg=_num(s, "mocap_max_attitude_error_deg", sw, ds.mocap_max_attitude_error_deg,
                                          lo=0.0, hi=180.0, unit="deg"),
    )
    for axis, lo, hi in zip("xyz", safety.geofence_min, safety.geofence_max, strict=False):
        if not lo < hi:
            raise ConfigError(f"{sw}.geofence_min: {axis} = {lo:g} must be below geofence_max {axis} = {hi:g}")

    m = _section(data, "mission", where, ("duration_s",),
                 ("start_tolerance_m", "rms_window_start_s", "max_rms_error_m"))
    mw = f"{where}mission"
    mission = MissionConfig(
        duration_s=_num(m, "duration_s", mw, lo=0.0, hi=MAX_DURATION_S, unit="s"),
        start_tolerance_m=_num(
            m, "start_tolerance_m", mw, MissionConfig.start_tolerance_m, lo=0.0, hi=MAX_DISTANCE_M, unit="m"
        ),
        rms_window_start_s=_num(
            m, "rms_window_start_s", mw, MissionConfig.rms_window_start_s, lo=0.0, lo_strict=False, hi=MAX_WAIT_S,
            unit="s",
        ),
        max_rms_error_m=_num(
            m, "max_rms_error_m", mw, MissionConfig.max_rms_error_m, lo=0.0, hi=MAX_DISTANCE_M, unit="m"
        ),
    )

    sm = _section(
        data,
        "sim",
        where,
        (),
        ("dt", "initial_position_offset_m", "initial_velocity_offset_mps", "seed", "rate_tau", "thrust_tau"),
    )
    smw = f"{where}sim"
    sim = SimConfig(
        dt=_num(sm, "dt", smw, SimConfig.dt, lo=0.0, hi=MAX_DT_S, unit="s"),
        initial_position_offset_m=_num(
            sm,
            "initial_position_offset_m",
            smw,
            SimConfig.initial_position_offset_m,
            lo=0.0,
            lo_strict=False,
            hi=MAX_DISTANCE_M,
        ),
        initial_velocity_offset_mps=_num(
            sm,
            "initial_velocity_offset_mps",
            smw,
            SimConfig.initial_velocity_offset_mps,
            lo=0.0,
            lo_strict=False,
            hi=MAX_DISTANCE_M,
        ),
        seed=_int(sm.get("seed", SimConfig.seed), f"{smw}.seed"),
        rate_tau=_num(sm, "rate_tau", smw, SimConfig.rate_tau, lo=0.0, lo_strict=False, hi=MAX_TAU_S, unit="s"),
        thrust_tau=_num(sm, "thrust_tau", smw, SimConfig.thrust_tau, lo=0.0, lo_strict=False, hi=MAX_TAU_S, unit="s"),
    )
    if sim.dt < MIN_DT_S:
        raise ConfigError(f"{smw}.dt: must be >= {MIN_DT_S:g} (range [{MIN_DT_S:g}, {MAX_DT_S:g}] s), got {sim.dt:g}")
    if not 0 <= sim.seed <= MAX_SEED:
        raise ConfigError(f"{smw}.seed: must be >= 0 and <= 2**63 - 1 (range [0, {MAX_SEED}]), got {sim.seed}")

    pf = _section(data, "preflight", where, (), ("min_battery_pct",))
    preflight = PreflightConfig(min_battery_pct=_num(pf, "min_battery_pct", f"{where}preflight",
                                                     PreflightConfig.min_battery_pct, lo=0.0, lo_strict=False,
                                                     hi=100.0, unit="%"))

    cameras = _cameras(data, where, safety.staleness_s)

    tw = f"{where}trajectory"
    trajectory = build_formation_trajectory(data["trajectory"], tw)
    want = tuple(a.id for a in agents)
    if trajectory.ids != want:
        what = f"scenario {short(data['trajectory'].get('scenario'))}" if "scenario" in data["trajectory"] else "agents"
        raise ConfigError(
            f"{tw}: {what} defines agents {list(trajectory.ids)} but the formation has agents {list(want)}"
        )
    _check_geofence(trajectory, safety, mission.duration_s, where)
    _check_spawns(agents, agent_index, trajectory, safety, collision, where)

    return FormationConfig(
        name=name,
        source=source,
        agents=agents,
        trajectory=trajectory,
        collision=collision,
        limits=limits,
        rates=rates,
        safety=safety,
        mission=mission,
        sim=sim,
        raw=data,
        preflight=preflight,
        cameras=cameras,
    )
