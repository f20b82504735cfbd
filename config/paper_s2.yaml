# paper_s2.yaml - the paper's simulation scenario 2: a rigid shape rotating about and translating along y,
# shrinking to pass a window at t = 40 s.
#
# Purpose:   offline simulation reproducing the paper's second MATLAB simulation (Section "Simulation results",
#            the rescaling figure and its error plots). Simulation only (desired z reaches +3 m, below a floor at 0).
# Vehicles:  4 ideal quadrotors, mass 0.42 kg (the paper's MATLAB), linear thrust curve (hover at 30 %: thrust up to 3.3 m g).
# Frames:    NED world (x north, y east, z down), FRD body, metres, seconds.
# Topology:  a single directed path, N_i = {i - 1}.
# Gains:     followers k_p 1.9, k_d 3, n 20 (the paper's), collision term off (k_o 0). The paper's leader follows
#            its trajectory perfectly (its initial error is zero); kp 2.0, kd 3.0 is this project's choice.
# Trajectory: p1* = [0, 0.4 t, 0], p_i* = p1* + R_y(t/2) d_i, d_2 = (1 + |t - 40|/20) e3, d_3 = R_y(-2pi/3) d_2,
#            d_4 = R_y(-4pi/3) d_2; 80 s. The |t - 40| kink makes v* jump at t = 40 s (a trajectory breakpoint;
#            the paper's MATLAB restarts the integration there). Extent: x, z in [-3, 3], y [0, 32] m.
name: paper_s2
description: "Paper simulation S2: rotating rescaled rigid shape, 4 agents, N_i={i-1}, 80 s."
defaults:
  gains: {kp: 1.9, kd: 3.0, n: 20.0, ko: 0.0, k_yaw: 1.0}
  vehicle:
    mass: 0.42
    thrust_curve: {type: linear, hover_throttle: 0.3}
agents:
  - {id: 1, role: leader, gains: {kp: 2.0, kd: 3.0}}
  - {id: 2, role: follower, neighbours: [1]}
  - {id: 3, role: follower, neighbours: [2]}
  - {id: 4, role: follower, neighbours: [3]}
collision: {r: 0.10, eps1: 0.5, eps2: 0.1}
limits: {max_accel: 19.62, max_tilt_deg: 45.0}
# The paper's law is continuous in time; 100 Hz keeps the zero-order hold small against n = 20.
rates: {control_hz: 100.0, mocap_hz: 100.0}
safety:
  staleness_s: 0.3
  geofence_min: [-6.0, -6.0, -6.0]
  geofence_max: [6.0, 40.0, 6.0]
  hold_before_land_s: 2.0
mission: {duration_s: 80.0, start_tolerance_m: 0.3, rms_window_start_s: 10.0}
# sim.dt: RK4 step of the continuous closed loop; stable for dt * n < 2.5 (n = 20), 0.1 s keeps the
# integration error near 1e-5 m (scripts/bench_sim.py).
sim: {dt: 0.1, initial_position_offset_m: 1.5, initial_velocity_offset_mps: 1.0, seed: 0, rate_tau: 0.0, thrust_tau: 0.0}
trajectory: {scenario: paper_s2}
