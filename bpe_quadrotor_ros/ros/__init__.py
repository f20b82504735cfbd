"""The ROS edge shared by every node: the one ENU/FLU <-> NED/FRD conversion, topics and QoS (``io``), the
parameter layer (``param_schema``: one schema per node kind, generating declarations, checks, docs tables and
``--help``; the follower/leader schema in ``params``)."""
