# example_custom.yaml - a formation composed from the trajectory building blocks (not a paper experiment).
#
# Purpose:   show how to write your own experiment: per-agent trajectory blocks (static, linear, scaled,
#            rotation, sum, piecewise; schema in bpe_quadrotor_ros/config/trajectory_specs.py), per-agent
#            overrides of the defaults, and a YAML anchor (&leader / *leader) to reuse the leader's path in the
#            followers'. Reproduces no paper figure. Load it with load_config(resolve_config("example_custom")).
# Vehicles:  3 x Kopis CineWhoop 3" (mass 0.410 kg, the paper's arctan thrust fit), as in paper_flight.yaml.
# Frames:    NED world (x north, y east, z down), FRD body, metres, seconds, angles in rad; altitude h = -z.
# Topology:  agent 1 leader, N_2 = {1}, N_3 = {1, 2}.
# Gains:     followers k_p 1.8, k_d 3.0 (inside the paper's sufficient condition for N_i = 1 and 2: k_p < 1.944),
#            n 5.0, k_o 0.4; the leader overrides k_p to 2.0 and switches the collision term off.
# Trajectory: the leader flies one circle of radius 1 m at 1 m altitude in 40 s (rate 2 pi / 40, so it is
#            back at its start point when the piecewise block switches it to a hover: the position is
#            continuous, the velocity jumps at t = 40 s, a breakpoint). Follower 2 keeps a 0.8 m offset that
#            turns at 0.5 rad/s about the vertical, follower 3 the opposite offset, shrunk to 60 % between
#            20 s and 30 s. The turning offsets make the bearings persistently exciting (BPE).
#            Extent: x [-1.8, 1.8], y [-2.8, 0.8], z -1.0 m.
name: example_custom
description: "Building-block example: leader circle then hover, followers on turning offsets."
defaults:
  gains: {kp: 1.8, kd: 3.0, n: 5.0, ko: 0.4, k_yaw: 1.0}
  vehicle:
    mass: 0.410
    thrust_curve: {type: arctan, a: 12.38808, b: 0.01430, c: -0.54490, d: 6.22994}
agents:
  - {id: 1, role: leader, gains: {kp: 2.0, ko: 0.0}}
  - {id: 2, role: follower, neighbours: [1]}
  - {id: 3, role: follower, neighbours: [1, 2], yaw_deg: 90.0}
collision: {r: 0.10, eps1: 0.5, eps2: 0.1}
limits: {max_accel: 9.81, max_tilt_deg: 35.0}
rates: {control_hz: 33.0, mocap_hz: 100.0}
safety:
  staleness_s: 0.3
  geofence_min: [-2.5, -3.5, -2.0]
  geofence_max: [2.5, 1.5, 0.5]
  hold_before_land_s: 2.0
mission: {duration_s: 60.0, start_tolerance_m: 0.3, rms_window_start_s: 10.0}
sim: {dt: 0.01, initial_position_offset_m: 0.3, initial_velocity_offset_mps: 0.0, seed: 0, rate_tau: 0.0, thrust_tau: 0.0}
trajectory:
  agents:
    1: &leader
      type: piecewise
      time: relative            # each segment's block sees t - start
      segments:
        - start: 0.0
          block: {type: rotation, axis: [0.0, 0.0, -1.0], center: [0.0, -1.0, -1.0], offset: [0.0, 1.0, 0.0],
                  rate: 0.15707963267948966}
        - start: 40.0
          block: {type: static, point: [0.0, 0.0, -1.0]}
    2:
      type: sum
      terms:
        - *leader
        - {type: rotation, axis: [0.0, 0.0, 1.0], offset: [-0.8, 0.0, 0.0], rate: 0.5}
    3:
      type: sum
      terms:
        - *leader
        - type: rotation
          axis: [0.0, 0.0, 1.0]
          offset: [0.8, 0.0, 0.0]
          rate: 0.5
          scale: {type: piecewise_linear, times: [20.0, 25.0, 30.0], values: [1.0, 0.6, 1.0]}
