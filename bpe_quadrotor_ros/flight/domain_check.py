"""Whether a ROS domain is free of another formation before ``fly`` starts one on it.

Two flights on one domain take each other's start time, states and land-all (the formation's topics carry no
flight id). ``fly`` leases its domain under a host-wide lock, which keeps its own flights apart, but a flight
started by hand (``--domain-id``), on another machine of the network, or by a ROS install that does not take the
lock is seen only on the graph: this module joins the domain for a discovery period and lists the formation
topics already there. Discovery on one machine takes well under a second; across a lab network it can take longer
(docs/security.md).
"""

from __future__ import annotations

import re
import time

import rclpy
from rclpy.context import Context

from bpe_quadrotor_ros.flight.launch_plan import flight_dds

DISCOVERY_S = 3.2  # [s, wall] how long the graph is watched: past one Fast DDS participant announcement period
# (3 s), since a loaded machine can miss the first announcements and then discovers a peer only at the next
ENDPOINTS_S = 3.0  # [s, wall] more, once another node is seen: its topics come after it (the endpoint discovery)
# Topics of a formation (a flight's own, whatever its layout) and of its lockstep clock.
FORMATION_TOPIC = re.compile(r"^/(formation/.*|clock|lockstep/.*|vehicle\d+/(state|mocap/.*|control/terms))$")


def formation_topics(domain_id: int, wait_s: float = DISCOVERY_S, dds: str | None = None) -> list[str]:
    """The formation topics that some participant of ``domain_id`` has, seen within ``wait_s`` [s] (sorted).

    A node seen without topics gets :data:`ENDPOINTS_S` more (DDS announces a participant before its endpoints, and
    a loaded machine can take seconds between the two). Returns early once a topic is seen. Never raises: a domain
    that cannot be joined gives an empty list (the flight then fails at its own start with the middleware's reason).
    ``dds``: as for ``launch_plan.flight_dds`` (fly passes its flight's, before any other participant of its own).
    """
    # Discover as the flight's processes will (``launch_plan.flight_dds``, read when the participant is made; fly's
    # monitor takes the same): a formation they cannot reach is none of theirs, and localhost peers are found at
    # once, not at the next multicast announcement.
    context = Context()
    found: set[str] = set()
    try:
        with flight_dds(dds):
            rclpy.init(context=context, domain_id=domain_id)
            node = rclpy.create_node("fly_domain_check", context=context, start_parameter_services=False,
                                     enable_rosout=False)
        try:
            deadline = time.monotonic() + wait_s
            extended = False
            while not found and time.monotonic() < deadline:
                found = {name for name, _ in node.get_topic_names_and_types() if FORMATION_TOPIC.match(name)}
                if not found and not extended and any(
                        name != node.get_name() for name, _ in node.get_node_names_and_namespaces()):
                    extended, deadline = True, deadline + ENDPOINTS_S
                if not found:
                    time.sleep(0.05)
        finally:
            node.destroy_node()
    except Exception:  # noqa: BLE001 - a check, not the flight: the flight reports a middleware failure itself
        return sorted(found)
    finally:
        rclpy.try_shutdown(context=context)
    return sorted(found)


def busy_reason(domain_id: int, topics: list[str]) -> str:
    """The one-line refusal naming the topics found."""
    shown = ", ".join(topics[:5]) + (f" and {len(topics) - 5} more" if len(topics) > 5 else "")
    return (f"ROS domain {domain_id} is in use by another formation ({shown}): two flights on one domain take "
            f"each other's start, states and land-all; stop that flight or pick another --domain-id")
