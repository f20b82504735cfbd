"""A formation split over two computers, in lockstep, flies the same flight bit for bit as one computer does.

Topology (test/netns.py), named after the test's leased ROS domain d: three network namespaces on one bridge, as
three computers on one subnet: ``fleet`` runs ``mock_fleet`` (the lockstep clock owner; every vehicle's MAVLink
endpoint bound to the fleet's own address, ``mavlink_address``) and a recorder; ``a`` and ``b`` run the
``formation`` processes. DDS over UDP only (no shared memory between computers), discovery over the subnet
(multicast crosses the bridge). Each controller node reaches its vehicle across the subnet with its own
``mavlink_endpoint`` = ``udpout:FLEET:14580+k-1+o`` (a ``--params-file`` section per node name, one file for every
host): the link speaks first and the mock latches onto it, as PX4 does.

The same short ``paper_flight`` (``DURATION_S`` of formation), in lockstep, flown twice on the same topology:

1. one computer: ``formation`` (vehicles 1, 2, 3) on ``a``;
2. two computers: ``formation -p ids:=[1,2]`` on ``a`` and ``formation -p ids:=[3]`` on ``b``; the clock owner
   waits for each vehicle's answer from whichever host flies it.

Asserted: every controller process completes its missions (exit 0, no traceback), the fleet logged no lockstep
fault, and the two recordings agree bit for bit: every motion-capture sample (pose and twist of every vehicle, by
its stamp: the vehicles' states) and every control-terms message (by its tick time: phase, stream, every term of
the law, the body rates and thrust sent, the errors, the bearings) that both recorded is the same bytes; both
cover the flight (each recording shares at least ``COVER`` of its samples with the other, and the followers'
terms include the formation phase). Left out of the terms, as no part of the flight: the fields measured on the
wall clock (:data:`WALL_CLOCK_TERMS`), and ``t_formation`` before the formation start. A message reaches the nodes
of its own process at the tick it was sent (the host ticks them in id order) and those of another host at the
next one, so a follower on ``b`` learns the start time (announced ``start_delay_s`` ahead) one tick later than in
one process; nothing it does depends on that before the start.

Skips, saying why, where network namespaces cannot be made (not Linux, not root, no ``ip``, or the kernel refuses).
Every process is started in a session of its own and ended by its pid (``reaper``); the namespaces, links and bridge
are removed however the test ends.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import pytest
from harness import Allocator, Reaper, wait_for
from netns import hosts_or_skip, topology_names

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.fly_cli import child_environment, lockstep_result
from bpe_quadrotor_ros.flight.launch_plan import LaunchPlan, ProcessSpec, plan_formation
from bpe_quadrotor_ros.mavlink.px4 import sitl_ports
from bpe_quadrotor_ros.ros.lockstep import CLOCK_LOCKSTEP

pytestmark = [pytest.mark.flight, pytest.mark.slow]

pytest.importorskip("mcap.reader")

DURATION_S = 4.0  # [s, simulated] formation phase
IDS = (1, 2, 3)
SPLIT = {"a": (1, 2), "b": (3,)}  # controller host -> the vehicles it flies in the split flight
HOSTS = {"fleet": 2, "a": 11, "b": 12}  # namespace -> last byte of its address
FLIGHT_TIMEOUT_S = 300.0  # [s, wall] a loaded machine is slow, never wrong
READY_TIMEOUT_S = 60.0  # [s, wall] the fleet binds its endpoints and starts its clock
STOP_TIMEOUT_S = 30.0  # [s, wall] the fleet and the recorder end after SIGINT
COVER = 0.9  # share of each recording's samples that the other one holds too
STAMPED = ("/vehicle{k}/mocap/pose", "/vehicle{k}/mocap/twist")  # std_msgs/Header first: key (sec, nanosec)
TERMS = "/vehicle{k}/control/terms"  # ControlTerms: float64 t first, then t_formation (NaN before the start)
# ControlTerms fields measured on the wall clock (how fast the machine ran the tick), not part of the flight.
WALL_CLOCK_TERMS = ("tick_lateness_s", "late", "late_ticks", "tick_period_s", "newest_pose_age_s",
                    "oldest_pose_age_s")


def _names(domain: int) -> tuple[str, str]:
    """(name prefix of the namespaces and links, subnet) of the topology of ``domain``."""
    return topology_names("bpm", 198, domain)


@pytest.fixture
def hosts(ros_domain: int) -> Iterator[dict[str, str]]:
    with hosts_or_skip(*_names(ros_domain), HOSTS) as addrs:
        yield addrs


def _flown(data: bytes) -> str:
    """A control-terms message as the flight made it: every field, the wall-clock measurements zeroed, and
    ``t_formation`` only from the formation start on (before it, NaN: see the module docstring). As the message's
    repr, which gives every float exactly (shortest round trip; a serialisation would add uninitialised padding)."""
    from bpe_quadrotor_interfaces.msg import ControlTerms
    from rclpy.serialization import deserialize_message

    msg = deserialize_message(data, ControlTerms)
    for name in WALL_CLOCK_TERMS:
        setattr(msg, name, type(getattr(msg, name))())
    if not msg.t_formation >= 0.0:
        msg.t_formation = math.nan
    return repr(msg)


def _read(path: Path) -> dict[str, dict[Any, Any]]:
    """The compared topics of a recording: topic -> {stamp or tick time: the sample as flown}."""
    from mcap.reader import make_reader

    wanted = {p.format(k=k) for k in IDS for p in (*STAMPED, TERMS)}
    out: dict[str, dict[Any, Any]] = {t: {} for t in wanted}
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            topic, data = channel.topic, bytes(message.data)
            if topic not in wanted:
                continue
            if topic.endswith("/control/terms"):  # float64 t first, after the 4-byte CDR encapsulation header
                out[topic][struct.unpack_from("<d", data, 4)[0]] = _flown(data)
            else:  # std_msgs/Header first: the stamp (sec, nanosec)
                out[topic][struct.unpack_from("<iI", data, 4)] = data
    return out


class Flight:
    """One lockstep flight on the topology: the fleet and the recorder on ``fleet``, the given formation processes
    on their hosts; every process registered with the test's reaper."""

    def __init__(self, out: Path, plan: LaunchPlan, reaper: Reaper, tag: str, fleet_ip: str) -> None:
        self.out, self.plan, self.reaper, self.tag, self.fleet_ip = out, plan, reaper, tag, fleet_ip
        self.logs = out / "logs"
        self.logs.mkdir(parents=True)
        # Separate computers: the plan's DDS is UDP over the subnet (dds="subnet").
        self.env = plan.environment(child_environment())
        self._files: list[IO[str]] = []

    def start(self, name: str, host: str, argv: Sequence[str]) -> subprocess.Popen[str]:
        log = (self.logs / f"{name}.log").open("w")
        self._files.append(log)
        proc = subprocess.Popen(["ip", "netns", "exec", f"{self.tag}_{host}", *argv], env=self.env, stdout=log,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        return self.reaper.add(proc)

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text(errors="replace")

    def fly(self, controllers: Sequence[tuple[str, ProcessSpec]]) -> dict[str, int | None]:
        """Fly: fleet, recorder, then ``(host, formation spec)`` each; wait until every controller process has
        ended, then stop the fleet and the recorder. Returns every process's exit code."""
        try:
            return self._fly(controllers)
        finally:
            for f in self._files:
                f.close()

    def _fly(self, controllers: Sequence[tuple[str, ProcessSpec]]) -> dict[str, int | None]:
        (mock,) = self.plan.mocks
        fleet = self.start("mock_fleet", "fleet", mock.command(sys.executable))
        # The fleet logs its clock once every endpoint is bound; the clock stays at 0 until every vehicle answered.
        wait_for(lambda: fleet.poll() is not None or "clock lockstep:" in self.log("mock_fleet"), READY_TIMEOUT_S,
                 "mock_fleet's clock (its 'clock lockstep:' line)", poll_s=0.05)
        assert fleet.poll() is None, f"mock_fleet exited: {self.log('mock_fleet')[-2000:]}"
        recorder = self.start("recorder", "fleet", [sys.executable, "-m", "bpe_quadrotor_ros.flight.recorder",
                                                    str(self.out / "flight.mcap"), "--ids", *map(str, IDS)])
        procs = {}
        for host, spec in controllers:
            params = self.logs / f"{spec.name}.params.yaml"
            params.write_text(spec.params_file_text())
            procs[spec.name] = self.start(spec.name, host, spec.command(sys.executable, str(params)))
        codes: dict[str, int | None] = {}
        deadline = time.monotonic() + FLIGHT_TIMEOUT_S
        for name, proc in procs.items():
            while name not in codes:
                try:
                    codes[name] = proc.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    assert fleet.poll() is None, f"mock_fleet exited in flight; logs in {self.logs}"
                    if time.monotonic() > deadline:
                        pytest.fail(f"{name} did not end within {FLIGHT_TIMEOUT_S:g} s; logs in {self.logs}")
        for name, proc in (("mock_fleet", fleet), ("recorder", recorder)):
            proc.send_signal(signal.SIGINT)
            try:
                codes[name] = proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                pytest.fail(f"{name} did not end within {STOP_TIMEOUT_S:g} s of SIGINT; logs in {self.logs}")
        return codes


def _check(flight: Flight, codes: dict[str, int | None]) -> None:
    """Every process ended cleanly, every mission completed, no lockstep fault."""
    for name, code in codes.items():
        assert code == 0, (name, codes, f"logs in {flight.logs}")
        assert "Traceback" not in flight.log(name), f"{name}: logs in {flight.logs}"
    text = "".join(flight.log(n) for n in codes if n.startswith("formation"))
    assert text.count("mission completed: DONE") == len(IDS), f"logs in {flight.logs}"
    # Each controller node reached its vehicle across the subnet, on the endpoint of its params-file section.
    assert text.count(f"endpoint udpout:{flight.fleet_ip}:") == len(IDS), f"logs in {flight.logs}"
    summary = lockstep_result(flight.logs / "mock_fleet.log")
    assert "error" not in summary and summary["fault_messages"] == [] and summary["faults"] == [], summary


def _plan(path: Path, domain: int, offset: int, fleet_ip: str) -> LaunchPlan:
    """The flight's plan: the fleet bound to its own address, each controller node speaking first to its vehicle
    there (the SITL port the mock binds)."""
    ctrl = {k: {"mavlink_endpoint": f"udpout:{fleet_ip}:{sitl_ports(k, offset)[0]}"} for k in IDS}
    return plan_formation(load_config(path), str(path), domain_id=domain, port_offset=offset, duration_s=DURATION_S,
                          dds="subnet",
                          clock=CLOCK_LOCKSTEP, mock_parameters={k: {"mavlink_address": fleet_ip} for k in IDS},
                          controller_parameters=ctrl)


def _split(spec: ProcessSpec, host: str, ids: Sequence[int]) -> ProcessSpec:
    """The formation process of ``host``, flying ``ids`` (``-p ids:=[...]``); the same params file for every host."""
    return dataclasses.replace(spec, name=f"formation_{host}", vehicle_ids=tuple(ids),
                               parameters=(*spec.parameters, ("ids", list(ids))))


def test_split_formation_flies_the_one_host_flight(hosts: dict[str, str], tmp_path: Path, ros_domain: int,
                                                   alloc: Allocator, reaper: Reaper) -> None:
    offset = alloc.port_offset(len(IDS))
    tag, _ = _names(ros_domain)
    plan = _plan(resolve_config("paper_flight").resolve(), ros_domain, offset, hosts["fleet"])
    (formation,) = plan.controllers
    one = Flight(tmp_path / "one_host", plan, reaper, tag, hosts["fleet"])
    _check(one, one.fly([("a", formation)]))
    two = Flight(tmp_path / "two_hosts", plan, reaper, tag, hosts["fleet"])
    _check(two, two.fly([(h, _split(formation, h, ids)) for h, ids in SPLIT.items()]))

    a, b = _read(one.out / "flight.mcap"), _read(two.out / "flight.mcap")
    for topic in sorted(a):
        common = sorted(set(a[topic]) & set(b[topic]))
        assert common, (topic, len(a[topic]), len(b[topic]))
        for n in (len(a[topic]), len(b[topic])):
            assert len(common) >= COVER * n, (topic, len(common), len(a[topic]), len(b[topic]))
        differ = [key for key in common if a[topic][key] != b[topic][key]]
        assert not differ, f"{topic}: {len(differ)} of {len(common)} samples differ, the first at {differ[0]!r}"
    for k in IDS[1:]:  # the followers flew the formation (t_formation set) in the compared ticks
        terms = a[TERMS.format(k=k)]
        flown = [key for key, text in terms.items() if "t_formation=nan" not in text]
        assert len(flown) > DURATION_S * 10, (k, len(flown))
