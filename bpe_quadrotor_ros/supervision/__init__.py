"""Pure state machines that supervise a vehicle, each stepped with the time passed in: the mission and its safety
rules (``mission``), failure propagation through the sensing graph (``health``) and the MAVLink link session
(``link_session``: heartbeats, commands with retries, mode confirmation, stream rates)."""
