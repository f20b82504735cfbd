"""Everything that speaks MAVLink (pymavlink): the PX4 vehicle link and the mock autopilot.

Nothing outside this package imports pymavlink.
"""
