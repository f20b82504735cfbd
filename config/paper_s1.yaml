# paper_s1.yaml - the paper's simulation scenario 1: a time-varying shape translating along y.
#
# Purpose:   offline simulation reproducing the paper's first MATLAB simulation (Section "Simulation results",
#            the time-varying-shape figure and its error plots). Simulation only: the desired z is +1 m for
#            agents 1 and 2, i.e. below a floor at z = 0, exactly as in the paper; simulate without ground.
# Vehicles:  4 ideal quadrotors, mass 0.42 kg (the paper's MATLAB), linear thrust curve (hover at 30 %: thrust up to 3.3 m g).
# Frames:    NED world (x north, y east, z down), FRD body, metres, seconds.
# Topology:  agent 1 leader, N_2 = {1}, N_3 = {2}, N_4 = {2, 3} (the paper's text; its MATLAB uses {1, 3},
#            which the loader accepts too: docs/control.md#e5).
# Gains:     followers k_p 1.9, k_d 3, n 20 (the paper's), collision term off (k_o 0). The paper's leader follows
#            its trajectory perfectly (its initial error is zero), so its gains do not matter there; kp 2.0,
#            kd 3.0 is this project's choice for a leader that starts off its trajectory.
# Trajectory: p1* = [1, t/5, 1], p2* = [-1 - 0.75 sin t, t/5, 1 + 0.75 sin t], p3* = [-1, t/5, -1],
#            p4* = [1, t/5, -1]; 82 s as the MATLAB run. Extent: x [-1.75, 1], y [0, 16.4], z [-1, 1.75] m.
name: paper_s1
description: "Paper simulation S1: time-varying shape, 4 agents, N2={1}, N3={2}, N4={2,3}, 82 s."
defaults:
  gains: {kp: 1.9, kd: 3.0, n: 20.0, ko: 0.0, k_yaw: 1.0}
  vehicle:
    mass: 0.42
    thrust_curve: {type: linear, hover_throttle: 0.3}
agents:
  - {id: 1, role: leader, gains: {kp: 2.0, kd: 3.0}}
  - {id: 2, role: follower, neighbours: [1]}
  - {id: 3, role: follower, neighbours: [2]}
  - {id: 4, role: follower, neighbours: [2, 3]}
collision: {r: 0.10, eps1: 0.5, eps2: 0.1}
limits: {max_accel: 19.62, max_tilt_deg: 45.0}
# The paper's law is continuous in time; 100 Hz keeps the zero-order hold small against n = 20.
rates: {control_hz: 100.0, mocap_hz: 100.0}
safety:
  staleness_s: 0.3
  geofence_min: [-5.0, -5.0, -5.0]
  geofence_max: [5.0, 25.0, 5.0]
  hold_before_land_s: 2.0
mission: {duration_s: 82.0, start_tolerance_m: 0.3, rms_window_start_s: 10.0}
# sim.dt: RK4 step of the continuous closed loop; stable for dt * n < 2.5 (n = 20), 0.1 s keeps the
# integration error near 1e-5 m (scripts/bench_sim.py).
sim: {dt: 0.1, initial_position_offset_m: 1.5, initial_velocity_offset_mps: 1.0, seed: 0, rate_tau: 0.0, thrust_tau: 0.0}
trajectory: {scenario: paper_s1}
