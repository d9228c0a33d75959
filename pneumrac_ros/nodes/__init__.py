"""The ROS 2 nodes of pneumrac_ros: thin rclpy wrappers around ``pneumrac_ros.core``.

One module per node, each with a ``main()`` console script (see setup.py);
``common`` holds the plumbing they share (parameters from the schema, contract
messages, input checks, QoS profiles, the main() body). Nothing here is imported
eagerly, so ``import pneumrac_ros.nodes`` works without rclpy.
"""
