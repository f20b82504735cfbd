"""Everything that pretends to be PX4 and the arena: physics and PX4's inner loops, the autopilot's MAVLink state
machine, its parameters, one vehicle stepped with explicit times, its UDP endpoint, and the mock_fleet and
mock_vehicle nodes (mock_fleet is also the lockstep clock owner). The real side (``mavlink/``, ``nodes/``) never
imports this package."""
