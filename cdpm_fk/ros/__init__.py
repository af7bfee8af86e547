"""ROS 2 layer: the nodes, their parameters, message conversions, QoS, spinning."""
