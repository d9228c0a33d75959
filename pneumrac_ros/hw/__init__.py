"""Real hardware: the UDP protocol to the axis's I/O device and a device emulator.

- :mod:`pneumrac_ros.hw.protocol`: frames (pack/unpack, CRC-32, versioning),
  sequence tracking, sensor calibration, the state filters (no rclpy);
- :mod:`pneumrac_ros.hw.emulator`: ``pneumrac emulate-device``, the core plant
  serving the protocol in real time, with fault injection (no rclpy);
- the ROS side is the ``hardware_bridge`` node (:mod:`pneumrac_ros.nodes.hardware_bridge`).

The protocol is specified byte by byte in ``docs/protocol.md``.
"""
