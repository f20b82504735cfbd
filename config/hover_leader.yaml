# hover_leader.yaml - one vehicle hovering: the second rung of the bring-up ladder, and the flight the thrust curve
#            is identified from (docs/hardware.md).
#
# Purpose:   fly a single vehicle (the leader's PD law on its own motion capture) at a fixed point 1 m above its
#            spawn point, on the real link: checks the link, the motion capture, PX4's take-off and landing, and
#            records a long hover for scripts/fit_thrust_curve.py. Reproduces no paper figure.
# Vehicles:  1 x Kopis CineWhoop 3", as in paper_flight.yaml (mass 0.410 kg, the paper's arctan thrust fit);
#            change mass and thrust_curve to your vehicle's.
# Frames:    NED world (x north, y east, z down), FRD body, metres, seconds. Altitude h = -z.
# Gains:     the leader's PD of paper_flight (kp 2.0, kd 3.0), no collision term (ko 0: no neighbours).
# Spawn:     the vehicle stands at [0, 2] (paper_flight's leader spawn) and hovers at [0, 2, -1].
name: hover_leader
description: "One vehicle hovering 1 m above its spawn point for the bring-up ladder and the thrust fit."
defaults:
  gains: {kp: 2.0, kd: 3.0, n: 5.0, ko: 0.0, k_yaw: 1.0}
  vehicle:
    mass: 0.410
    thrust_curve: {type: arctan, a: 12.38808, b: 0.01430, c: -0.54490, d: 6.22994}
agents:
  - {id: 1, role: leader, spawn: [0.0, 2.0]}
collision: {r: 0.10, eps1: 0.5, eps2: 0.1}
limits: {max_accel: 9.81, max_tilt_deg: 30.0}
rates: {control_hz: 33.0, mocap_hz: 100.0}
safety:
  staleness_s: 0.3
  geofence_min: [-2.0, -3.0, -2.6]
  geofence_max: [2.0, 3.0, 0.5]
  hold_before_land_s: 2.0
mission: {duration_s: 30.0, start_tolerance_m: 0.3, rms_window_start_s: 5.0}
preflight: {min_battery_pct: 60.0}
trajectory:
  agents:
    1: {type: static, point: [0.0, 2.0, -1.0]}
