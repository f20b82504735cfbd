"""Onboard cameras that detect the other vehicles: pinhole projection, field of view, noise, latency, occlusion.

A vehicle carries a camera set (:class:`CameraSpec` each, mounted on the body FRD). At every frame (``rate_hz``) each
camera detects the vehicles inside its view: in front of it, inside the horizontal and vertical field of view, within
``range_m``, and not hidden behind another vehicle (a sphere of ``body_radius_m`` closer on the line of sight). A
detection is the target's centre projected through a pinhole camera with focal length ``f`` [px] (from the image
width and the horizontal field of view), plus Gaussian pixel noise of ``pixel_std_px`` on both image axes, back-
projected into a unit bearing in the world (NED). It is lost with probability ``dropout`` and published ``latency_s``
after the image time. A target seen by several cameras of the set is taken from the first in the list.

Camera frame: x along the optical axis, y to the right of the image, z down the image (FRD-like, so a forward camera
has the identity mount). Pixel coordinates (origin at the image centre): ``u = f y_c / x_c``, ``v = f z_c / x_c``.
A pixel error ``du`` turns into a bearing error of ``du / f`` rad at the image centre.

Randomness: vehicle k draws from ``default_rng([seed, k, 2])`` (the mock's motion capture uses ``[seed, k]`` and the
gusts ``[seed, k, 1]``), two normals and one uniform per target per frame, visible or not, in target order, so the
same seed and the same flight give the same detections.

Pure: numpy only, every step takes ``now``. RotorPy's ``PinholeCamera`` renders world features with occlusion by
boxes (scipy, optional torch); detecting point targets with sphere occlusion is a few lines of numpy, written here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import InputError

CAMERA_STREAM = 2  # third element of the per-vehicle seed sequence [seed, k, CAMERA_STREAM]


def mount_rotation(yaw_deg: float, pitch_deg: float = 0.0) -> FloatArray:
    """Camera -> body FRD rotation of a camera turned ``yaw_deg`` to the right and ``pitch_deg`` up [deg]."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    Rz = np.array([[math.cos(y), -math.sin(y), 0.0], [math.sin(y), math.cos(y), 0.0], [0.0, 0.0, 1.0]])
    # pitch up: the optical axis (first column) rises, towards -z (FRD): a positive rotation about body y
    Ry = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]])
    out: FloatArray = Rz @ Ry
    return out


@dataclass(frozen=True)
class CameraSpec:
    """One camera.

    Attributes:
        yaw_deg, pitch_deg: mount on the body FRD [deg]: turned right by yaw, up by pitch (0, 0: looking forward).
        hfov_deg, vfov_deg: full horizontal and vertical field of view [deg], in (0, 180).
        range_m: farthest detection [m].
        rate_hz: frame rate [Hz].
        width_px: image width [px]; the focal length is ``f = width_px / 2 / tan(hfov / 2)``.
        pixel_std_px: detection noise on each image axis, standard deviation [px].
        latency_s: image time to publication [s].
        dropout: probability that a detection of a visible target is lost, in [0, 1).
    """

    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    hfov_deg: float = 90.0
    vfov_deg: float = 60.0
    range_m: float = 10.0
    rate_hz: float = 30.0
    width_px: float = 640.0
    pixel_std_px: float = 1.0
    latency_s: float = 0.03
    dropout: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            "hfov_deg": 0.0 < self.hfov_deg < 180.0, "vfov_deg": 0.0 < self.vfov_deg < 180.0,
            "range_m": self.range_m > 0.0, "rate_hz": self.rate_hz > 0.0, "width_px": self.width_px > 0.0,
            "pixel_std_px": self.pixel_std_px >= 0.0, "latency_s": self.latency_s >= 0.0,
            "dropout": 0.0 <= self.dropout < 1.0,
            "yaw_deg": math.isfinite(self.yaw_deg), "pitch_deg": math.isfinite(self.pitch_deg),
        }
        for name, ok in checks.items():
            if not (ok and math.isfinite(getattr(self, name))):
                raise InputError(f"camera {name}: out of range or not finite, got {getattr(self, name)!r}")

    @property
    def focal_px(self) -> float:
        """Focal length f [px]."""
        return self.width_px / 2.0 / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def mount(self) -> FloatArray:
        """Camera -> body FRD rotation (3, 3)."""
        return mount_rotation(self.yaw_deg, self.pitch_deg)


@dataclass(frozen=True)
class Detection:
    """One published bearing.

    Attributes:
        observer, target: vehicle ids (the camera's and the detected one's).
        image_time: time the image was taken [s] (the bearing's stamp).
        publish_time: image_time + latency [s].
        g: (3,) unit bearing [NED] from the observer to the target, noisy.
    """

    observer: int
    target: int
    image_time: float
    publish_time: float
    g: FloatArray = field(repr=False)


