# tree48.yaml - a large formation for the offline simulator: 48 agents on a binary tree.
#
# Purpose:   exercise the offline simulator on a large formation (the 48-agent benchmark). Generated
#            by scripts/bench_sim.py --write-config config/tree48.yaml --agents 48.
#            Not a paper figure; for simulation, not for flight (no spawn points, arena-free geofence).
# Vehicles:  the S2 simulation quadrotor, 0.42 kg, linear thrust curve.
# Frames:    NED world (x north, y east, z down), FRD body, metres, seconds.
# Topology:  agent 1 leader; follower i senses i // 2 (a binary tree of depth 5).
# Gains:     the paper's simulation gains k_p 1.9, k_d 3, n 20; collision term on (k_o 0.4).
# Trajectory: S2's rigid shape: the leader flies east at 0.4 m/s, follower i keeps the offset d_i,
#            a 1.0 m grid in the x-z plane, turning about the east axis at 0.5 rad/s.
name: tree48
description: "48 agents on a binary tree, S2 rigid shape turning at 0.5 rad/s, 30 s."
defaults:
  gains: {kp: 1.9, kd: 3.0, n: 20.0, ko: 0.4, k_yaw: 1.0}
  vehicle:
    mass: 0.42
    thrust_curve: {type: linear, hover_throttle: 0.3}
agents:
  - {id: 1, role: leader, gains: {kp: 2.0, kd: 3.0, ko: 0.0}}
  - {id: 2, role: follower, neighbours: [1]}
  - {id: 3, role: follower, neighbours: [1]}
  - {id: 4, role: follower, neighbours: [2]}
  - {id: 5, role: follower, neighbours: [2]}
  - {id: 6, role: follower, neighbours: [3]}
  - {id: 7, role: follower, neighbours: [3]}
  - {id: 8, role: follower, neighbours: [4]}
  - {id: 9, role: follower, neighbours: [4]}
  - {id: 10, role: follower, neighbours: [5]}
  - {id: 11, role: follower, neighbours: [5]}
  - {id: 12, role: follower, neighbours: [6]}
  - {id: 13, role: follower, neighbours: [6]}
  - {id: 14, role: follower, neighbours: [7]}
  - {id: 15, role: follower, neighbours: [7]}
  - {id: 16, role: follower, neighbours: [8]}
  - {id: 17, role: follower, neighbours: [8]}
  - {id: 18, role: follower, neighbours: [9]}
  - {id: 19, role: follower, neighbours: [9]}
  - {id: 20, role: follower, neighbours: [10]}
  - {id: 21, role: follower, neighbours: [10]}
  - {id: 22, role: follower, neighbours: [11]}
  - {id: 23, role: follower, neighbours: [11]}
  - {id: 24, role: follower, neighbours: [12]}
  - {id: 25, role: follower, neighbours: [12]}
  - {id: 26, role: follower, neighbours: [13]}
  - {id: 27, role: follower, neighbours: [13]}
  - {id: 28, role: follower, neighbours: [14]}
  - {id: 29, role: follower, neighbours: [14]}
  - {id: 30, role: follower, neighbours: [15]}
  - {id: 31, role: follower, neighbours: [15]}
  - {id: 32, role: follower, neighbours: [16]}
  - {id: 33, role: follower, neighbours: [16]}
  - {id: 34, role: follower, neighbours: [17]}
  - {id: 35, role: follower, neighbours: [17]}
  - {id: 36, role: follower, neighbours: [18]}
  - {id: 37, role: follower, neighbours: [18]}
  - {id: 38, role: follower, neighbours: [19]}
  - {id: 39, role: follower, neighbours: [19]}
  - {id: 40, role: follower, neighbours: [20]}
  - {id: 41, role: follower, neighbours: [20]}
  - {id: 42, role: follower, neighbours: [21]}
  - {id: 43, role: follower, neighbours: [21]}
  - {id: 44, role: follower, neighbours: [22]}
  - {id: 45, role: follower, neighbours: [22]}
  - {id: 46, role: follower, neighbours: [23]}
  - {id: 47, role: follower, neighbours: [23]}
  - {id: 48, role: follower, neighbours: [24]}
