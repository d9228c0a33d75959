"""Running experiments: scenarios offline and on the ROS nodes, into bags and a report.

- :mod:`~pneumrac_ros.experiments.report`: ``pneumrac report`` / ``pneumrac demo``, every
  scenario offline (core) and on the nodes as separate processes, then the report page
  written by :mod:`pneumrac_ros.analysis.report`;
- :mod:`~pneumrac_ros.experiments.processes`: one scenario on the nodes as separate OS
  processes, lockstep, recorded to a bag (the ROS column; the ROS benchmarks start
  their processes with it too);
- :mod:`~pneumrac_ros.experiments.goal_client`: an application's node, sending goals
  and trajectories and keeping what it hears (the goals benchmark, the goals test);
- :mod:`~pneumrac_ros.experiments.commands`: those CLI sub-commands.

This is the layer above the others: it starts nodes (:mod:`pneumrac_ros.nodes`), runs
the core, writes bags and has them analysed. What only reads bags is in
:mod:`pneumrac_ros.analysis`. Nothing here is imported eagerly, so
``import pneumrac_ros.experiments`` works without rclpy.
"""
