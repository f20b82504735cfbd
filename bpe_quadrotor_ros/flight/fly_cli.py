"""``fly``: fly a whole formation from one experiment YAML on mock vehicles, record it, report it.

    scripts/fly config/paper_flight.yaml --out runs/paper_flight        (the paper's 130 s experiment)
    scripts/fly config/paper_flight.yaml --duration 30 --out runs/short  (a shorter formation)

Starts the mock vehicles and the controllers (``launch_plan``; ``--layout fleet``: one ``mock_fleet`` and one
``formation`` process, the default; ``--layout per-vehicle``: a process per vehicle and per controller, and with
``--clock lockstep`` one ``mock_fleet`` that owns the simulated time and a process per controller), waits
for the mission (take-off, formation for ``--duration`` s, landing) to end, stops everything, and writes into
``--out``: ``flight.mcap`` (every topic; PlotJuggler / Foxglove), ``logs/<process>.log``, ``plan.json``,
``summary.json`` and the plots. Exit code 0 only when the formation did its job (``flight/verdict.py``: every
vehicle flew the formation for its duration and landed as planned, no land-all, no failure, every follower's RMS
error within ``mission.max_rms_error_m``), 1 otherwise with the reasons on the last line (``[fly] FAILED: ...``),
2 on a bad command line or config.

Conditions: ``--conditions arena`` flies in the paper's arena (drag, wind with gusts, motor lag, OptiTrack noise and
latency, a WiFi-like link; ``flight/conditions.py`` gives every value and its source); ``arena:aero,link`` flies only
the parts named. The link faults go through the fault relay on the wall clock and through the fleet's own model of it
in lockstep.

Signing: ``--signing`` writes a new random MAVLink 2 key into ``--out`` (``mavlink_signing.key``, mode 0600) and
passes it as ``signing_key_file`` to every mock and controller: the whole flight is signed (docs/px4.md section 12).

Isolation: ``--domain-id`` / ``BPE_FLY_DOMAIN_ID`` (default: a free id in 90-99, locked for the flight),
``--port-offset`` / ``BPE_FLY_PORT_OFFSET`` (default tied to the domain id), DDS over UDP on this host only
(``launch_plan.DDS_ENV``).
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

import yaml

from bpe_quadrotor_ros.config.schema import MAX_DURATION_S, MAX_SEED
from bpe_quadrotor_ros.errors import BpeError, ConfigError
from bpe_quadrotor_ros.flight.conditions import Conditions
from bpe_quadrotor_ros.flight.fault_model import FaultSpec
from bpe_quadrotor_ros.flight.launch_plan import (
    DDS_SHM,
    DDS_UDP,
    LAYOUT_FLEET,
    LAYOUTS,
    LaunchPlan,
    ParamValue,
    plan_formation,
)
from bpe_quadrotor_ros.flight.live import LIVE_HOST, LIVE_PORT
from bpe_quadrotor_ros.ros.lockstep import CLOCK_LOCKSTEP, CLOCK_REAL, CLOCKS, LOCKSTEP_FAULT, SUMMARY_TAG
from bpe_quadrotor_ros.supervision.publishers import SECOND_PUBLISHER

PACKAGE_ROOT = Path(__file__).resolve().parents[2]


ALL_VEHICLES = 0  # the ID of ``all:NAME=VALUE``
SIGNING_KEY_NAME = "mavlink_signing.key"  # fly --signing writes the key here, in the output folder
MAX_PORT = 65_535  # UDP
MAX_DOMAIN_ID = 232  # the largest ROS_DOMAIN_ID DDS accepts (101 is the largest free of ephemeral ports on Linux)
MAX_RECORD_EVERY = 1000  # --record-every: 100 Hz motion capture down to one sample per 10 s
MAX_TIMEOUT_S = 7 * 86_400.0  # --timeout: a week bounds a day-long mission in lockstep on a slow machine


def _param(text: str) -> tuple[int, str, ParamValue]:
    """``ID:NAME=VALUE`` or ``all:NAME=VALUE`` (VALUE read as YAML: ``0.5`` is a float, ``[1.0, 2.0]`` a list)."""
    try:
        head, value = text.split("=", 1)
        vid, name = head.split(":", 1)
        return (ALL_VEHICLES if vid == "all" else int(vid)), name, yaml.safe_load(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: expected ID:NAME=VALUE ({exc})") from exc


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line refusal: ``fly: <reason>`` on stderr, exit 2 (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (fly --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="fly", description=__doc__.split("\n", 1)[0],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", help="experiment YAML path, or a shipped name (paper_flight, paper_s1, paper_s2)")
    p.add_argument("--duration", type=float, default=None, help="formation phase [s] (default: the config's)")
    p.add_argument("--out", type=Path, required=True, help="output folder (created)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a free one in 90-99)")
    p.add_argument("--port-offset", type=int, default=None, help="MAVLink UDP port offset (default: from domain)")
    p.add_argument("--rms-window-start", type=float, default=None,
                   help="RMS error window starts this long after t0 [s] "
                   "(default: min(mission.rms_window_start_s, duration/2))")
    p.add_argument("--timeout", type=float, default=None,
                   help="fail if not done after this [s] (default duration + 90 s; lockstep: 4 x (duration + 90 s))")
    p.add_argument("--mock-param", type=_param, action="append", default=[], metavar="ID:NAME=VALUE",
                   help="extra mock vehicle parameter (repeatable), e.g. all:mocap_pos_std=0.002 (the fleet "
                        "takes one set for every vehicle: per-vehicle values need --layout per-vehicle --clock real)")
    p.add_argument("--node-param", type=_param, action="append", default=[], metavar="ID:NAME=VALUE",
                   help="extra leader/follower parameter (repeatable), e.g. 3:kp=0.5 or all:staleness_s=0.5")
    p.add_argument("--layout", choices=LAYOUTS, default=LAYOUT_FLEET,
                   help="fleet: one mock_fleet + one formation process (default); per-vehicle: a process per node (in "
                        "lockstep: one mock_fleet and a process per controller)")
    p.add_argument("--clock", choices=CLOCKS, default=CLOCK_REAL,
                   help="real: every process on the wall clock (default; what real hardware sees); lockstep: the "
                        "mock fleet owns simulated time and waits for every controller at each control period, so "
                        "the flight runs as fast as the machine allows and does not depend on its load (the "
                        "vehicles in one mock_fleet, in either layout); the report gives the real-time factor")
    p.add_argument("--formation-processes", type=int, default=1, metavar="K",
                   help="fleet layout: the controllers in K formation processes, each flying a block of ids, so that "
                        "they tick in parallel on a computer with several cores (default 1)")
    p.add_argument("--dds", choices=(DDS_UDP, DDS_SHM), default=DDS_UDP,
                   help="udp: DDS over UDP on this host only, so a killed process cannot hang the others (default); "
                        "shm: Fast DDS shared memory plus UDP, to compare their cost (no crash isolation)")
    p.add_argument("--no-plots", action="store_true", help="skip the plots (summary.json only)")
    p.add_argument("--reference", default=None, metavar="DIR|none",
                   help="an experiment flying on camera bearings is compared with the same flight on motion-capture "
                        "bearings: by default fly flies that reference after it, into OUT/reference (same options); "
                        "DIR: a finished reference flight's folder instead; none: no reference")
    p.add_argument("--record-every", type=int, default=1, metavar="N",
                   help="record one message in N of every stream (motion capture, terms, markers, clock), the "
                        "vehicle states, start, land-all and diagnostics whole: a long flight's recording at about "
                        "1/N of its size (default 1: everything; docs/flying.md)")
    p.add_argument("--mavlink-fault", action="append", default=[], metavar="[up:|down:]NAME=VALUE,...",
                   help="put the UDP fault relay (flight/relay.py) between every link and its vehicle (repeatable): "
                        "loss, delay_s, jitter_s, duplicate, reorder, reorder_s; up = vehicle -> link, down = "
                        "link -> vehicle, no prefix = both, e.g. loss=0.1 or down:delay=0.05,jitter=0.01; with --clock "
                        "lockstep the fleet applies the relay's model on simulated time instead")
    p.add_argument("--mavlink-fault-seed", type=int, default=0, help="seed of the fault relay (default 0)")
    p.add_argument("--live", type=int, nargs="?", const=LIVE_PORT, default=None, metavar="PORT",
                   help=f"serve the flight to Foxglove over its WebSocket protocol on PORT (default {LIVE_PORT}; 0: "
                        "a free one): markers, states, terms, motion capture (flight/live.py)")
    p.add_argument("--live-host", default=LIVE_HOST,
                   help=f"address the live view binds (default {LIVE_HOST}: this machine only)")
    p.add_argument("--conditions", default="ideal", metavar="ideal|arena[:PART,...]",
                   help="flight conditions (flight/conditions.py, docs/flying.md): ideal (default, nothing added) or "
                        "arena, the paper's: rotor and frame drag, wind with gusts, motor lag, OptiTrack noise and "
                        "latency, a WiFi-like link (delay, jitter, loss); arena:aero,wind,motor,mocap,link flies only "
                        "the parts named. --mock-param and --mavlink-fault items override its values")
    p.add_argument("--signing", action="store_true",
                   help="MAVLink 2 signing: a new random key in OUT/" + SIGNING_KEY_NAME + " (mode 0600) for every "
                        "mock and controller (docs/px4.md section 12)")
    return p


def _number(option: str, value: float | None, lo: float, hi: float, *, lo_open: bool = False) -> None:
    """Refuse ``value`` unless finite and in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``); None passes (unset)."""
    if value is None:
        return
    low_ok = value > lo if lo_open else value >= lo
    if not (math.isfinite(value) and low_ok and value <= hi):
        def text(x: float) -> str:
            return str(x) if isinstance(x, int) else f"{x:g}"

        raise ConfigError(f"{option}: must be a finite number in {'(' if lo_open else '['}{text(lo)}, {text(hi)}], "
                          f"got {text(value)}")


def check_numbers(args: argparse.Namespace) -> None:
    """Range-check every numeric option of ``build_parser`` (before the experiment file is read).

    Raises:
        ConfigError: one line naming the option, its range and the value.
    """
    _number("--duration", args.duration, 0.0, MAX_DURATION_S, lo_open=True)
    _number("--timeout", args.timeout, 0.0, MAX_TIMEOUT_S, lo_open=True)
    _number("--rms-window-start", args.rms_window_start, 0.0, MAX_DURATION_S)
    _number("--domain-id", args.domain_id, 0, MAX_DOMAIN_ID)
    _number("--port-offset", args.port_offset, 0, MAX_PORT)
    _number("--mavlink-fault-seed", args.mavlink_fault_seed, 0, MAX_SEED)
    _number("--live", args.live, 0, MAX_PORT)
    _number("--record-every", args.record_every, 1, MAX_RECORD_EVERY)


def check_against_config(args: argparse.Namespace, config: Any) -> None:
    """The checks that need the experiment: the RMS window inside the formation, every MAVLink port (relay's
    included) a UDP port, and every ``--node-param`` / ``--mock-param`` name and value by the schema of the node
    kind it goes to (``ros/params.py`` for the controllers; ``mock_fleet`` or ``mock_vehicle`` for the mocks, as
    the layout and clock decide), the same ``Param.check`` the node runs at start-up.

    Raises:
        ConfigError: one line naming the option and the reason.
    """
    duration = float(config.mission.duration_s) if args.duration is None else float(args.duration)
    if args.rms_window_start is not None and args.rms_window_start >= duration:
        raise ConfigError(f"--rms-window-start: must be below the formation's {duration:g} s (the window would be "
                          f"empty), got {args.rms_window_start:g}")
    if args.port_offset is not None:
        from bpe_quadrotor_ros.flight.relay import RELAY_PORT_SHIFT
        from bpe_quadrotor_ros.mavlink.px4 import sitl_ports

        top = max(max(sitl_ports(int(a.id), args.port_offset)) for a in config.agents)
        top += RELAY_PORT_SHIFT if args.mavlink_fault else 0
        if top > MAX_PORT:
            raise ConfigError(f"--port-offset: {args.port_offset} puts vehicle ports up to {top}, past UDP's "
                              f"{MAX_PORT}")
    from bpe_quadrotor_ros.ros import params as agent_params
    from bpe_quadrotor_ros.ros.param_schema import Schema, is_reserved

    mock_schema: Schema
    if args.layout == LAYOUT_FLEET or args.clock == CLOCK_LOCKSTEP:
        from bpe_quadrotor_ros.mock.fleet_node import PARAMETERS as mock_schema
    else:
        from bpe_quadrotor_ros.mock.vehicle_node import PARAMETERS as mock_schema
    for option, items, schema in (("--node-param", args.node_param, agent_params.PARAMETERS),
                                  ("--mock-param", args.mock_param, mock_schema)):
        for vid, name, value in items:
            where = f"{option} {'all' if vid == ALL_VEHICLES else vid}:{name}"
            if is_reserved(name):
                continue
            if name not in schema:
                close = difflib.get_close_matches(name, schema.names, n=1)
                raise ConfigError(f"{where}: {schema.node} has no parameter {name!r}"
                                  + (f" (did you mean {close[0]}?)" if close else ""))
            try:
                schema[name].check(value)
            except ConfigError as exc:
                raise ConfigError(f"{where}: {exc}") from None


def check_out(out: Path) -> None:
    """``--out`` must be a folder this user can create or write into (not a file, not a device such as
    /dev/null).

    Raises:
        ConfigError: one line naming the path and why.
    """
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    probe = out
    while not probe.exists():  # the nearest existing folder decides whether it can be created
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(f"--out {out}: {probe} is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(f"--out {out}: {probe} is not writable")


def _grouped(items: Sequence[tuple[int, str, ParamValue]], ids: Sequence[int]) -> dict[int, dict[str, ParamValue]]:
    """Per vehicle id: its parameters (``all`` first, then the vehicle's own, which win)."""
    out: dict[int, dict[str, ParamValue]] = {}
    for vid, name, value in sorted(items, key=lambda item: item[0] != ALL_VEHICLES):
        for k in (ids if vid == ALL_VEHICLES else (vid,)):
            out.setdefault(k, {})[name] = value
    return out


def condition_mock_items(conditions: Conditions, faults: Mapping[str, FaultSpec], clock: str,
                         seed: int) -> list[tuple[int, str, ParamValue]]:
    """The mock parameters (for every vehicle) of ``conditions``, and in lockstep those that make the fleet apply the
    MAVLink ``faults`` on simulated time: the relay delays and drops on the wall clock, which lockstep does not
    follow (a setpoint is in the vehicle's socket when its controller's answer arrives)."""
    items: list[tuple[int, str, ParamValue]] = [(ALL_VEHICLES, name, value) for name, value in conditions.mock_items()]
    if faults and clock == CLOCK_LOCKSTEP:
        items += [(ALL_VEHICLES, f"mavlink_fault_{d}", faults[d].text()) for d in ("up", "down")]
        items.append((ALL_VEHICLES, "mavlink_fault_seed", seed))
    return items


def child_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """The runner's environment with this package importable by ``python -m`` in the children."""
    env = dict(os.environ if base is None else base)
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if str(PACKAGE_ROOT) not in paths:
        env["PYTHONPATH"] = os.pathsep.join([str(PACKAGE_ROOT), *paths])
    return env


def write_plan(path: Path, plan: LaunchPlan, python: str) -> None:
    doc: dict[str, Any] = {
        "config_file": plan.config_file, "duration_s": plan.duration_s, "domain_id": plan.domain_id,
        "port_offset": plan.port_offset, "env": dict(plan.env),
        "layout": plan.layout,
        "processes": [{"name": p.name, "kind": p.kind, "vehicle_ids": list(p.vehicle_ids),
                       "parameters": p.parameter_dict(),
                       "node_parameters": {n: dict(v) for n, v in p.node_parameters},
                       "command": list(p.command(python, params_file=f"logs/{p.name}.params.yaml"))}
                      for p in plan.processes],
    }
    path.write_text(json.dumps(doc, indent=2) + "\n")


def lockstep_result(log_path: Path) -> dict[str, Any]:
    """The fleet's lockstep figures (its ``lockstep summary:`` log line) and every lockstep fault it logged."""
    summary: dict[str, Any] = {}
    faults: list[str] = []
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError as exc:
        return {"error": f"no fleet log: {exc}"}
    for line in lines:
        if SUMMARY_TAG in line:
            try:
                summary = json.loads(line.split(SUMMARY_TAG, 1)[1])
            except ValueError:
                summary = {"error": f"unreadable summary line {line[:120]!r}"}
        elif LOCKSTEP_FAULT in line:
            faults.append(line.split(LOCKSTEP_FAULT, 1)[1].lstrip(": ").strip())
    if not summary:
        summary = {"error": "the fleet wrote no lockstep summary (killed?)"}
    summary["fault_messages"] = faults
    return summary


def second_publishers(log_dir: Path) -> list[str]:
    """Every distinct second-publisher warning the controllers logged (``nodes/input_trust.py``), in order."""
    seen: dict[str, None] = {}
    for path in sorted(log_dir.glob("*.log")):
        try:
            lines = path.read_text(errors="replace").splitlines()
        except OSError:
            continue
        for line in lines:
            if SECOND_PUBLISHER + " on " in line:
                seen.setdefault(SECOND_PUBLISHER + line.split(SECOND_PUBLISHER, 1)[1].rstrip(), None)
    return list(seen)


def format_lockstep(ls: dict[str, Any]) -> str:
    """One console line of the lockstep figures."""
    if "real_time_factor" not in ls:
        return f"[fly] lockstep: {ls.get('error', 'no figures')}"
    faults = ls.get("fault_messages") or []
    return (f"[fly] lockstep: {ls['sim_s']:.1f} s simulated in {ls['wall_s']:.1f} s wall: real-time factor "
            f"{ls['real_time_factor']:.2f}x ({ls['control_ticks']} control ticks, {ls['wait_wall_s']:.1f} s waiting "
            f"for controllers); " + (f"FAULTS: {'; '.join(faults)}" if faults else "no lockstep fault"))


def formation_key_of(key_path: Path | None) -> bytes | None:
    """The formation's message key derived from the flight's MAVLink key file (None: unsigned flight)."""
    if key_path is None:
        return None
    from bpe_quadrotor_ros.ros.auth import formation_key_from_file

    return formation_key_from_file(str(key_path))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``fly`` / ``scripts/fly``; returns the exit code."""
    from bpe_quadrotor_ros.config.paths import resolve_config
    from bpe_quadrotor_ros.config.yaml_loader import load_config
    from bpe_quadrotor_ros.flight.conditions import conditions_for
    from bpe_quadrotor_ros.flight.cpu import CpuSampler
    from bpe_quadrotor_ros.flight.fault_model import parse_faults
    from bpe_quadrotor_ros.flight.report import format_summary, write_report
    from bpe_quadrotor_ros.flight.runner import ProcessGroup, child_summary, reserve_isolation, run_flight
    from bpe_quadrotor_ros.flight.verdict import flight_verdict, verdict_line

    args = build_parser().parse_args(argv)
    try:
        check_numbers(args)
        check_out(args.out)
    except ConfigError as exc:
        print(f"fly: {exc}", file=sys.stderr)
        return 2
    try:
        path = resolve_config(args.config).resolve()
        config = load_config(path)
        check_against_config(args, config)
        conditions = conditions_for(args.conditions, float(config.agents[0].vehicle.mass))
        fault_items = [*conditions.link_items(), *args.mavlink_fault]  # the command line's come last and win
        faults = parse_faults(fault_items) if fault_items else {}
        iso = reserve_isolation(config.n, args.domain_id, args.port_offset)
    except ConfigError as exc:
        print(f"fly: {exc}", file=sys.stderr)
        return 2
    python = sys.executable
    ids = [int(a.id) for a in config.agents]
    mock_items = condition_mock_items(conditions, faults, args.clock, args.mavlink_fault_seed)
    try:
        kwargs: dict[str, Any] = dict(
            domain_id=iso.domain_id, port_offset=iso.port_offset, duration_s=args.duration,
            mock_parameters=_grouped([*mock_items, *args.mock_param], ids),
            controller_parameters=_grouped(args.node_param, ids), layout=args.layout, clock=args.clock,
            dds=args.dds, formation_processes=args.formation_processes)
        key_path = (args.out / SIGNING_KEY_NAME).resolve() if args.signing else None
        if key_path is not None:
            kwargs["signing_key_file"] = str(key_path)
        if conditions.parts:
            print(f"[fly] conditions {conditions.name}: " + "; ".join(p.description for p in conditions.parts))
        if faults:
            where = "the fleet, on simulated time" if args.clock == CLOCK_LOCKSTEP else "the relay"
            print(f"[fly] MAVLink faults ({where}): up [{faults['up'].text() or 'none'}], down "
                  f"[{faults['down'].text() or 'none'}], seed {args.mavlink_fault_seed}")
        if faults and args.clock != CLOCK_LOCKSTEP:
            from bpe_quadrotor_ros.flight.relay import plan_with_relay

            plan = plan_with_relay(config, str(path), faults, seed=args.mavlink_fault_seed, **kwargs)
        else:
            plan = plan_formation(config, str(path), **kwargs)
    except ConfigError as exc:
        iso.release()
        print(f"fly: {exc}", file=sys.stderr)
        return 2
    from bpe_quadrotor_ros.flight.domain_check import busy_reason, formation_topics

    busy = formation_topics(iso.domain_id, dds=args.dds)
    if busy:
        iso.release()
        print(f"fly: {busy_reason(iso.domain_id, busy)}", file=sys.stderr)
        return 2
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        iso.release()
        print(f"fly: --out {out}: cannot create ({exc.strerror or exc})", file=sys.stderr)
        return 2
    if key_path is not None:
        from bpe_quadrotor_ros.mavlink.signing import write_key_file

        key_path.unlink(missing_ok=True)  # a new key for every flight
        write_key_file(str(key_path))
        print(f"[fly] MAVLink signing on: key file {key_path} (mode 0600)")
    write_plan(out / "plan.json", plan, python)
    recording = out / "flight.mcap"
    print(f"[fly] {config.name}: {config.n} vehicles, formation {plan.duration_s:.1f} s, layout {plan.layout}, "
          f"clock {plan.clock}, recording {recording}")
    started = time.time()
    from bpe_quadrotor_ros.flight.recorder import FlightMonitor

    live = None
    if args.live is not None:
        from bpe_quadrotor_ros.flight.live import LiveView

        try:
            live = LiveView(args.live_host, args.live)
        except RuntimeError as exc:  # the SDK's bind error: one line, exit 2
            iso.release()
            print(f"fly: --live: cannot serve on {args.live_host}:{args.live}: {exc}", file=sys.stderr)
            return 2
        print(f"[fly] live view: {live.url} (Foxglove: Open connection, Foxglove WebSocket; "
              "layouts/foxglove_formation.json)", flush=True)
    monitor = FlightMonitor(recording, plan.vehicle_ids, plan.domain_id,
                            metadata={"config": str(path), "duration_s": str(plan.duration_s),
                                      "domain_id": str(plan.domain_id), "port_offset": str(plan.port_offset)},
                            live=live, formation_key=formation_key_of(key_path), record_every=args.record_every,
                            watch_clock=plan.clock == CLOCK_LOCKSTEP, dds=args.dds)
    group = ProcessGroup(out / "logs")
    cpu = CpuSampler()
    try:
        timeout = args.timeout
        if timeout is None and plan.clock == CLOCK_LOCKSTEP:  # a big formation may run slower than real time
            timeout = 4.0 * (plan.duration_s + 90.0)
        result = run_flight(plan, group, python=python, observer=monitor, timeout_s=timeout,
                            env=child_environment(), cpu=cpu)
    finally:
        group.close()
        monitor.close()
        if live is not None:
            live.close()
        iso.release()
    print(f"[fly] processes: {result.message} ({result.elapsed_s:.1f} s)")
    others = second_publishers(out / "logs")
    for line in others:
        print(f"[fly] WARNING: {line}")
    others += [line for line in monitor.second_publishers if line not in others]  # printed as they were seen
    extra = {
        "ok": result.ok, "message": result.message, "failed": list(result.failed),
        "interrupted": result.interrupted, "started_unix_s": started, "elapsed_s": result.elapsed_s,
        "domain_id": plan.domain_id, "port_offset": plan.port_offset,
        "processes": child_summary(result, plan.processes), "clock": plan.clock,
        "conditions": conditions.to_json(), "record_every": args.record_every,
        "second_publishers": others,
    }
    lockstep: dict[str, Any] = {}
    if plan.clock == CLOCK_LOCKSTEP:
        extra["timing_note"] = ("lockstep: tick periods and late ticks are wall-clock measurements and pose ages are "
                                "dated by the previous tick; they say how fast the machine ran, not what the "
                                "vehicles saw")
        extra["lockstep"] = lockstep = lockstep_result(out / "logs" / "mock_fleet.log")
        print(format_lockstep(lockstep))
    try:
        summary = write_report(out, recording, config, duration_s=plan.duration_s,
                               rms_window_start_s=args.rms_window_start, extra=extra, plots=not args.no_plots,
                               cpu=cpu.result(), node_time=plan.clock == CLOCK_LOCKSTEP,
                               formation_key=formation_key_of(key_path))
        print(format_summary(summary))
        for what, n in summary.get("refused_messages", {}).items():
            print(f"[fly] refused formation messages: {what} x{n}")
    except (BpeError, OSError, ValueError) as exc:
        (out / "summary.json").write_text(
            json.dumps({**extra, "cpu": cpu.result().to_json(), "report_error": str(exc)}, indent=2) + "\n")
        print(f"[fly] report failed: {exc}", file=sys.stderr)
        print(f"[fly] FAILED: no report ({exc})")
        return 1
    if config.cameras.enabled:
        summary = _camera_summary(args, argv, out, recording, config, summary, plan.duration_s)
    print(f"[fly] wrote {out / 'summary.json'}")
    verdict = flight_verdict(summary)
    print(verdict_line(verdict, config.n))  # the last line: why the exit code is what it is
    return 0 if verdict.ok else 1


def _reference_argv(args: argparse.Namespace, argv: Sequence[str] | None, ref_out: Path) -> list[str]:
    """The command line of the reference flight: this one's, on motion-capture bearings, into ``ref_out``."""
    items = list(sys.argv[1:] if argv is None else argv)
    keep: list[str] = []
    skip = False
    for k, item in enumerate(items):
        if skip:
            skip = False
            continue
        if item in ("--out", "--reference") and k + 1 < len(items):
            skip = True
            continue
        if item.startswith(("--out=", "--reference=")):
            continue
        keep.append(item)
    return [*keep, "--out", str(ref_out), "--reference", "none", "--node-param", "all:bearing_source=mocap"]


def _camera_summary(args: argparse.Namespace, argv: Sequence[str] | None, out: Path, recording: Path,
                    config: Any, summary: dict[str, Any], duration_s: float) -> dict[str, Any]:
    """Add the ``cameras`` section (flight/camera_report.py) to ``summary`` and ``summary.json``, flying the
    motion-capture reference first unless ``--reference`` names one (or ``none``)."""
    import subprocess

    from bpe_quadrotor_ros.flight.camera_report import (
        camera_section,
        format_camera_section,
        load_reference,
        read_bearing_stamps,
    )

    reference: dict[str, Any] | None = None
    source = ""
    if config.bearing_source == "topic" and args.reference != "none":
        if args.reference is None:
            ref_out = out / "reference"
            print(f"[fly] reference: the same flight on motion-capture bearings, into {ref_out}")
            cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", *_reference_argv(args, argv, ref_out)]
            rc = subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL).returncode
            print(f"[fly] reference flight exit code {rc} ({ref_out / 'summary.json'})")
        else:
            ref_out = Path(args.reference)
        reference, source = load_reference(ref_out), str(ref_out)
    edges = [(int(a.id), int(j)) for a in config.agents for j in a.neighbours]
    try:
        stamps = read_bearing_stamps(recording, edges)
    except (OSError, ValueError) as exc:
        print(f"[fly] cameras: cannot read the bearings ({exc})", file=sys.stderr)
        return summary
    t0 = summary.get("t0_unix_s")
    summary["cameras"] = camera_section(config, stamps, t0 if isinstance(t0, float) else None, duration_s, summary,
                                        reference, source)
    print(format_camera_section(summary["cameras"]))
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_nan_none) + "\n")
    return summary


def _nan_none(x: Any) -> Any:
    return None if isinstance(x, float) and not math.isfinite(x) else str(x)


if __name__ == "__main__":
    sys.exit(main())
