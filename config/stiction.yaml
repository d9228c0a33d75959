# For an axis whose seals stick hard: a dither in the holds, after config/hardware.yaml.
#   mrac_controller --ros-args --params-file config/paper.yaml --params-file config/scenarios/step_60mm.yaml \
#       --params-file config/hardware.yaml --params-file config/stiction.yaml
# A break-away from stiction with 2-3 N of excess over the Coulomb level, through 2-5 ms of
# sensing and valve lag, is a slip of 0.25-0.35 mm whatever error it starts from: the hold
# hunts from one side of the target to the other. A 7 N, 100 Hz sinusoid in the desired
# force while the reference stands still keeps the seals from sticking, and the piston
# creeps onto the target; the at-rest friction direction then takes e through a 5 ms
# low-pass (the steep at-rest term rings at ~40 Hz where the friction yields in pre-sliding).
# On the README's tolerance plants (benchmarks/robustness.py --controllers
# config/hardware.yaml config/stiction.yaml) holds under 0.05 mm on 50, 49 and 47 of 50
# (seeds 1-3) and 0, 1 and 3 draws hunting, against 43, 45, 40 and 5, 4, 11 without.
# Not the default, because the dither wants every cycle on time: a late cycle (the device
# keeps the last command) holds the valve at a dither peak: replayed late cycles
# (benchmarks/late_cycles.py --params config/stiction.yaml) make 21 of 40 holds hunt with
# it, none without. On the emulated axis (benchmarks/hil_loop.py, the matched plant, which
# does not need it) 16 of 20 runs under 0.05 mm with it and 30 of 30 without, normal
# scheduling; 19 of 20 with it at --priority 50. Use it with real-time priority (`pneumrac
# bringup --priority N`, the axis's priority parameter) and watch `~/diagnostics`' missed
# cycles.
/**/mrac_controller:
  ros__parameters:
    rest_dither_amplitude: 7.0
    rest_dither_frequency: 100.0
    rest_error_filter: 0.005
