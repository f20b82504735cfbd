# The shared formation start (/formation/start, latched), announced by the leader once every vehicle is ready.

Auth auth

int64 t0_ns   # formation start t0 on the node clock [ns] (simulated time in lockstep)