collision: {r: 0.10, eps1: 0.5, eps2: 0.1}
limits: {max_accel: 19.62, max_tilt_deg: 45.0}
rates: {control_hz: 100.0, mocap_hz: 100.0}
safety:
  staleness_s: 0.3
  geofence_min: [-6.0, -2.0, -6.0]
  geofence_max: [6.0, 14.0, 6.0]
  hold_before_land_s: 2.0
mission: {duration_s: 30.0, start_tolerance_m: 0.3, rms_window_start_s: 10.0}
sim: {dt: 0.01, initial_position_offset_m: 0.5, initial_velocity_offset_mps: 0.2, seed: 0, rate_tau: 0.0, thrust_tau: 0.0}
trajectory:
  agents:
    1: {type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}
    2: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [0.0, 0.0, -1.0]}]}
    3: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [1.0, 0.0, 0.0]}]}
    4: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [0.0, 0.0, 1.0]}]}
    5: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-1.0, 0.0, 0.0]}]}
    6: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-1.0, 0.0, -1.0]}]}
    7: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [1.0, 0.0, -1.0]}]}
    8: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [1.0, 0.0, 1.0]}]}
    9: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-1.0, 0.0, 1.0]}]}
    10: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [0.0, 0.0, -2.0]}]}
    11: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [2.0, 0.0, 0.0]}]}
    12: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [0.0, 0.0, 2.0]}]}
    13: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-2.0, 0.0, 0.0]}]}
    14: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-2.0, 0.0, -1.0]}]}
    15: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-1.0, 0.0, -2.0]}]}
    16: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [1.0, 0.0, -2.0]}]}
    17: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [2.0, 0.0, -1.0]}]}
    18: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [2.0, 0.0, 1.0]}]}
    19: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [1.0, 0.0, 2.0]}]}
    20: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-1.0, 0.0, 2.0]}]}
    21: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-2.0, 0.0, 1.0]}]}
    22: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-2.0, 0.0, -2.0]}]}
    23: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [2.0, 0.0, -2.0]}]}
    24: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [2.0, 0.0, 2.0]}]}
    25: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-2.0, 0.0, 2.0]}]}
    26: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [0.0, 0.0, -3.0]}]}
    27: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [3.0, 0.0, 0.0]}]}
    28: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [0.0, 0.0, 3.0]}]}
    29: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-3.0, 0.0, 0.0]}]}
    30: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-3.0, 0.0, -1.0]}]}
    31: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-1.0, 0.0, -3.0]}]}
    32: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [1.0, 0.0, -3.0]}]}
    33: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [3.0, 0.0, -1.0]}]}
    34: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [3.0, 0.0, 1.0]}]}
    35: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [1.0, 0.0, 3.0]}]}
    36: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-1.0, 0.0, 3.0]}]}
    37: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-3.0, 0.0, 1.0]}]}
    38: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-3.0, 0.0, -2.0]}]}
    39: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-2.0, 0.0, -3.0]}]}
    40: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [2.0, 0.0, -3.0]}]}
    41: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [3.0, 0.0, -2.0]}]}
    42: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [3.0, 0.0, 2.0]}]}
    43: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [2.0, 0.0, 3.0]}]}
    44: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-2.0, 0.0, 3.0]}]}
    45: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [-3.0, 0.0, 2.0]}]}
    46: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [0.0, 0.0, -4.0]}]}
    47: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [4.0, 0.0, 0.0]}]}
    48: {type: sum, terms: [{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.4, 0.0]}, {type: rotation, axis: [0.0, 1.0, 0.0], rate: 0.5, offset: [0.0, 0.0, 4.0]}]}
