# The loop on a real axis: hardware_bridge (the axis through a UDP I/O device,
# docs/protocol.md) in place of plant_sim, and the controllers with config/paper.yaml, a
# scenario, and this file last (it sets realtime timing and kv below):
#   hardware_bridge     --ros-args --params-file config/hardware.yaml
#   force_controller    --ros-args --params-file config/paper.yaml --params-file config/scenarios/step_60mm.yaml --params-file config/hardware.yaml
#   mrac_controller     (the same three files)
#   reference_generator (the same three files)
# or `ros2 launch pneumrac_ros hardware.launch.py scenario:=step_60mm`.
# Every value's source is in its parameter description (`ros2 param describe
# /hardware_bridge <name>`) and in pneumrac_ros/core/params.py. Floats are written as floats.
/**/hardware_bridge:
  ros__parameters:
    # the UDP link (read-only): loopback by default, for `pneumrac emulate-device`
    bind_address: 127.0.0.1
    bind_port: 5005
    device_address: 127.0.0.1
    device_port: 5006
    rate_hz: 1000.0                 # device sample rate (1 kHz)
    heartbeat_period_s: 0.1
    # watchdogs (wall time)
    sensor_timeout_s: 0.05          # no sensor frame -> stop publishing state, fault, safe state
    command_timeout_s: 0.1          # no valve command -> fault, safe state
    # at rest, no command answering the last 2.5 ms of samples -> valve at null until the
    # next one (the chatter about the null, kept through a late cycle, slips a held piston)
    command_hold_s: 0.0025
    command_hold_velocity: 0.02     # m/s: "at rest" (velocity noise 2 mm/s rms)
    # calibration (read-only)
    position_gain: 0.01             # Midori LP-100F: 100 mm over 0-10 V -> 0.01 m/V
    position_zero_voltage: 5.0      # x = 0 at mid-stroke
    pressure_a_gain: 100000.0       # Festo SDE-16-10V/20mA: 0-10 bar gauge over 0-10 V
    pressure_a_offset: 101000.0     # + atmospheric (Table 1) -> Pa absolute
    pressure_b_gain: 100000.0
    pressure_b_offset: 101000.0
    sensor_voltage_min: -0.2        # outside: broken channel -> fault sensor_range
    sensor_voltage_max: 10.5
    # valve: Festo MPYE-5-M5-010-B, 0-10 V, 5 V = null
    valve_min_voltage: 0.0
    valve_max_voltage: 10.0
    valve_null_voltage: 5.0
    # safety limits
    soft_position_min: -0.045       # 5 mm inside the end stops of the SLT-16-100
    soft_position_max: 0.045
    pressure_max: 750000.0          # Pa absolute; supply 652.2 kPa abs
    # the sensor model's filters (section 5), at the frame rate
    velocity_filter_hz: 33.0
    acceleration_filter_hz: 30.0
    gap_fill_max: 50
# The controllers on a real (or emulated) axis. The device keeps its own clock, so the
# controllers run in realtime timing: each computes at once on every state with its
# latest input, so a sample reaches the valve in one hop (lockstep timing would chain
# reference -> MRAC -> force controller for every sample). Measured with the emulator
# (test/test_hw_bridge.py, step_60mm): sample -> valve command 0.7 ms on average under
# SCHED_RR, 0.9 ms without (lockstep timing: 1.0-1.3 ms and 2-3.4 ms).
/**:
  ros__parameters:
    mode: realtime
# Even so a loop of separate processes has about 1 ms from sample to valve command, and
# with Table 3's kv = 200 the loop keeps its accuracy only below about 0.3 ms (it
# limit-cycles at a few mm); kv = 100 (error dynamics wn = 63 rad/s, zeta = 0.79) keeps
# < 0.05 mm up to about 2 ms (benchmarks/command_gaps.py --delay-ms 2).
/**/mrac_controller:
  ros__parameters:
    kv: 100.0
# The same 1-3 ms of sample and transport delay make the force law's feed-forward of the
# measured acceleration (the x'' terms of fd_dot) a 40 Hz limit cycle of the force loop on
# some plants of the README's tolerance table (benchmarks/robustness.py): on a real axis the
# desired force's rate comes from the reference model alone.
    fd_dot_acceleration: false
# Friction: the estimates start from the model's friction (paper.yaml's plant: F_v 20 N s/m,
# F_c 3.6 / 3.0 N) instead of zero, F_v^ learns 3x faster than Table 3's gamma1, and while
# the reference moves the friction terms take the model's velocity (desired compensation):
# with 2-5 ms of sensing and valve lag the measured velocity turns a few ms after the
# model at a reversal. On the tolerance plants (benchmarks/robustness.py, seeds 1-3) the
# 1 Hz sine's error under 0.6 mm on 50, 47 and 43 of 50 (28, 20 and 21 without these
# three; the start values do most of it, see the README). `pneumrac identify` writes the
# start values of an axis.
    friction_regressor: model
    fv_hat0: 20.0
    fcpos_hat0: 3.6
    fcneg_hat0: 3.0
    gamma1: 30000.0
# Axes whose seals stick hard (2-3 N of break-away excess) hunt in a hold with these
# settings on some plants; config/stiction.yaml (last) adds a dither for them, on a loop
# whose cycles are not late (README, "How the figures hold on other plants").
