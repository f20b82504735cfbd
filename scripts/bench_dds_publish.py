#!/usr/bin/env python3
"""What motion capture costs in DDS: CPU per published sample and per received one, on the flights' transport.

A fleet of n vehicles publishes, at 100 Hz, each vehicle's pose and twist on topics of their own (``mock_fleet``,
as a per-body motion-capture driver does): 2n samples per frame. This script publishes such frames (serialised
PoseStamped and TwistStamped, ``Publisher.publish(bytes)`` as ``mock_fleet`` does) for ``--seconds`` at
``--hz`` to ``--readers`` processes that take them at 33 Hz from polled subscriptions (as the ``formation`` host
and fly's recorder do), and measures from ``/proc`` the CPU of the publishing process and of each reader (every
thread: Python and the middleware's), less the same processes' CPU over an equal window without frames (the paced
loop, the polls and DDS's own housekeeping). For comparison the same bytes go out as one message per frame (a
geometry_msgs/PoseArray of 2n poses: the size of one frame of every body's pose and twist), the shape in which
some motion-capture drivers publish an arena (crazyswarm2's ``motion_capture_tracking``, mocap4r2).

Every run has its own ROS domain (the flights' host lock) and the flights' DDS set-up (UDP on 127.0.0.1 only,
``launch_plan.isolation_env``); the readers are ended by their PIDs.

    python scripts/bench_dds_publish.py [--vehicles 3 24] [--readers 0 1 2] [--seconds 6] [--write-docs [PATH]]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bpe_quadrotor_ros.flight.launch_plan import flight_environment, isolation_env  # noqa: E402
from bpe_quadrotor_ros.flight.runner import reserve_isolation  # noqa: E402

TICK_HZ = 33.0  # how often a reader takes what arrived (the control rate)
MATCH_TIMEOUT_S = 30.0


def cpu_s(pid: int) -> float:
    """CPU time [s] of process ``pid``, every live thread (``/proc/PID/task/*/schedstat``: nanoseconds, where
    ``stat`` counts in clock ticks of 10 ms)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            total += int((task / "schedstat").read_text().split()[0])
        except (OSError, IndexError, ValueError):  # the thread ended meanwhile
            pass
    return total * 1e-9


def topics(n: int, shape: str) -> list[tuple[str, str]]:
    """(topic, kind) of one frame: ``per-body`` 2n topics, ``frame`` one."""
    if shape == "frame":
        return [("/bench/mocap/frame", "frame")]
    return [t for k in range(1, n + 1) for t in ((f"/bench/vehicle{k}/pose", "pose"), (f"/bench/vehicle{k}/twist",
                                                                                          "twist"))]


def msg_type(kind: str) -> object:
    from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped

    return {"pose": PoseStamped, "twist": TwistStamped, "frame": PoseArray}[kind]


def reader(n: int, shape: str) -> int:
    """A reader process: polled subscriptions of the frame's topics, taken at TICK_HZ until stdin closes."""
    import threading

    import rclpy
    from rclpy.node import Node

    from bpe_quadrotor_ros.ros.io import SENSOR_QOS
    from bpe_quadrotor_ros.ros.polled import PolledGroup, PolledSubscription

    rclpy.init()
    node = Node("bench_dds_reader")
    group = PolledGroup()
    subs = [PolledSubscription(node, msg_type(kind), topic, SENSOR_QOS, group, raw=True)
            for topic, kind in topics(n, shape)]
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    print("ready", flush=True)
    taken = 0
    while not done.wait(1.0 / TICK_HZ):
        taken += sum(len(s.take_all()) for s in subs)
    print(f"taken {taken}", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def payloads(n: int, shape: str) -> list[bytes]:
    """The serialised messages of one frame, in publishing order."""
    from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped
    from rclpy.serialization import serialize_message

    if shape == "frame":
        m = PoseArray()
        m.header.frame_id = "world"
        m.poses = [Pose() for _ in range(2 * n)]
        return [serialize_message(m)]
    out = []
    for _ in range(n):
        pose, twist = PoseStamped(), TwistStamped()
        pose.header.frame_id = twist.header.frame_id = "world"
        out += [serialize_message(pose), serialize_message(twist)]
    return out


def publisher(n: int, shape: str, readers: int, seconds: float, hz: float) -> dict[str, float]:
    """Publish frames for ``seconds`` at ``hz`` to ``readers`` reader processes; CPU per frame of each side."""
    import rclpy
    from rclpy.node import Node

    from bpe_quadrotor_ros.ros.io import SENSOR_QOS

    procs = [subprocess.Popen([sys.executable, __file__, "--reader", str(n), shape], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, cwd=ROOT) for _ in range(readers)]
    rclpy.init()
    node = Node("bench_dds_publisher")
    try:
        for p in procs:
            assert p.stdout is not None
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("a reader did not start")
        pubs = [node.create_publisher(msg_type(kind), topic, SENSOR_QOS) for topic, kind in topics(n, shape)]
        deadline = time.monotonic() + MATCH_TIMEOUT_S
        while any(p.get_subscription_count() < readers for p in pubs):
            if time.monotonic() > deadline:
                raise RuntimeError(f"discovery: the readers did not match within {MATCH_TIMEOUT_S:g} s")
            time.sleep(0.1)
        time.sleep(1.0)  # discovery's own traffic settles
        data = payloads(n, shape)
        frames = int(seconds * hz)

        def window(publish: bool) -> list[float]:
            """CPU [s] of each process over ``frames`` periods of the paced loop, publishing or not."""
            before = [cpu_s(os.getpid()), *(cpu_s(p.pid) for p in procs)]
            t0 = time.monotonic()
            for k in range(frames):
                if publish:
                    for pub, b in zip(pubs, data, strict=True):
                        pub.publish(b)
                wait = t0 + (k + 1) / hz - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            time.sleep(2.0 / TICK_HZ)  # the readers take the last frame
            return [cpu_s(os.getpid()) - before[0], *(cpu_s(p.pid) - b for p, b in zip(procs, before[1:],
                                                                                      strict=True))]

        idle = window(False)  # the processes' own cost meanwhile: the loop, the polls, DDS's housekeeping
        busy = window(True)
        wall = frames / hz
    finally:
        for p in procs:
            if p.stdin is not None:
                p.stdin.close()
        for p in procs:
            try:
                p.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        node.destroy_node()
        rclpy.try_shutdown()
    used = [b - i for b, i in zip(busy, idle, strict=True)]  # what the frames cost, over the idle baseline
    return {"publisher_us": 1e6 * used[0] / frames,
            "reader_us": 1e6 * statistics.mean(used[1:]) / frames if readers else float("nan"),
            "publisher_pct": 100.0 * used[0] / wall,
            "reader_pct": 100.0 * statistics.mean(used[1:]) / wall if readers else float("nan"),
            "samples": float(len(data))}


def one_case(n: int, shape: str, readers: int, args: argparse.Namespace) -> dict[str, float]:
    """:func:`publisher` in a child process with its own ROS domain and the flights' DDS environment."""
    iso = reserve_isolation(0)
    try:
        env = flight_environment(os.environ, isolation_env(iso.domain_id))
        out = subprocess.run([sys.executable, __file__, "--publish", str(n), shape, str(readers),
                              str(args.seconds), str(args.hz)], env=env, cwd=ROOT, capture_output=True, text=True,
                             timeout=args.seconds + 120)
    finally:
        iso.release()
    if out.returncode != 0:
        raise SystemExit(f"n={n} {shape} readers={readers}: {out.stderr.strip()[-400:]}")
    return {k: float(v) for k, v in (x.split("=") for x in out.stdout.split()[-5:])}


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--reader":
        return reader(int(sys.argv[2]), sys.argv[3])
    if len(sys.argv) > 1 and sys.argv[1] == "--publish":
        n, shape, readers, seconds, hz = sys.argv[2:7]
        r = publisher(int(n), shape, int(readers), float(seconds), float(hz))
        print(" ".join(f"{k}={v!r}" for k, v in r.items()))
        return 0
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n", 1)[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[3, 24])
    ap.add_argument("--readers", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--seconds", type=float, default=6.0, help="publishing time per case [s]")
    ap.add_argument("--hz", type=float, default=100.0, help="frame rate [Hz] (the motion-capture rate)")
    ap.add_argument("--write-docs", type=Path, nargs="?", default=None, metavar="PATH",
                    const=ROOT / "docs" / "measurements.md",
                    help="write the table into its section of docs/measurements.md (or PATH)")
    args = ap.parse_args()
    print(f"motion capture through DDS (UDP on 127.0.0.1), {args.hz:g} Hz frames, {args.seconds:g} s per case; "
          "CPU of every thread of each process")
    print(f"{'n':>4} {'shape':>9} {'readers':>7} {'samples':>7} {'pub us/frame':>12} {'pub %core':>9} "
          f"{'reader us/frame':>15} {'reader %core':>12}")
    docs = ["| vehicles | one frame as | readers | messages per frame | publisher CPU per frame [us] "
            "| publisher [% of one core] | CPU per frame of each reader [us] | each reader [% of one core] |",
            "|---|---|---|---|---|---|---|---|"]
    for n in args.vehicles:
        for shape in ("per-body", "frame"):
            for readers in args.readers:
                r = one_case(n, shape, readers, args)
                reader_us = "n/a" if readers == 0 else f"{r['reader_us']:.0f}"
                reader_pct = "n/a" if readers == 0 else f"{r['reader_pct']:.1f}"
                print(f"{n:4d} {shape:>9} {readers:7d} {int(r['samples']):7d} {r['publisher_us']:12.0f} "
                      f"{r['publisher_pct']:9.1f} {reader_us:>15} {reader_pct:>12}", flush=True)
                what = f"{2 * n} topics (pose, twist)" if shape == "per-body" else "one message"
                docs.append(f"| {n} | {what} | {readers} | {int(r['samples'])} | {r['publisher_us']:.0f} "
                            f"| {r['publisher_pct']:.1f} | {reader_us} | {reader_pct} |")
    if args.write_docs:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        write_measurement(args.write_docs, "dds_publish_cost", "\n".join(docs), command_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
