# paper_flight.yaml - the paper's flight experiment: three quadrotors on circles of varying radius, climbing.
#
# Purpose:   fly (PX4 SITL or real vehicles, or mock vehicles) and simulate offline the experiment of the paper's
#            Section "Experimental results" (Figs. 10 and 11: 3D trajectories and errors).
# Vehicles:  3 x Kopis CineWhoop 3", mass 0.410 kg, thrust T[N] = a atan(b x + c) + d, x in [0, 100] %
#            (a, b, c, d) = (12.38808, 0.01430, -0.54490, 6.22994) (docs/control.md#scenarios, flight experiment).
# Frames:    NED world (x north, y east, z down), FRD body, metres, seconds. Altitude h = -z.
# Topology:  agent 1 leader (knows its position), N_2 = {1}, N_3 = {1, 2}.
# Gains:     followers k_p 5.5, k_d 5.2, k_o 0.4, n 5.0, r 0.10 m, 33 Hz: the paper's text. (The published
#            code's 3.5/5.0 follower and 7.0/6.5 leader gains are another tuning.) They violate the paper's
#            sufficient gain condition (k_p < 4/N_i - 4/(k_d^2 N_i^3) = 3.85 for N_i = 1): the loader warns.
#            The paper gives no leader gains: kp 2.0, kd 3.0 is this project's choice (a PD on the leader).
# Trajectory: the published code's p_i* = [A_i sin(w t - i pi/2), A_i cos(w t - i pi/2), z_i(t)], i = 0, 1, 2,
#            w = 2 pi 0.25 rad/s, A and z piecewise linear with knots 30, 80, 130 s (see control/trajectory.py).
#            Desired extent over 0..130 s: x, y in [-1.5, 1.5] m, z in [-2.1, -0.5] m (0.5 to 2.1 m altitude).
# Geofence:  the paper's arena is 3 m x 6 m x 2 m, but its own trajectory spans 3.0 m x 3.0 m and climbs to
#            2.1 m, so a box of the arena's size cannot contain it with margin. The box below is the desired
#            extent plus 0.5 m (x: 4 m, y: the arena's 6 m, z: from 0.5 m below the floor to 2.6 m altitude):
#            shrink it to your real arena and check the trajectory still fits (the loader refuses if not).
# Spawn:     an arena start, away from the formation slots: the three vehicles stand in a row along the east side
#            (y = 2.0 m, 1 m inside the geofence), 1 m apart, the leader in the middle, follower 2 south, follower 3
#            north. Each takes off vertically to its start altitude (leader 1.0 m, followers 0.5 m), holds, and flies
#            to its slot when the formation starts. On the way, follower 3 crosses follower 2's path and comes within
#            r + eps1 = 0.6 m of it, so the collision term acts during the initial convergence (the paper's Fig. 12).
#            Remove the spawn keys to start every vehicle under its slot (x_i*(0), y_i*(0)) instead.
name: paper_flight
description: "Paper flight experiment: 3 Kopis CineWhoop 3in, N2={1}, N3={1,2}, 130 s."
defaults:
  gains: {kp: 5.5, kd: 5.2, n: 5.0, ko: 0.4, k_yaw: 1.0}
  vehicle:
    mass: 0.410
    thrust_curve: {type: arctan, a: 12.38808, b: 0.01430, c: -0.54490, d: 6.22994}
agents:
  - {id: 1, role: leader, gains: {kp: 2.0, kd: 3.0, ko: 0.0}, spawn: [0.0, 2.0]}
  - {id: 2, role: follower, neighbours: [1], spawn: [-1.0, 2.0]}
  - {id: 3, role: follower, neighbours: [1, 2], spawn: [1.0, 2.0]}
# r (and k_o above) are the paper's; eps1 and eps2 are this project's choice, the paper gives none (its flight code
# has no threshold at all): docs/control.md#collision-settings.
collision: {r: 0.10, eps1: 0.5, eps2: 0.1}
limits: {max_accel: 19.62, max_tilt_deg: 45.0}
# control at the paper's 33 Hz. mocap_hz is the motion-capture rate the mock vehicles publish (scripts/fly passes it):
# 100 Hz, an OptiTrack/Vicon-class arena rate.
rates: {control_hz: 33.0, mocap_hz: 100.0}
safety:
  staleness_s: 0.3
  geofence_min: [-2.0, -3.0, -2.6]
  geofence_max: [2.0, 3.0, 0.5]
  hold_before_land_s: 2.0
mission: {duration_s: 130.0, start_tolerance_m: 0.3, rms_window_start_s: 10.0}
sim: {dt: 0.01, initial_position_offset_m: 0.3, initial_velocity_offset_mps: 0.0, seed: 0, rate_tau: 0.0, thrust_tau: 0.0}
trajectory: {scenario: paper_flight}
