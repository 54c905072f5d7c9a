"""ROS 2 side shared by the IMPLANT nodes: QoS profiles, message conversions, the node runner.

Everything here converts between ROS messages and implant_core's plain arrays; no algorithm lives here.
"""
