"""The arena's simulated onboard cameras: one :class:`~bpe_quadrotor_ros.sim.camera.CameraSet` per sensing vehicle.

Built from the experiment file's ``cameras`` section (docs/cameras.md): every vehicle with neighbours carries the
section's camera set and publishes a bearing to each neighbour it sees. The mock steps them with the true states of
the vehicles it simulates; a neighbour simulated elsewhere (``ids`` a subset; ``mock_vehicle``) is known through
:meth:`FleetCameras.set_remote` (its motion capture), or never seen.

Pure (no ROS): the nodes publish the detections (``ros_io.fill_bearing``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from bpe_quadrotor_ros.config.schema import CameraConfig, FormationConfig
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import ConfigError, InputError
from bpe_quadrotor_ros.sim.camera import CameraSet, CameraSpec, Detection


def camera_specs(c: CameraConfig) -> tuple[CameraSpec, ...]:
    """The camera set of the experiment's ``cameras`` section, one spec per mount.

    Raises:
        ConfigError: a value the camera model refuses.
    """
    try:
        return tuple(CameraSpec(yaw_deg=y, pitch_deg=p, hfov_deg=c.hfov_deg, vfov_deg=c.vfov_deg, range_m=c.range_m,
                                rate_hz=c.rate_hz, width_px=c.width_px, pixel_std_px=c.pixel_std_px,
                                latency_s=c.latency_s, dropout=c.dropout) for y, p in c.mounts)
    except InputError as exc:
        raise ConfigError(f"cameras: {exc}") from None


@dataclass(frozen=True)
class CameraPlan:
    """Who carries cameras and whom they report: ``edges`` (observer, target) pairs, the set, the seed."""

    edges: tuple[tuple[int, int], ...]
    specs: tuple[CameraSpec, ...]
    body_radius_m: float
    seed: int
    all_ids: tuple[int, ...] = ()  # every vehicle of the experiment (occluders and targets)

    def others(self, ids: Sequence[int]) -> tuple[int, ...]:
        """Every vehicle of the experiment not among ``ids`` (simulated elsewhere), sorted."""
        return tuple(sorted(set(self.all_ids) - set(ids)))

    @property
    def observers(self) -> tuple[int, ...]:
        """Ids of the vehicles that publish bearings, in order."""
        return tuple(sorted({i for i, _ in self.edges}))


def camera_plan(cfg: FormationConfig | None, ids: Sequence[int], seed: int) -> CameraPlan | None:
    """The camera plan for the vehicles ``ids`` simulated here, or None (no experiment, or no ``cameras``)."""
    if cfg is None or not cfg.cameras.enabled:
        return None
    edges = tuple((int(a.id), int(j)) for a in cfg.agents if int(a.id) in ids for j in a.neighbours)
    return CameraPlan(edges, camera_specs(cfg.cameras), float(cfg.cameras.body_radius_m), seed,
                      tuple(int(a.id) for a in cfg.agents))


class FleetCameras:
    """Every observer's camera set, stepped together with the true states.

    Args:
        plan: from :func:`camera_plan`.
        seen: ids of every vehicle that can appear in an image (occluders included).
    """

    def __init__(self, plan: CameraPlan, seen: Iterable[int]) -> None:
        self.plan = plan
        self.sets = {i: CameraSet(i, plan.specs, [j for k, j in plan.edges if k == i], plan.seed, plan.body_radius_m)
                     for i in plan.observers}
        self._remote: dict[int, FloatArray] = {}
        self.seen = tuple(seen)
        self.published = 0

    def set_remote(self, vid: int, p: FloatArray) -> None:
        """The latest position ``p`` (3,) [m, NED] of a vehicle simulated elsewhere."""
        if math.isfinite(float(np.sum(p))):
            self._remote[vid] = np.asarray(p, dtype=np.float64)

    def step(self, now: float, states: Mapping[int, tuple[FloatArray, FloatArray]]) -> list[Detection]:
        """Detections due by ``now`` [s]; ``states``: id -> (p (3,) [m, NED], R (3, 3) FRD -> NED) of the vehicles
        simulated here."""
        positions = {**self._remote, **{k: p for k, (p, _) in states.items()}}
        out: list[Detection] = []
        for i, cams in self.sets.items():
            if i in states:
                out += cams.step(now, positions, states[i][1])
        self.published += len(out)
        return out
