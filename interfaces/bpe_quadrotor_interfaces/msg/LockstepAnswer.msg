# A controller process's answer to the simulated clock (/lockstep/ack, lockstep flights only): the vehicles it
# ticked at simulated time t, and those that will not tick again. The clock owner steps the simulation once every
# vehicle has answered for t; /clock itself stays rosgraph_msgs/Clock.

Auth auth

int64 t_ns            # the simulated time answered [ns]
uint16[] ticked       # vehicles ticked at t
uint16[] finished     # vehicles that will not tick again