def in_view(spec: CameraSpec, d_cam: FloatArray) -> FloatArray:
    """Which (m, 3) camera-frame vectors [m] lie inside the camera's view (front, field of view, range): (m,) bool."""
    x, y, z = d_cam[:, 0], d_cam[:, 1], d_cam[:, 2]
    th = math.tan(math.radians(spec.hfov_deg) / 2.0)
    tv = math.tan(math.radians(spec.vfov_deg) / 2.0)
    dist = np.linalg.norm(d_cam, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        out: FloatArray = (x > 0.0) & (np.abs(y) <= th * x) & (np.abs(z) <= tv * x) & (dist <= spec.range_m)
    return out


def occluded(p_obs: FloatArray, p_target: FloatArray, others: FloatArray, radius_m: float) -> bool:
    """Whether a sphere of ``radius_m`` [m] around one of ``others`` (m, 3) [m] hides ``p_target`` from ``p_obs``.

    A sphere hides the target when its centre lies between the two (projected on the line of sight) and within
    ``radius_m`` of the line.
    """
    if len(others) == 0 or radius_m <= 0.0:
        return False
    d = p_target - p_obs
    L = float(np.linalg.norm(d))
    if L == 0.0:
        return False
    u = d / L
    w = others - p_obs
    s = w @ u
    perp = np.linalg.norm(w - np.outer(s, u), axis=1)
    return bool(np.any((s > 0.0) & (s < L) & (perp < radius_m)))


class CameraSet:
    """The cameras of one vehicle, stepped with explicit times.

    Args:
        vehicle_id: the observer's id k (its random stream is ``default_rng([seed, k, 2])``).
        cameras: the set (at least one); frames are taken at the first camera's rate, by every camera at once.
        targets: ids this vehicle publishes bearings to (its neighbours).
        seed: the experiment's seed.
        body_radius_m: radius [m] of every vehicle as an occluder.
    """

    def __init__(self, vehicle_id: int, cameras: Sequence[CameraSpec], targets: Sequence[int], seed: int,
                 body_radius_m: float) -> None:
        if not cameras:
            raise InputError("camera set: at least one camera")
        self.vehicle_id = vehicle_id
        self.cameras = tuple(cameras)
        self.targets = tuple(targets)
        self.body_radius_m = float(body_radius_m)
        self.period_s = 1.0 / self.cameras[0].rate_hz
        self._mounts = [c.mount for c in self.cameras]
        self._rng = np.random.default_rng([seed, vehicle_id, CAMERA_STREAM])
        self._next_frame: float | None = None
        self._queue: list[Detection] = []
        self.frames = 0

    def _frame(self, now: float, positions: Mapping[int, FloatArray], R: FloatArray) -> None:
        p_i = positions[self.vehicle_id]
        ids = list(positions)
        for j in self.targets:
            noise = self._rng.standard_normal(2)
            lost = self._rng.random()
            if j not in positions:
                continue
            d_world = positions[j] - p_i
            others = np.array([positions[m] for m in ids if m not in (j, self.vehicle_id)]).reshape(-1, 3)
            if occluded(p_i, positions[j], others, self.body_radius_m):
                continue
            for spec, mount in zip(self.cameras, self._mounts, strict=True):
                R_wc = R @ mount  # camera -> world
                d_cam = R_wc.T @ d_world
                if not in_view(spec, d_cam[None, :])[0] or lost < spec.dropout:
                    continue
                f = spec.focal_px
                u = f * d_cam[1] / d_cam[0] + spec.pixel_std_px * noise[0]
                v = f * d_cam[2] / d_cam[0] + spec.pixel_std_px * noise[1]
                ray = np.array([1.0, u / f, v / f])
                g = R_wc @ (ray / np.linalg.norm(ray))
                self._queue.append(Detection(self.vehicle_id, j, now, now + spec.latency_s, g))
                break
        self.frames += 1

    def step(self, now: float, positions: Mapping[int, FloatArray], R: FloatArray) -> list[Detection]:
        """Take the frames due by ``now`` [s] (one per period at most; a late step skips the missed ones) with the
        true ``positions`` (id -> (3,) [m, NED], the observer's included) and the observer's attitude ``R`` (3, 3)
        FRD -> NED; return the detections whose publication time has come, oldest first."""
        if self._next_frame is None:
            self._next_frame = now
        if now >= self._next_frame:
            self._frame(now, positions, R)
            self._next_frame += self.period_s * max(1, math.floor((now - self._next_frame) / self.period_s) + 1)
        due = [d for d in self._queue if d.publish_time <= now]
        if due:
            self._queue = [d for d in self._queue if d.publish_time > now]
        return due
