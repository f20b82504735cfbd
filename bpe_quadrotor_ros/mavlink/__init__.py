"""Everything that speaks MAVLink (pymavlink): the PX4 vehicle link and the mock autopilot. Nothing else imports pymavlink."""
