"""The bearing-based control law: numpy only, NED/FRD, SI units, time passed in (never read from a clock)."""
