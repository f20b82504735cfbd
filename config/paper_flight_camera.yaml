# paper_flight_camera.yaml - the paper's flight experiment on bearings from simulated onboard cameras.
#
# Purpose:   the paper's flight (paper_flight.yaml: same vehicles, graph, gains, trajectory, geofence and spawn row)
#            with the bearings measured by one camera per vehicle instead of derived from motion capture: the
#            future work the paper's conclusion names ("onboard vision systems ... a limited field of view").
#            Compare with paper_flight.yaml flown the same way (docs/cameras.md; scripts/camera_sweep.py).
# Vehicles:  3 x Kopis CineWhoop 3" (paper_flight.yaml), each with one forward-looking camera: 90 deg horizontal and
#            90 deg vertical field of view, 640 px wide (f = 320 px), pitched up 30 deg because the leader flies 34 to
#            60 deg above follower 2 (desired geometry), 30 Hz, 1 px noise (about 0.18 deg at the centre), 30 ms
#            latency (compensated by the follower: each bearing is carried from its image time to the tick by the
#            relative velocity over the desired distance), 2 % of detections lost, 0.08 m body radius as an occluder.
# Frames:    NED world (x north, y east, z down), FRD body, metres, seconds. Altitude h = -z.
# Sensing:   followers fly on /vehicle{k}/bearing/vehicle{j} (published by the mock only while j is in view); a
#            neighbour's velocity is its own broadcast (/vehicle{j}/velocity), never its motion capture. Distances are
#            unknown, so the collision term is off (docs/cameras.md#collision).
# Yaw:       the cameras' yaw policy (cameras.yaw_gain 6/s) points each follower's camera at its neighbours: a
#            follower turns once a neighbour is within 10 deg of the edge of the view. The spawn headings face the
#            neighbours: follower 2 (south end of the row) north, follower 3 (north end) south.
# Gains:     paper_flight.yaml's (followers k_p 5.5, k_d 5.2, n 5.0; leader PD 2.0 / 3.0); k_o is ignored on camera
#            bearings (no distances). Limits as paper_flight.yaml.
# Staleness: 1.5 s (paper_flight.yaml: 0.3 s). A follower flies a neighbour that is out of view on its predicted
#            bearing (the last one carried forward by the relative velocity over the desired distance) for up to
#            cameras.predict_max_s = 1.5 s: in the spawn row's crossing follower 3 passes beneath its leader and loses
#            it for about 0.8 s.
name: paper_flight_camera
description: "Paper flight experiment on onboard-camera bearings (90 deg FOV): 3 Kopis CineWhoop 3in, 130 s."
defaults:
  gains: {kp: 5.5, kd: 5.2, n: 5.0, ko: 0.4, k_yaw: 1.0}
  vehicle:
    mass: 0.410
    thrust_curve: {type: arctan, a: 12.38808, b: 0.01430, c: -0.54490, d: 6.22994}
agents:
  - {id: 1, role: leader, gains: {kp: 2.0, kd: 3.0, ko: 0.0}, spawn: [0.0, 2.0]}
  - {id: 2, role: follower, neighbours: [1], spawn: [-1.0, 2.0], yaw_deg: 0.0}
  - {id: 3, role: follower, neighbours: [1, 2], spawn: [1.0, 2.0], yaw_deg: 180.0}
# r (and k_o above) are the paper's; eps1 and eps2 are this project's choice, the paper gives none (its flight code
# has no threshold at all): docs/control.md#collision-settings.
collision: {r: 0.10, eps1: 0.5, eps2: 0.1}
limits: {max_accel: 19.62, max_tilt_deg: 45.0}
# control at the paper's 33 Hz. mocap_hz is the motion-capture rate the mock vehicles publish (scripts/fly passes it):
# 100 Hz, an OptiTrack/Vicon-class arena rate.
rates: {control_hz: 33.0, mocap_hz: 100.0}
safety:
  staleness_s: 1.5
  geofence_min: [-2.0, -3.0, -2.6]
  geofence_max: [2.0, 3.0, 0.5]
  hold_before_land_s: 2.0
mission: {duration_s: 130.0, start_tolerance_m: 0.3, rms_window_start_s: 10.0}
sim: {dt: 0.01, initial_position_offset_m: 0.3, initial_velocity_offset_mps: 0.0, seed: 0, rate_tau: 0.0, thrust_tau: 0.0}
trajectory: {scenario: paper_flight}
cameras:
  mounts: [{yaw_deg: 0.0, pitch_deg: 30.0}]
  hfov_deg: 90.0
  vfov_deg: 90.0
  range_m: 10.0
  rate_hz: 30.0
  width_px: 640.0
  pixel_std_px: 1.0
  latency_s: 0.03
  dropout: 0.02
  body_radius_m: 0.08
  bearing_source: topic
  yaw_gain: 6.0
  yaw_margin_deg: 10.0
  latency_compensation: true
  predict_max_s: 1.5
