"""What the agent nodes use of the vehicle link, as typed protocols.

``mavlink.link.VehicleLink`` is the real implementation; the in-process node tests inject a fake with the same
surface. Every call returns at once: commands give a :class:`PendingLike` the node's tick polls.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from bpe_quadrotor_ros.config.schema import AgentConfig
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.ros.params import NodeParams


class LinkStatusLike(Protocol):
    """The vehicle as its heartbeat shows it."""

    @property
    def alive(self) -> bool: ...
    @property
    def armed(self) -> bool: ...
    @property
    def mode(self) -> str: ...
    @property
    def landed_state(self) -> int: ...  # MAV_LANDED_STATE (0: undefined)


class CommandResultLike(Protocol):
    """How a command ended; ``str()`` gives the reason."""

    @property
    def ok(self) -> bool: ...


class PendingLike(Protocol):
    """A command in flight: ``done`` once acknowledged, refused or timed out; then ``result``."""

    @property
    def done(self) -> bool: ...
    @property
    def result(self) -> CommandResultLike | None: ...


class SetpointReportLike(Protocol):
    """What happened to one setpoint: ``clipped`` when the thrust curve clipped the request."""

    @property
    def clipped(self) -> bool: ...


class VehicleLinkLike(Protocol):
    """The link's surface the nodes use."""

    def start(self) -> None: ...
    def close(self) -> None: ...
    @property
    def status(self) -> LinkStatusLike: ...
    def send_rates_thrust(self, omega_frd: FloatArray, thrust_n: float) -> SetpointReportLike: ...
    def arm(self) -> PendingLike: ...
    def takeoff(self, altitude_amsl_m: float = math.nan) -> PendingLike: ...
    def land(self) -> PendingLike: ...
    def set_mode(self, name: str) -> PendingLike: ...


class LinkFactory(Protocol):
    """Builds a node's vehicle link (:func:`default_link_factory`; tests give fakes). With ``clock`` (simulated
    time), the node drives the link from its tick on that clock (``service()``)."""

    def __call__(self, params: NodeParams, agent: AgentConfig, log: Callable[[str], None], *,
                 clock: Callable[[], float] | None = None) -> VehicleLinkLike: ...


def default_link_factory(params: NodeParams, agent: AgentConfig, log: Callable[[str], None],
                         clock: Callable[[], float] | None = None) -> VehicleLinkLike:
    """The real MAVLink link to this vehicle (PX4, PX4 SITL or the mock), signed when the node has a key.

    ``clock``: the time source [s] of the link's decisions (heartbeat-alive, command and stream timeouts); the
    node's ROS clock under simulated time, and the link is then driven by the node's tick (``service()``, no
    threads: what a tick sees does not depend on thread timing). None: the monotonic clock and the link's threads.
    """
    from bpe_quadrotor_ros.mavlink.link import VehicleLink

    if clock is None:
        return VehicleLink(
            params.mavlink_endpoint, px4.system_id_for(params.vehicle_id), agent.vehicle.thrust_curve, logger=log,
            signing_key=params.signing_key,
        )
    return VehicleLink(
        params.mavlink_endpoint, px4.system_id_for(params.vehicle_id), agent.vehicle.thrust_curve, logger=log,
        signing_key=params.signing_key, clock=clock, driven=True,
    )


class FailedResult:
    """The result of a command the link refused to send: not ok, with the reason."""

    ok = False

    def __init__(self, reason: str) -> None:
        self.reason = reason

    def __str__(self) -> str:
        return self.reason


class FailedCommand:
    """A command the link refused to send (closed link, bad argument): done at once, not ok, with the reason."""

    done = True

    def __init__(self, reason: str) -> None:
        self.result: CommandResultLike | None = FailedResult(reason)
