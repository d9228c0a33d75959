# Goals from an application: the axis holds where it stands and follows position goals
# (pneumrac/goal, std_msgs/Float64, m) and trajectories (pneumrac/joint_trajectory,
# trajectory_msgs/JointTrajectory, joint 'axis'), shaped to 0.2 m/s and 2 m/s^2; it runs
# until stopped, in realtime (a machine commanded by an application runs on the wall
# clock). pneumrac/in_position turns true when a move is complete.
#   pneumrac bringup --scenario goals
#   ros2 topic pub --once /pneumrac/goal std_msgs/msg/Float64 "{data: 0.0125}"
/**:
  ros__parameters:
    mode: realtime
    duration: 0.0
/**/plant_sim:
  ros__parameters:
    initial_position: 0.0
/**/reference_generator:
  ros__parameters:
    waveform: goal
# The friction estimates start from what step_60mm converges to (about 4 N each way), as
# on a machine that has run before (the payload scenarios do the same): a cold start
# learns them during the first moves.
#
# Point-to-point motion is judged by how soon a move is complete (pneumrac/in_position),
# and a piston that stops a few hundredths of a millimetre short waits for the at-rest
# friction terms to break it away, so the at-rest integral runs 1.5x faster here.
# Measured offline, 20 mm moves (README, "Driving the axis from an application"):
# in_position at worst 0.81 s instead of 0.93 s; on the README's 50 tolerance plants
# (benchmarks/robustness.py with this section) step holds < 0.05 mm on 43 of 50 as with
# the defaults, but 7 hunt instead of 5, so it is not the default. (rest_error 0.2 mm,
# set here before, is the default now.)
/**/mrac_controller:
  ros__parameters:
    fcpos_hat0: 4.0
    fcneg_hat0: 4.0
    rest_integral_gain: 150000.0
