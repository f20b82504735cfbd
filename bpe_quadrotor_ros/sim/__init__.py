"""Vehicle models and the offline closed-loop simulator: numpy only, NED/FRD, SI units."""
