# One vehicle's mission state (/vehicle{k}/state): published at once on every change, else at 10 Hz.
# Read by the other vehicles' health rules, the leader's start, the flight tool and the recorder.

Auth auth

uint16 id              # vehicle id
string role            # "leader" or "follower"
float64 t              # node clock at publication [s] (simulated time in lockstep)
string phase           # mission phase (WAIT_LINK, PRESTREAM, ARMING, TAKEOFF, READY, OFFBOARD, FORMATION, ...)
bool ready             # at its start point, holding, ready for the formation start
bool healthy           # no current fault
string[] faults        # current fault reasons
string[] failures      # failures its mission recorded (non-empty: it is on the safe path)
bool link_alive        # MAVLink heartbeat alive
bool armed
string mode            # PX4 mode as the link reports it
float64 t0             # formation start [s, node clock]; NaN until known
bool finished          # its mission ended
bool success           # ... as planned
uint64 ticks           # control ticks so far
uint64 late_ticks      # ticks that started more than half a period late
string[] rejected_topics   # motion-capture topics whose last sample was refused ...
string[] rejected_reasons  # ... and why (same length)
