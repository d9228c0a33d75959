# A bench: the plant as a real axis differs from the controllers' model (the
# force_controller and mrac_controller sections of config/paper.yaml, which stay as they
# are). An overlay for plant_sim only, given after paper.yaml and the scenario:
#   pneumrac sim step_60mm --params config/paper.yaml --params config/bench.yaml
# Every realism effect is on (README, "Plant realism"); each value says where it comes
# from and what the controllers believe instead. Floats are written as floats.
/**/plant_sim:
  ros__parameters:
    # -- supply
    supply_pressure: 620000.0       # regulator set to 5.2 bar gauge and drifting (model: 652.2 kPa abs, Table 1)
    supply_drop: 25000.0            # 2 m of 4 mm tube and a filter-regulator: ~0.25 bar at the valve's full flow
    # -- valve (MPYE-5-M5-010-B as delivered, not as modelled)
    valve_max_area: 5.1e-06         # low end of the data sheet's +-10 % nominal flow (model: 5.66 mm^2)
    valve_dead_band: 0.015          # this spool's overlap (model: 1 % of travel)
    valve_null_offset: 0.06         # zero drift of the valve electronics, V (data sheet: about +-0.1 V)
    valve_area_exponent: 1.15       # round ports open progressively (model: linear)
    valve_leakage_area: 5.0e-08     # clearance leakage at null, ~2 l/min ANR per path at supply (model: none)
    valve_flow_asymmetry: 0.05      # the a-side paths pass 10 % more than the b-side ones (model: equal)
    # -- chambers
    dead_volume_a: 7.0e-06          # 0.6 m of tube on this side, longer than the 0.3 m modelled (model: 5 cm^3)
    dead_volume_b: 8.0e-06
    polytropic_exponent: 1.3        # fast moves are nearer adiabatic (model: 1.2)
    # -- load and friction
    moving_mass: 1.12               # a cable and a fixture the model does not know (model: 1.05 kg)
    coulomb_pos: 4.5                # seals run in (paper's estimates ~4.2 / 4.1 N; paper.yaml 3.6 / 3.0)
    coulomb_neg: 3.5
    stribeck_force: 1.8             # break-away 6.3 / 5.3 N
    viscous_friction: 30.0          # N s/m
    friction_model: lugre           # seals deflect before they slide (pre-sliding)
    lugre_stiffness: 150000.0       # ~40 um of pre-sliding at the break-away force
    lugre_damping: 400.0            # ~sqrt(sigma_0 M): the pre-sliding mode damped
    # -- sensors: calibration errors, lag, noise
    position_sensor_offset: 2.0e-05 # what is left of the zero after commissioning
    position_sensor_gain_error: 0.002  # LP-100F span against the ADC reference
    pressure_a_sensor_offset: 6000.0   # SDE-16 zero error: up to 1 % of its 10 bar span
    pressure_b_sensor_offset: -4000.0
    pressure_a_sensor_gain_error: 0.005
    pressure_b_sensor_gain_error: -0.005
    velocity_noise_std: 0.0005      # the analog differentiator's own output noise and ADC channel
    sensor_delay_samples: 1         # ADC pipeline and anti-aliasing: the state is one sample old
    # -- the loop
    transport_delay_samples: 1.5    # the DAQ writes each command at the next sample clock, plus ~0.5 ms of the loop
