"""The ROS edge shared by every node: the one ENU/FLU <-> NED/FRD conversion, topics and QoS (``io``), the
parameter layer (``params``) and the parameter tables it generates (``param_docs``)."""
