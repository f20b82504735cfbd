#!/usr/bin/env python3
"""Cost of one follower control tick, in-process (no ROS spin): median and p99 in microseconds, per stage.

A tick is what the follower node does between its timer firing and the setpoint leaving, in the node's order:
  1. convert   the newest motion-capture samples -> NED, own + neighbours': the node takes them serialised (raw
               CDR, ``nodes/measurements.py``) and decodes them with ``ros_io.pose_cdr_to_ned`` and
               ``ros_io.twist_cdr_to_ned``; the bench serialises its messages once (``rclpy.serialization``)
  2. measure   ``MeasurementStore.relative``'s ``nodes.measurements.relative_rows``: bearings and distances of
               ``p_j - p_i``, relative velocities ``v_j - v_i``, as ``(k, 3)`` and ``(k,)`` arrays
  3. desired   the desired trajectory at t: ``FormationTrajectory.sample_agents(t, (i, *neighbours))``
               (``--all-rows``: ``sample(t)`` of every agent, for comparison)
  4. law       ``control.law.relative_desired`` and ``control.law.follower_command``
  5. send      ``VehicleLink.send_rates_thrust``: the setpoint's checks, the thrust curve and the MAVLink
               SET_ATTITUDE_TARGET frame, over a transport that drops the bytes

    python scripts/bench_tick.py [--config paper_flight] [--follower 3] [--n 5000] [--all-rows] [--write-docs [PATH]]

``--write-docs`` writes the table into its section of docs/measurements.md (``tick_cost``, ``tick_cost_all_rows``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geometry_msgs.msg import PoseStamped, TwistStamped  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from bpe_quadrotor_ros.config.paths import resolve_config  # noqa: E402
from bpe_quadrotor_ros.config.yaml_loader import load_config  # noqa: E402
from bpe_quadrotor_ros.control.geometry import rotmat_from_euler_zyx  # noqa: E402
from bpe_quadrotor_ros.control.law import follower_command, relative_desired  # noqa: E402
from bpe_quadrotor_ros.mavlink.link import VehicleLink  # noqa: E402
from bpe_quadrotor_ros.nodes.measurements import relative_rows  # noqa: E402
from bpe_quadrotor_ros.ros.io import fill_pose, fill_twist, pose_cdr_to_ned, twist_cdr_to_ned  # noqa: E402

WARMUP = 500  # ticks run before timing starts
STAGES = (
    ("convert", "ROS msg -> NED"),
    ("measure", "bearings, distances, v_ij"),
    ("desired", "desired trajectory sample"),
    ("law", "relative_desired + law"),
    ("send", "thrust curve + MAVLink encode"),
    ("tick", "whole tick"),
)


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
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n", 1)[0])
    ap.add_argument("--config", default="paper_flight")
    ap.add_argument("--follower", type=int, default=3, help="follower id (3: two neighbours in paper_flight)")
    ap.add_argument("--n", type=int, default=5000, help="timed ticks")
    ap.add_argument("--all-rows", action="store_true", help="sample every agent's row (trajectory.sample(t))")
    ap.add_argument("--write-docs", type=Path, nargs="?", default=None, metavar="PATH",
                    const=Path(__file__).resolve().parents[1] / "docs" / "measurements.md",
                    help="write the table into its section of docs/measurements.md (or PATH)")
    args = ap.parse_args()

    cfg = load_config(resolve_config(args.config))
    agent = cfg.agent(args.follower)
    vid, nbrs = agent.id, tuple(agent.neighbours)
    rows = (vid, *nbrs)  # the rows a follower needs: its own, then its neighbours'
    all_ids = tuple(a.id for a in cfg.agents)
    gains, mass, collision, limits = agent.gains, agent.vehicle.mass, cfg.collision, cfg.limits
    yaw_ref = math.radians(agent.yaw_deg)
    traj = cfg.trajectory
    rng = np.random.default_rng(0)
    p_now, v_now, _, _ = traj.sample(5.0)
    poses, twists = {}, {}  # serialised, as the node's raw subscriptions take them
    for k in rows:
        R = rotmat_from_euler_zyx(0.05, -0.03, 0.2)
        pose_msg, twist_msg = PoseStamped(), TwistStamped()
        pose_msg.header.frame_id = twist_msg.header.frame_id = "world"
        poses[k] = serialize_message(fill_pose(pose_msg, p_now[k - 1] + 0.05 * rng.standard_normal(3), R))
        twists[k] = serialize_message(fill_twist(twist_msg, v_now[k - 1], np.zeros(3)))
    transport = _NullTransport()
    link = VehicleLink("udpin:127.0.0.1:0", vid, agent.vehicle.thrust_curve, transport=transport)
    link.start()
    names = [name for name, _ in STAGES]
    ns = np.zeros((args.n, len(names)), dtype=np.int64)
    clock = time.perf_counter_ns
    try:
        for it in range(args.n + WARMUP):
            t = 5.0 + it / cfg.rates.control_hz
            t0 = clock()
            # 1. the node decodes each newest serialised sample once, at the tick
            pose = {j: pose_cdr_to_ned(poses[j]) for j in rows}
            vel = {j: twist_cdr_to_ned(twists[j]) for j in rows}
            t1 = clock()
            # 2. measurements (MeasurementStore.relative): own position only forms the bearings
            p_i, R_i = pose[vid]
            v_i = vel[vid]
            g, v_ij, d = relative_rows(p_i, v_i, [pose[j][0] for j in nbrs], [vel[j] for j in nbrs])
            t2 = clock()
            # 3. desired trajectory: own row + neighbours' rows only (or all of them)
            if args.all_rows:
                p_s, v_s, a_s, j_s = traj.sample(t)
                ids, own = all_ids, vid - 1
            else:
                p_s, v_s, a_s, j_s = traj.sample_agents(t, rows)
                ids, own = rows, 0
            t3 = clock()
            # 4. the law
            pij_s, vij_s = relative_desired(vid, nbrs, ids, p_s, v_s)
            out = follower_command(
                g, v_ij, d, R_i, pij_s, vij_s, a_s[own], j_s[own], gains, mass, collision, limits, yaw_ref
            )
            t4 = clock()
            # 5. the setpoint
            link.send_rates_thrust(out.omega, out.thrust)
            t5 = clock()
            if it >= WARMUP:
                ns[it - WARMUP] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t5 - t0)
    finally:
        link.close()
    mode = "all rows: sample(t)" if args.all_rows else f"rows {list(rows)}: sample_agents(t, rows)"
    print(
        f"follower tick cost ({args.config}, follower {vid}, {len(nbrs)} neighbours, {args.n} ticks, "
        f"{transport.bytes // (args.n + WARMUP)} bytes/setpoint; desired {mode})"
    )
    us = ns / 1e3
    docs = ["| stage | median [us] | p99 [us] |", "|---|---|---|"]
    for col, (_, label) in enumerate(STAGES):
        x = us[:, col]
        print(f"  {label:32s} median {np.median(x):7.1f} us   p99 {np.percentile(x, 99):7.1f} us")
        docs.append(f"| {label} | {np.median(x):.0f} | {np.percentile(x, 99):.0f} |")
    if args.write_docs:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        name = "tick_cost" + ("_all_rows" if args.all_rows else "")
        write_measurement(args.write_docs, name, "\n".join(docs), command_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
