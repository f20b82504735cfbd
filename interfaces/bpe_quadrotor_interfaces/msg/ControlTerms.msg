# The control law's terms of one tick (/vehicle{k}/control/terms), for plots and the flight report.
# NED [m, m/s, m/s^2], FRD [rad/s], N, s. Unknown values are NaN (no command computed yet, no motion capture).

float64 t                  # node clock [s]
float64 t_formation        # t - t0 [s], NaN before the start
uint8 phase                # mission phase code (supervision.mission.PHASE_CODES)
uint8 stream               # setpoint stream: 0 none, 1 hover, 2 law
float64 u_b_x              # bearing (leader: PD) term incl. u* [m/s^2, NED]
float64 u_b_y
float64 u_b_z
float64 u_c_x              # collision term [m/s^2, NED]
float64 u_c_y
float64 u_c_z
float64 u_x                # virtual acceleration used, after saturation [m/s^2, NED]
float64 u_y
float64 u_z
float64 omega_x            # body-rate setpoint sent [rad/s, FRD]
float64 omega_y
float64 omega_z
float64 thrust             # collective thrust setpoint sent [N]
bool thrust_clipped        # the thrust curve clipped the request
bool accel_saturated
bool tilt_saturated
bool inside_safety_radius  # a neighbour inside r + eps1: the collision term acts
float64 min_distance       # smallest neighbour distance [m] (inf: unknown or none)
float64 e_p_x              # p - p* from motion capture [m, NED] (followers: analysis only, not the law's)
float64 e_p_y
float64 e_p_z
float64 e_v_x              # v - v* [m/s, NED]
float64 e_v_y
float64 e_v_z
float64 tick_lateness_s    # tick start minus its due time [s, steady clock]
bool late                  # the tick started more than half a period late
uint64 late_ticks          # late ticks so far
float64 tick_period_s      # time since the previous tick [s] (jitter)
float64 newest_pose_age_s  # age of the newest neighbour pose when the setpoint left [s] (the leader: its own)
float64 oldest_pose_age_s  # age of the oldest neighbour pose used [s]
uint16[] neighbours        # neighbour ids, in the order of the vehicle's neighbour list
float64[] g_x              # unit bearing to each neighbour [NED], same order (NaN: not measured)
float64[] g_y
float64[] g_z
