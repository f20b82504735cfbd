#!/usr/bin/env python3
"""Cost of one follower control tick, in-process (no ROS spin): median and p99 in microseconds.

A tick is what the follower does between its timer firing and the setpoint leaving:
  mocap messages -> NED (ros_io), bearings / distances / relative velocities, desired trajectory sample,
  the BPE law (``control.law.follower_command``), thrust curve conversion and MAVLink SET_ATTITUDE_TARGET
  encoding (``VehicleLink.send_rates_thrust`` over a transport that drops the bytes).

    python scripts/bench_tick.py [--config paper_flight] [--follower 3] [--n 5000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geometry_msgs.msg import PoseStamped, TwistStamped

from bpe_quadrotor_ros.config import load_config, resolve_config
from bpe_quadrotor_ros.control.geometry import rotmat_from_euler_zyx
from bpe_quadrotor_ros.control.law import follower_command, relative_desired
from bpe_quadrotor_ros.mavlink.link import VehicleLink
from bpe_quadrotor_ros.ros_io import fill_pose, fill_twist, pose_to_ned, twist_to_ned


class _NullTransport:
    """Counts bytes instead of sending them."""

    def __init__(self) -> None:
        self.bytes = 0

    def recv(self, timeout_s: float) -> bytes:
        time.sleep(timeout_s)
        return b""

    def send(self, data: bytes) -> bool:
        self.bytes += len(data)
        return True

    def close(self) -> None:
        pass


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--config", default="paper_flight")
    ap.add_argument("--follower", type=int, default=3, help="follower id (3: two neighbours in paper_flight)")
    ap.add_argument("--n", type=int, default=5000, help="timed ticks")
    args = ap.parse_args()

    cfg = load_config(resolve_config(args.config))
    agent = cfg.agent(args.follower)
    ids = [a.id for a in cfg.agents]
    rng = np.random.default_rng(0)
    p_now, v_now, _, _ = cfg.trajectory.sample(5.0)
    poses, twists = {}, {}
    for k in [agent.id, *agent.neighbours]:
        R = rotmat_from_euler_zyx(0.05, -0.03, 0.2)
        poses[k] = fill_pose(PoseStamped(), p_now[k - 1] + 0.05 * rng.standard_normal(3), R)
        twists[k] = fill_twist(TwistStamped(), v_now[k - 1], np.zeros(3))
    transport = _NullTransport()
    link = VehicleLink("udpin:127.0.0.1:0", agent.id, agent.vehicle.thrust_curve, transport=transport)
    link.start()
    seg = {"convert": [], "law": [], "send": [], "tick": []}
    try:
        for it in range(args.n + 500):
            t = 5.0 + it / cfg.rates.control_hz
            a = time.perf_counter_ns()
            p_i, R = pose_to_ned(poses[agent.id])
            v_i = twist_to_ned(twists[agent.id])
            pj = [pose_to_ned(poses[j])[0] for j in agent.neighbours]
            vj = [twist_to_ned(twists[j]) for j in agent.neighbours]
            b = time.perf_counter_ns()
            p_ij = np.array(pj) - p_i
            dist = np.linalg.norm(p_ij, axis=1)
            bearings = p_ij / dist[:, None]
            p_star, v_star, u_star, j_star = cfg.trajectory.sample(t)
            pij_s, vij_s = relative_desired(agent.id, agent.neighbours, ids, p_star, v_star)
            out = follower_command(
                bearings, np.array(vj) - v_i, dist, R, pij_s, vij_s, u_star[agent.id - 1], j_star[agent.id - 1],
                agent.gains, agent.vehicle.mass, cfg.collision, cfg.limits, np.radians(agent.yaw_deg),
            )
            c = time.perf_counter_ns()
            link.send_rates_thrust(out.omega, out.thrust)
            d = time.perf_counter_ns()
            if it >= 500:
                seg["convert"].append(b - a)
                seg["law"].append(c - b)
                seg["send"].append(d - c)
                seg["tick"].append(d - a)
    finally:
        link.close()
    print(f"follower tick cost ({args.config}, follower {agent.id}, {len(agent.neighbours)} neighbours, "
          f"{args.n} ticks, {transport.bytes // (args.n + 500)} bytes/setpoint)")
    for name, label in (("convert", "ROS msg -> NED"), ("law", "bearings + trajectory + law"),
                        ("send", "thrust curve + MAVLink encode"), ("tick", "whole tick")):
        x = np.array(seg[name]) / 1e3
        print(f"  {label:32s} median {np.median(x):7.1f} us   p99 {np.percentile(x, 99):7.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
