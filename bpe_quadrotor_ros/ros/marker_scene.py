"""What the formation markers show (pure: no ROS, no clock): plain records in, marker specs out.

``/formation/markers`` (visualization_msgs/MarkerArray, built from these specs by ``nodes.markers``) draws, in the
REP 103 world frame (``world``, ENU, metres):

===============  ==========================  ====================================================================
namespace        id                          what
===============  ==========================  ====================================================================
``body``         vehicle id k                flat disc (the rotor plane) with the vehicle's attitude, its colour
``heading``      k                           arrow along the body x axis (forward, FLU)
``label``        k                           ``<role> k`` and the mission phase, coloured by health, above it
``slot``         k                           small sphere at the desired position p_k*(t)
``slot_error``   k                           line from the vehicle to its slot (the position error)
``collision``    k                           sphere of radius r + eps1 about k: inside it the collision term acts
                                             (brighter while a sensed neighbour is inside)
``edge``         k * EDGE_ID_BASE + j        arrow from follower k to neighbour j it senses, coloured by health
``geofence``     0                           the geofence box (12 lines)
``leader_path``  0                           the leader's desired path over the next ``LOOKAHEAD_S``
===============  ==========================  ====================================================================

Health of a vehicle (:func:`vehicle_health`) from its mission phase: flying the law (FORMATION, OFFBOARD), holding
(TAKEOFF, READY, SAFE_HOLD: PX4 holds it), failed (FAILED, EXTERNAL, landing after a failure, a stale state or an
unknown phase), idle (on the ground before or after the mission). An edge takes the worse of its two ends.

Ids and namespaces depend only on the vehicle ids, so a marker keeps its key from message to message; every marker
has a lifetime of a few publication periods (a stopped publisher's markers vanish) and a key that is no longer
drawn gets a DELETE (:func:`removed_keys`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum

import numpy as np

from bpe_quadrotor_ros.control.geometry import rot_rows_enu_flu_to_ned_frd, rotmat_rows_to_quat_wxyz
from bpe_quadrotor_ros.control.trajectory import FormationTrajectory
from bpe_quadrotor_ros.control.validate import FloatArray

MARKERS_TOPIC = "/formation/markers"  # visualization_msgs/msg/MarkerArray
MARKERS_HZ = 4.0  # [Hz] default publication rate of /formation/markers (a few Hz: a view, not a control input)
LIFETIME_PERIODS = 3.0  # a marker lives this many publication periods unless re-published
LOOKAHEAD_S = 4.0  # [s] of the leader's desired path ahead
LOOKAHEAD_POINTS = 17  # points of that path (every 0.25 s)
EDGE_ID_BASE = 1000  # edge k -> j has id k * EDGE_ID_BASE + j (vehicle ids below it)
WORLD_FRAME = "world"  # REP 103 ENU world frame of every marker (as the motion capture)

Vec3 = tuple[float, float, float]
Rgba = tuple[float, float, float, float]
Key = tuple[str, int]  # (namespace, id): what identifies a marker across messages

# Sizes [m]
BODY_DIAMETER = 0.20  # a 3" quadrotor's span
BODY_THICKNESS = 0.03
HEADING_LENGTH = 0.18
SLOT_DIAMETER = 0.07
LABEL_HEIGHT = 0.08  # text height
LABEL_RISE = 0.18  # label above the vehicle
LINE_WIDTH = 0.012
EDGE_SHAFT = 0.015
EDGE_HEAD = 0.04


class Kind(IntEnum):
    """Marker types (the values of visualization_msgs/Marker's type constants)."""

    ARROW = 0
    SPHERE = 2
    CYLINDER = 3
    LINE_STRIP = 4
    LINE_LIST = 5
    TEXT_VIEW_FACING = 9


class Health(StrEnum):
    """What a vehicle (or an edge, the worse of its ends) is doing, for its colour."""

    LAW = "law"
    IDLE = "idle"
    HOLDING = "holding"
    FAILED = "failed"


SEVERITY: dict[Health, int] = {Health.LAW: 0, Health.IDLE: 1, Health.HOLDING: 2, Health.FAILED: 3}
HEALTH_COLOURS: dict[Health, Rgba] = {
    Health.LAW: (0.17, 0.63, 0.17, 1.0),  # green
    Health.IDLE: (0.55, 0.55, 0.55, 1.0),  # grey
    Health.HOLDING: (1.0, 0.6, 0.0, 1.0),  # amber
    Health.FAILED: (0.84, 0.15, 0.16, 1.0),  # red
}
# matplotlib's tab10, as the flight report's plots colour vehicle k (``C{k % 10}``)
PALETTE: tuple[tuple[float, float, float], ...] = (
    (0.122, 0.467, 0.706), (1.0, 0.498, 0.055), (0.173, 0.627, 0.173), (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741), (0.549, 0.337, 0.294), (0.890, 0.467, 0.761), (0.498, 0.498, 0.498),
    (0.737, 0.741, 0.133), (0.090, 0.745, 0.812),
)

_LAW_PHASES = frozenset({"FORMATION", "OFFBOARD"})
_HOLD_PHASES = frozenset({"TAKEOFF", "READY", "SAFE_HOLD"})
_IDLE_PHASES = frozenset({"WAIT_LINK", "PRESTREAM", "ARMING", "LANDING", "DONE"})
_FINAL_PHASES = frozenset({"DONE", "FAILED"})  # the process stops publishing: judged by phase, never stale


def vehicle_health(phase: str, failed: bool = False, stale: bool = False) -> Health:
    """A vehicle's health from its mission phase (``mission.Phase`` value).

    Args:
        phase: the phase its node or its state message shows.
        failed: its mission recorded a failure (LANDING or DONE then count as failed).
        stale: its state message is older than the staleness bound (ignored in a final phase).
    """
    if stale and phase not in _FINAL_PHASES:
        return Health.FAILED
    if phase in _LAW_PHASES:
        return Health.LAW
    if phase in _HOLD_PHASES:
        return Health.HOLDING
    if phase in _IDLE_PHASES:
        return Health.FAILED if failed and phase in ("LANDING", "DONE") else Health.IDLE
    return Health.FAILED  # FAILED, EXTERNAL, or a phase this package does not know


def worse(a: Health, b: Health) -> Health:
    """The worse of two healths (failed > holding > idle > law)."""
    return a if SEVERITY[a] >= SEVERITY[b] else b


def vehicle_colour(k: int, alpha: float = 1.0) -> Rgba:
    """Vehicle k's colour (the plots' ``C{k % 10}``) with opacity ``alpha``."""
    r, g, b = PALETTE[k % len(PALETTE)]
    return r, g, b, alpha


@dataclass(frozen=True)
class VehicleView:
    """One drawn vehicle, in NED (the package's frame; the specs are ENU).

    Attributes:
        id: vehicle id k (0 < k < EDGE_ID_BASE); role: ``leader`` or ``follower``; phase: its mission phase.
        health: see :func:`vehicle_health`.
        p: position (3,) [m, NED], None before its first motion-capture sample (then nothing of it is drawn but
            its slot).
        R: attitude (3, 3) FRD -> NED, None when unknown (the body is drawn level).
        slot: desired position p_k*(t) (3,) [m, NED], None when unknown.
    """

    id: int
    role: str
    phase: str
    health: Health
    p: Vec3 | None
    R: tuple[Vec3, Vec3, Vec3] | None = None
    slot: Vec3 | None = None


@dataclass(frozen=True)
class EdgeView:
    """A sensing edge: follower ``follower`` measures the bearing to ``neighbour``.

    Attributes:
        p_follower, p_neighbour: positions (3,) [m, NED]; health: the worse of the two ends.
    """

    follower: int
    neighbour: int
    p_follower: Vec3
    p_neighbour: Vec3
    health: Health


@dataclass(frozen=True)
class FormationView:
    """What belongs to the whole formation (drawn by whoever hosts the leader).

    Attributes:
        geofence_min, geofence_max: the allowed box's corners (3,) [m, NED].
        leader_path: the leader's desired positions ahead, (k, 3) [m, NED] as rows; empty: not drawn.
    """

    geofence_min: Vec3
    geofence_max: Vec3
    leader_path: tuple[Vec3, ...] = ()


@dataclass(frozen=True)
class MarkerSpec:
    """One marker, ready to copy into a visualization_msgs/Marker (frame ``WORLD_FRAME``, ENU/FLU, metres).

    Attributes:
        ns, id: the key (stable across messages). kind: the marker type.
        position: pose position (3,) [m, ENU]; orientation: pose quaternion (x, y, z, w), ENU/FLU.
        scale: the type's scale (3,) [m] (diameters; line width in x; text height in z; arrow from points:
            shaft diameter, head diameter, head length).
        colour: RGBA in [0, 1].
        points: line or arrow points, each (3,) [m, ENU]; text: the label of a text marker.
    """

    ns: str
    id: int
    kind: Kind
    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    scale: Vec3 = (1.0, 1.0, 1.0)
    colour: Rgba = (1.0, 1.0, 1.0, 1.0)
    points: tuple[Vec3, ...] = field(default=())
    text: str = ""

    @property
    def key(self) -> Key:
        """(namespace, id)."""
        return self.ns, self.id


def enu(p_ned: Sequence[float]) -> Vec3:
    """A NED position (3,) [m] in ENU: ``[y, x, -z]``."""
    x, y, z = p_ned
    return float(y), float(x), -float(z)


def quat_xyzw_enu_flu(R_ned_frd: Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """The ENU/FLU quaternion (x, y, z, w) of an FRD -> NED attitude (3, 3)."""
    w, x, y, z = rotmat_rows_to_quat_wxyz(rot_rows_enu_flu_to_ned_frd(R_ned_frd))  # the map is its own inverse
    return x, y, z, w


def edge_id(follower: int, neighbour: int) -> int:
    """The id of edge ``follower`` -> ``neighbour`` in the ``edge`` namespace."""
    return follower * EDGE_ID_BASE + neighbour


def leader_path(trajectory: FormationTrajectory, leader_id: int, t_formation: float,
                horizon_s: float = LOOKAHEAD_S, n: int = LOOKAHEAD_POINTS) -> tuple[Vec3, ...]:
    """The leader's desired positions at ``t_formation`` + [0, horizon_s] ([s], n points), as NED rows [m]."""
    t = t_formation + np.linspace(0.0, horizon_s, n)
    p, _, _, _ = trajectory.sample_many(t)
    col = trajectory.ids.index(leader_id)
    return tuple((float(x), float(y), float(z)) for x, y, z in p[:, col, :])


def _box_edges(lo: Vec3, hi: Vec3) -> tuple[Vec3, ...]:
    """The 12 edges of an axis-aligned NED box as 24 ENU points (LINE_LIST pairs)."""
    corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    out: list[Vec3] = []
    for a in range(8):
        for b in range(a + 1, 8):
            if sum(ca != cb for ca, cb in zip(corners[a], corners[b], strict=True)) == 1:
                out += [enu(corners[a]), enu(corners[b])]
    return tuple(out)


def _distance(a: Sequence[float], b: Sequence[float]) -> float:
    return math.dist(a, b)


def vehicle_markers(v: VehicleView, collision_radius: float, near: bool) -> list[MarkerSpec]:
    """The markers of one vehicle: body, heading, label, slot, slot error, collision sphere.

    Args:
        v: the vehicle.
        collision_radius: r + eps1 [m]; 0 or less: no collision sphere.
        near: a neighbour it senses is within ``collision_radius`` (the term acts): the sphere is drawn brighter.
    """
    out: list[MarkerSpec] = []
    k = v.id
    if v.slot is not None:
        out.append(MarkerSpec("slot", k, Kind.SPHERE, position=enu(v.slot), scale=(SLOT_DIAMETER,) * 3,
                              colour=vehicle_colour(k, 0.5)))
    if v.p is None:
        return out
    p = enu(v.p)
    q = quat_xyzw_enu_flu(v.R) if v.R is not None else (0.0, 0.0, 0.0, 1.0)
    out += [
        MarkerSpec("body", k, Kind.CYLINDER, position=p, orientation=q,
                   scale=(BODY_DIAMETER, BODY_DIAMETER, BODY_THICKNESS), colour=vehicle_colour(k)),
        MarkerSpec("heading", k, Kind.ARROW, position=p, orientation=q,
                   scale=(HEADING_LENGTH, 0.03, 0.03), colour=vehicle_colour(k)),
        MarkerSpec("label", k, Kind.TEXT_VIEW_FACING, position=(p[0], p[1], p[2] + LABEL_RISE),
                   scale=(0.0, 0.0, LABEL_HEIGHT), colour=HEALTH_COLOURS[v.health], text=f"{v.role} {k}\n{v.phase}"),
    ]
    if v.slot is not None:
        out.append(MarkerSpec("slot_error", k, Kind.LINE_LIST, scale=(LINE_WIDTH * 0.5, 0.0, 0.0),
                              colour=vehicle_colour(k, 0.8), points=(p, enu(v.slot))))
    if collision_radius > 0.0:
        d = 2.0 * collision_radius
        out.append(MarkerSpec("collision", k, Kind.SPHERE, position=p, scale=(d, d, d),
                              colour=(1.0, 0.3, 0.1, 0.35) if near else (0.6, 0.6, 0.8, 0.12)))
    return out


def edge_marker(e: EdgeView) -> MarkerSpec:
    """The arrow of one sensing edge, follower -> neighbour, coloured by its health."""
    return MarkerSpec("edge", edge_id(e.follower, e.neighbour), Kind.ARROW, scale=(EDGE_SHAFT, EDGE_HEAD, EDGE_HEAD),
                      colour=HEALTH_COLOURS[e.health], points=(enu(e.p_follower), enu(e.p_neighbour)))


def formation_markers(f: FormationView) -> list[MarkerSpec]:
    """The geofence box and the leader's path ahead."""
    out = [MarkerSpec("geofence", 0, Kind.LINE_LIST, scale=(LINE_WIDTH, 0.0, 0.0), colour=(0.3, 0.3, 0.3, 0.8),
                      points=_box_edges(f.geofence_min, f.geofence_max))]
    if len(f.leader_path) >= 2:
        out.append(MarkerSpec("leader_path", 0, Kind.LINE_STRIP, scale=(LINE_WIDTH, 0.0, 0.0),
                              colour=vehicle_colour(1, 0.9), points=tuple(enu(p) for p in f.leader_path)))
    return out


def scene_markers(vehicles: Iterable[VehicleView], edges: Iterable[EdgeView], collision_radius: float,
                  formation: FormationView | None = None) -> list[MarkerSpec]:
    """Every marker of one message: the vehicles, their sensing edges and (if given) the formation's.

    Args:
        vehicles: the drawn vehicles (ids below ``EDGE_ID_BASE``).
        edges: the drawn sensing edges (their followers among ``vehicles``).
        collision_radius: r + eps1 [m] (the collision term acts inside it).
        formation: the geofence and the leader's path; None: not drawn here.

    Raises:
        ValueError: a vehicle id outside 1..EDGE_ID_BASE-1 (its edge ids would collide).
    """
    edges = list(edges)
    near: dict[int, bool] = {}
    for e in edges:
        near[e.follower] = near.get(e.follower, False) or _distance(e.p_follower, e.p_neighbour) < collision_radius
    out: list[MarkerSpec] = []
    for v in vehicles:
        if not 0 < v.id < EDGE_ID_BASE:
            raise ValueError(f"vehicle id {v.id}: marker ids need 0 < id < {EDGE_ID_BASE}")
        out += vehicle_markers(v, collision_radius, near.get(v.id, False))
    out += [edge_marker(e) for e in edges]
    if formation is not None:
        out += formation_markers(formation)
    return out


def removed_keys(previous: Iterable[Key], current: Iterable[Key]) -> list[Key]:
    """Keys drawn in the previous message and not in this one (each gets a DELETE), sorted."""
    return sorted(set(previous) - set(current))


def as_vec3(a: FloatArray | Sequence[float]) -> Vec3:
    """A 3-vector as a tuple of floats."""
    x, y, z = (float(c) for c in a)
    return x, y, z
