"""Parameter schema of every node, and the ROS 2 params-file reader.

One declarative table per node. The ROS nodes turn each entry into a
``ParameterDescriptor`` (description with units, range, read-only flag); the
offline runner and the CLI validate params files against the same table, so a
file that the offline runner accepts is one the nodes accept, and the other way
round.

Names follow the paper's symbols in snake_case and SI units (design.md 4).
Every value's source or reasoning is in its description, and the long form is
in config/paper.yaml.
"""

import math
import os
from dataclasses import dataclass, field

import yaml

from .errors import ParameterError, ScenarioError

KPA = 1e3
MM = 1e-3
MM2 = 1e-6


@dataclass(frozen=True)
class Param:
    """One parameter: name, default, description (with unit), constraints.

    ``kind`` is 'double', 'integer', 'bool' or 'string'. ``lo``/``hi`` bound
    numbers (inclusive unless ``lo_open``/``hi_open``); ``choices`` bounds strings.
    ``read_only`` parameters are structural: set at start-up, not live.
    """
    name: str
    default: object
    description: str
    unit: str = ''
    lo: float = None
    hi: float = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()
    read_only: bool = False
    kind: str = field(default='')

    def __post_init__(self):
        if not self.kind:
            d = self.default
            kind = ('bool' if isinstance(d, bool) else 'integer' if isinstance(d, int)
                    else 'double' if isinstance(d, float) else 'string')
            object.__setattr__(self, 'kind', kind)

    def rule(self):
        """The constraint, in words, for error messages and descriptors."""
        if self.choices:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        if self.kind in ('double', 'integer'):
            parts = []
            if self.lo is not None:
                parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
            if self.hi is not None:
                parts.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
            return ('must be ' + ' and '.join(parts)) if parts else 'any finite number'
        return f'a {self.kind}'

    def coerce(self, value, source=''):
        """Return ``value`` converted to this parameter's type, or raise ParameterError.

        An integer given for a double is accepted as that number (a user types
        ``ros2 param set /mrac_controller kp 4000``); a bool is never a number.
        """
        k = self.kind
        if k == 'double':
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(self.name, f'expected a floating-point number, got {value!r}', source)
            value = float(value)
            if not math.isfinite(value):
                raise ParameterError(self.name, f'must be finite, got {value!r}', source)
        elif k == 'integer':
            if isinstance(value, bool) or not isinstance(value, int):
                if isinstance(value, float) and value.is_integer():
                    value = int(value)
                else:
                    raise ParameterError(self.name, f'expected an integer, got {value!r}', source)
        elif k == 'bool':
            if not isinstance(value, bool):
                raise ParameterError(self.name, f'expected true or false, got {value!r}', source)
        elif k == 'string':
            if not isinstance(value, str):
                raise ParameterError(self.name, f'expected a string, got {value!r}', source)
        if self.choices and value not in self.choices:
            raise ParameterError(self.name, f'{value!r} is not {self.rule()}', source)
        if k in ('double', 'integer'):
            bad = ((self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo))
                   or (self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi)))
            if bad:
                raise ParameterError(self.name, f'{value!r} out of range: {self.rule()}', source)
        return value


#: Physically meaningful ranges, by parameter name, for the bounds a parameter's own entry
#: leaves open: a value outside one is not a setting of a servo-pneumatic axis (kp = 1e300
#: is not a gain) and is refused at start-up and live. Generous on purpose: each is one or
#: more orders of magnitude beyond what a bench uses.
PHYSICAL_RANGES = {
    # time, s
    'lockstep_timeout_s': (None, 3600.0), 'start_timeout_s': (None, 3600.0),
    'duration': (None, 1.0e7), 'payload_time': (None, 1.0e7), 'start_time': (None, 1.0e7),
    'chirp_duration': (None, 1.0e7), 'max_bag_duration': (None, 1.0e7),
    'start_offset': (None, 1.0e7), 'clock_period_s': (None, 3600.0),
    'wait_timeout_s': (None, 3600.0), 'step_timeout_s': (None, 3600.0),
    # gas and geometry (Pa abs, K, J/kg/K, m^2, m, m^3)
    'supply_pressure': (None, 5.0e6), 'atmospheric_pressure': (None, 2.0e5),
    'initial_pressure_b': (None, 5.0e6), 'pressure_max': (None, 1.0e7),
    'temperature': (None, 1000.0), 'gas_constant': (None, 1.0e4),
    'area_a': (None, 0.1), 'area_b': (None, 0.1), 'stroke': (None, 10.0),
    'dead_volume_a': (None, 0.01), 'dead_volume_b': (None, 0.01),
    'valve_max_area': (None, 1.0e-3), 'kappa': (None, 1.0e-3),
    'valve_bandwidth_hz': (None, 1.0e4),
    # pressure transducers, Pa/V and Pa
    'pressure_a_gain': (None, 1.0e7), 'pressure_b_gain': (None, 1.0e7),
    'pressure_a_offset': (None, 1.0e7), 'pressure_b_offset': (None, 1.0e7),
    # mass, gravity, friction (kg, m/s^2, N, m/s, N*s/m)
    'moving_mass': (None, 1000.0), 'payload_mass': (None, 1000.0), 'mass': (None, 1000.0),
    'gravity': (None, 100.0),
    'coulomb_pos': (None, 1.0e4), 'coulomb_neg': (None, 1.0e4), 'stribeck_force': (None, 1.0e4),
    'stribeck_velocity': (None, 10.0), 'viscous_friction': (None, 1.0e5),
    # sensors (m, Pa, Hz)
    'position_noise_std': (None, 0.01), 'mains_noise_60hz': (None, 0.01),
    'mains_noise_180hz': (None, 0.01), 'position_quantization': (None, 0.01),
    'pressure_noise_std': (None, 1.0e5), 'pressure_quantization': (None, 1.0e5),
    'velocity_filter_hz': (None, 1.0e4), 'acceleration_filter_hz': (None, 1.0e4),
    # force loop (N)
    'phi': (None, 1.0e4),
    # reference model and MRAC gains (rad/s, rad/s^2, kg^2/m^2, kg^2/s^2); the reference
    # model at 1 kHz stays meaningful up to omega_n ~ 1000 rad/s
    'omega_n': (None, 1000.0), 'zeta': (None, 10.0), 'kv': (None, 1.0e4), 'kp': (None, 1.0e7),
    'eta': (None, 1.0e4), 'gamma1': (None, 1.0e9), 'gamma2': (None, 1.0e8), 'gamma3': (None, 1.0e8),
    # estimates and their bounds (N*s/m, N)
    'fv_hat0': (-1.0e4, 1.0e4), 'fcpos_hat0': (-1.0e4, 1.0e4), 'fcneg_hat0': (-1.0e4, 1.0e4),
    'fv_min': (-1.0e4, 1.0e4), 'fv_max': (-1.0e4, 1.0e4), 'fc_min': (-1.0e4, 1.0e4),
    'fc_max': (-1.0e4, 1.0e4), 'fc_mean_min': (-1.0e4, 1.0e4),
    'e1_dead_zone': (None, 10.0), 'adapt_error_max': (None, 1.0), 'rest_velocity': (None, 10.0),
    'rest_error': (None, 1.0), 'rest_integral_gain': (None, 1.0e9),
    'rest_integral_limit': (None, 1.0e4),
    # references (m or N, Hz, m/s or N/s)
    'amplitude': (None, 1.0e4), 'offset': (-1.0e4, 1.0e4), 'frequency': (None, 1000.0),
    'ramp_rate': (-1.0e4, 1.0e4), 'chirp_f0': (None, 1000.0), 'chirp_f1': (None, 1000.0),
    # recorder, bytes
    'max_bag_size': (None, 1 << 50), 'noise_seed': (None, 2 ** 63 - 1),
}


def _p(name, default, description, unit='', **kw):
    lo, hi = PHYSICAL_RANGES.get(name, (None, None))
    if kw.get('lo') is None and lo is not None:
        kw['lo'] = lo
    if kw.get('hi') is None and hi is not None:
        kw['hi'] = hi
    return Param(name, default, description, unit, **kw)


# --- the physical model shared by the true plant and the force controller's model.
# The force controller carries its own copy (its model of the plant), so a user can
# study model mismatch by changing one node's values and not the other's.
def _gas_and_geometry(plant=False):
    """Shared entries; on the plant the geometry is structural (read-only at runtime)."""
    ro = plant
    return [
        _p('supply_pressure', 652.2 * KPA, 'Supply pressure P_s (Table 1)', 'Pa', lo=0.0, lo_open=True),
        _p('atmospheric_pressure', 101.0 * KPA, 'Atmospheric pressure P_atm (Table 1)', 'Pa',
           lo=0.0, lo_open=True),
        _p('temperature', 300.0, 'Air temperature T (Table 1)', 'K', lo=0.0, lo_open=True),
        _p('gas_constant', 287.0, 'Specific gas constant R (Table 1)', 'J/kg/K', lo=0.0, lo_open=True),
        _p('specific_heat_ratio', 1.4, 'Ratio of specific heats k (Table 1), used by Eq. 11-12', '',
           lo=1.0, lo_open=True, hi=2.0),
        _p('discharge_coeff', 0.2939, 'Valve discharge coefficient C_f (Table 1)', '',
           lo=0.0, lo_open=True, hi=1.0),
        _p('critical_pressure_ratio', 0.528, 'Choked/unchoked boundary C_r (Table 1)', '',
           lo=0.0, lo_open=True, hi=1.0, hi_open=True),
        _p('area_a', 402.12 * MM2, 'Piston area A_a, cap side (Table 1; SLT-16: 2 x 16 mm pistons)', 'm^2',
           lo=0.0, lo_open=True, read_only=ro),
        _p('area_b', 345.58 * MM2, 'Piston area A_b, rod side (Table 1; 2 x 6 mm rods)', 'm^2',
           lo=0.0, lo_open=True, read_only=ro),
        _p('stroke', 0.1, 'Cylinder stroke L (SLT-16-100); x = 0 at mid-stroke', 'm', lo=0.0, lo_open=True, read_only=ro),
        _p('dead_volume_a', 5.0e-6,
           'Dead volume of chamber a: cylinder end cap, port and ~0.3 m of 4 mm tube (PUN-4, 2.6 mm bore)',
           'm^3', lo=0.0, lo_open=True, read_only=ro),
        _p('dead_volume_b', 5.0e-6, 'Dead volume of chamber b (same tubing as a)', 'm^3', lo=0.0, lo_open=True, read_only=ro),
        _p('valve_max_area', 5.66 * MM2,
           'Orifice area at full spool travel: MPYE-5-M5-010-B 100 l/min (ANR) at 6 -> 5 bar gauge, '
           'with C_f folded in by Eq. 11', 'm^2', lo=0.0, lo_open=True),
        _p('valve_dead_band', 0.01,
           'Spool dead band (overlap) as a fraction of spool travel; the MPYE has a small overlap', '',
           lo=0.0, hi=0.5),
    ]


def _joint(with_geometry=False):
    """The axis in the robot model: joint_states (sensor_msgs/JointState) from the plant side."""
    out = [
        _p('joint_name', 'axis', 'The name of this axis\'s joint in joint_states and the robot model '
           '(set under /**)', '', read_only=True),
        _p('joint_state_rate_hz', 100.0, 'joint_states (position x, velocity x\', effort = the actuation '
           'force of Eq. 5 from the measured pressures) this often, in samples of the loop; 0: none',
           'Hz', lo=0.0, hi=20000.0, read_only=True),
    ]
    if with_geometry:      # the bridge's model of the cylinder, for the effort (Table 1)
        out += [
            _p('area_a', 402.12 * MM2, 'Piston area A_a (Table 1), for the effort of joint_states', 'm^2',
               lo=0.0, lo_open=True, read_only=True),
            _p('area_b', 345.58 * MM2, 'Piston area A_b (Table 1), for the effort of joint_states', 'm^2',
               lo=0.0, lo_open=True, read_only=True),
            _p('atmospheric_pressure', 101.0 * KPA, 'Atmospheric pressure P_atm (Table 1), for the '
               'effort of joint_states', 'Pa', lo=0.0, lo_open=True, read_only=True),
        ]
    return out


def _mode(what):
    """The loop's timing mode, one for every node (set under /** only)."""
    return _p('mode', 'lockstep', f'Timing of the loop (set for every node with /**): {what}', '',
              choices=('lockstep', 'realtime'), read_only=True)


def _time_gap():
    """Stamp sanity of a node that pairs its inputs by stamp (nodes/pairing.py)."""
    return _p('max_time_gap_s', 1.0, 'Stamp sanity: a state stamp that moves forward by more than this '
              '(or goes back) does not continue the run and is dropped, unless 3 consecutive stamps '
              'agree on the new time base; an input stamped this far ahead of the newest state is '
              'dropped', 's', lo=0.0, lo_open=True, hi=3600.0)


def _travel():
    """The travel the reference may command, and the stroke a measurement can lie in
    (loop-wide: set under /** in config/paper.yaml)."""
    return [
        _p('travel_min', -0.045, 'Lowest position the reference may command (5 mm inside the end stop '
           'at -stroke/2 of the SLT-16-100, as the bridge\'s soft limit); a reference, goal or setting '
           'beyond it is refused', 'm', lo=-1.0, hi=1.0),
        _p('travel_max', 0.045, 'Highest position the reference may command (5 mm inside the end stop '
           'at +stroke/2)', 'm', lo=-1.0, hi=1.0),
        _p('stroke', 0.1, 'Cylinder stroke (SLT-16-100), x = 0 mid-stroke: a measured position beyond '
           'stroke/2 + 10 mm is implausible and dropped', 'm', lo=0.0, lo_open=True, hi=10.0,
           read_only=True),
    ]


PLANT_PARAMS = [
    _mode('lockstep: the plant owns sim time and steps when the valve command stamped k arrives; '
          'realtime: a wall-clock timer at rate_hz'),
    _p('rate_hz', 1000.0, 'Control and sensor sampling rate', 'Hz', lo=10.0, hi=20000.0, read_only=True),
    _p('physics_substeps', 10, 'Integrator substeps per control period (10 -> 10 kHz physics)', '',
       lo=1, hi=100, read_only=True),
    _p('lockstep_timeout_s', 1.0, 'Lockstep: wall time to wait for the valve command of a step; '
       'then the step is taken with the valve at null (counted, logged)', 's', lo=0.0, lo_open=True),
    _p('command_timeout_s', 0.1, 'Realtime: no valve command for this long (wall time) puts the valve '
       'at null until commands come again, as a real I/O device\'s watchdog does', 's',
       lo=0.0, lo_open=True, hi=60.0),
    _p('start_timeout_s', 0.0, 'Wall time to wait for the peers before stepping anyway; 0: wait until '
       'they come (naming who is missing every few seconds)', 's', lo=0.0),
    _p('state_subscribers', 3, 'Start stepping once this many subscribers of the state are matched '
       '(3: reference generator, MRAC, force controller; add one per separately started recorder or '
       'observer that must not miss the start)', '', lo=1, hi=100, read_only=True),
    _p('clock_decimation', 10, 'Publish /clock every N steps (1 = every step); the loop itself '
       'uses the sample time in element 0', '', lo=1, hi=100000, read_only=True),
    _p('duration', 0.0, 'End of the experiment in sample time: the plant stops stepping (a standalone '
       'plant_sim then exits); 0 = run until stopped. One run length for the whole loop: the scenario '
       'files set it for every node with /**, at start-up', 's', lo=0.0, read_only=True),
    *_joint(),
    _p('publish_truth', True, 'Publish the noise-free plant state on /pneumrac/plant/truth', '',
       read_only=True),
    *_gas_and_geometry(plant=True),
    _p('polytropic_exponent', 1.2, 'Polytropic exponent gamma of Eq. 7 for the true chambers '
       '(between isothermal 1.0 and adiabatic 1.4; Richer and Hurmuzlu 2000)', '', lo=1.0, hi=1.67),
    _p('valve_bandwidth_hz', 110.0, 'Spool natural frequency (MPYE-5-M5: about 100-125 Hz cut-off)', 'Hz',
       lo=1.0, read_only=True),
    _p('valve_damping', 0.7, 'Spool damping ratio (second-order spool; ~2 ms equivalent lag)', '',
       lo=0.05, hi=5.0, read_only=True),
    _p('moving_mass', 1.05, 'Moving mass: 0.67 kg slide + 0.38 kg payload (section 5.2)', 'kg',
       lo=0.0, lo_open=True),
    _p('payload_mass', 0.0, 'Extra mass grasped at payload_time (section 5.3: 0.73 kg)', 'kg', lo=0.0),
    _p('payload_time', 0.0, 'Sample time at which payload_mass is added', 's', lo=0.0),
    _p('theta', 0.0, 'Inclination from vertical; gravity acts along +x at theta = 0 (Eq. 18)', 'rad',
       lo=-math.pi, hi=math.pi),
    _p('gravity', 9.81, 'Gravitational acceleration', 'm/s^2', lo=0.0),
    _p('coulomb_pos', 3.6, 'True Coulomb friction, positive motion (seals; asymmetric)', 'N', lo=0.0),
    _p('coulomb_neg', 3.0, 'True Coulomb friction, negative motion', 'N', lo=0.0),
    _p('stribeck_force', 1.2, 'True Stribeck friction magnitude F_s of Eq. 1', 'N', lo=0.0),
    _p('stribeck_velocity', 0.005, 'Stribeck characteristic velocity v_s of Eq. 1', 'm/s',
       lo=0.0, lo_open=True),
    _p('viscous_friction', 20.0, 'True viscous friction F_v of Eq. 1', 'N*s/m', lo=0.0),
    _p('initial_position', 0.0, 'Piston position at t = 0 (x = 0 mid-stroke)', 'm', lo=-0.05, hi=0.05, read_only=True),
    _p('initial_pressure_b', 350.0 * KPA, 'Chamber b pressure at t = 0; chamber a starts at the value '
       'that balances gravity', 'Pa', lo=0.0, lo_open=True, read_only=True),
    _p('clamp_rod', False, 'Hold the rod fixed at clamp_position (force-tracking experiment)', '', read_only=True),
    _p('clamp_position', 0.0, 'Clamped rod position', 'm', lo=-0.05, hi=0.05, read_only=True),
    _p('sensor_noise', True, 'Master switch of every sensor noise source', '', read_only=True),
    _p('noise_seed', 1, 'Seed of the sensor noise generator (a seed makes a run reproducible)', '', lo=0, read_only=True),
    _p('position_noise_std', 3.0e-6, 'White noise of the potentiometer reading (1 sigma)', 'm', lo=0.0, read_only=True),
    _p('mains_noise_60hz', 1.5e-5, 'Amplitude of the 60 Hz mains pick-up on the position signal '
       '(section 5.2 spectrum)', 'm', lo=0.0, read_only=True),
    _p('mains_noise_180hz', 6.0e-6, 'Amplitude of the 180 Hz mains harmonic on the position signal', 'm',
       lo=0.0, read_only=True),
    _p('position_quantization', 3.05e-6, 'Position ADC step: Midori LP-100F 100 mm on 10 V, '
       'PCI-6031E 16 bit on +-10 V', 'm', lo=0.0, read_only=True),
    _p('pressure_noise_std', 300.0, 'White noise of the pressure transducers (SDE-16-10V)', 'Pa', lo=0.0, read_only=True),
    _p('pressure_quantization', 30.5, 'Pressure ADC step: 10 bar on 10 V, 16 bit on +-10 V', 'Pa', lo=0.0, read_only=True),
    _p('velocity_filter_hz', 33.0, 'Analog differentiating filter roll-off (section 5)', 'Hz', lo=0.1, read_only=True),
    _p('acceleration_filter_hz', 30.0, 'Digital differentiating filter roll-off (section 5)', 'Hz', lo=0.1, read_only=True),
    # -- a plant that differs from the controllers' model as a real bench does (README, "Plant
    # realism"; config/bench.yaml). Every entry's default leaves the plant as above, bit for bit.
    _p('valve_null_offset', 0.0, 'Valve: the spool is centred at 5 V + this (null offset of the valve '
       'electronics; the MPYE-5 data sheet allows about +-0.1 V)', 'V', lo=-1.0, hi=1.0, read_only=True),
    _p('valve_area_exponent', 1.0, 'Valve: orifice area grows as (opening beyond the dead band)^n of '
       'full travel (1: linear; > 1: progressive, as round ports open)', '', lo=0.5, hi=3.0,
       read_only=True),
    _p('valve_leakage_area', 0.0, 'Valve: area of each of the four metering paths when closed (spool '
       'clearance leakage at null; it adds to the opening area)', 'm^2', lo=0.0, hi=1.0e-4,
       read_only=True),
    _p('valve_flow_asymmetry', 0.0, 'Valve: the paths a positive spool opens (supply -> a, b -> '
       'exhaust) get (1 + this) of the area, those a negative spool opens (1 - this)', '',
       lo=-0.5, hi=0.5, read_only=True),
    _p('supply_drop', 0.0, 'Supply line: drop of the supply pressure at the valve while it draws the '
       'choked flow of its full opening to atmosphere; quadratic in the flow drawn (turbulent line)',
       'Pa', lo=0.0, hi=1.0e6, read_only=True),
    _p('transport_delay_samples', 0.0, 'Loop: the valve gets each command this many sample periods '
       'late (DAQ output latency, a loop of processes); fractional, resolved to a physics substep',
       '', lo=0.0, hi=100.0, read_only=True),
    _p('sensor_delay_samples', 0, 'Sensors: every measured channel reaches the state this many sample '
       'periods late (ADC pipeline, anti-aliasing filters), still stamped with the current time', '',
       lo=0, hi=100, read_only=True),
    _p('position_sensor_offset', 0.0, 'Sensors: offset of the potentiometer reading (calibration '
       'error of its zero)', 'm', lo=-0.01, hi=0.01, read_only=True),
    _p('position_sensor_gain_error', 0.0, 'Sensors: relative scale error of the potentiometer '
       '(0.01: it reads 1 % long)', '', lo=-0.2, hi=0.2, read_only=True),
    _p('pressure_a_sensor_offset', 0.0, 'Sensors: offset of the chamber a transducer (SDE-16: zero '
       'error up to about 1 % of its 10 bar span)', 'Pa', lo=-1.0e5, hi=1.0e5, read_only=True),
    _p('pressure_a_sensor_gain_error', 0.0, 'Sensors: relative scale error of the chamber a '
       'transducer', '', lo=-0.2, hi=0.2, read_only=True),
    _p('pressure_b_sensor_offset', 0.0, 'Sensors: offset of the chamber b transducer', 'Pa',
       lo=-1.0e5, hi=1.0e5, read_only=True),
    _p('pressure_b_sensor_gain_error', 0.0, 'Sensors: relative scale error of the chamber b '
       'transducer', '', lo=-0.2, hi=0.2, read_only=True),
    _p('velocity_noise_std', 0.0, 'Sensors: white noise the analog differentiator and its ADC channel '
       'add to the sampled velocity (1 sigma; with sensor_noise)', 'm/s', lo=0.0, hi=1.0,
       read_only=True),
    _p('friction_model', 'karnopp', "Friction: 'karnopp' (Eq. 1 sliding, stiction below the "
       "break-away force) or 'lugre' (bristle state: pre-sliding spring, rate-dependent break-away, "
       'steady-state friction = Eq. 1)', '', choices=('karnopp', 'lugre'), read_only=True),
    _p('lugre_stiffness', 1.5e5, 'Friction, lugre: bristle stiffness sigma_0 (pre-sliding '
       'displacement = force / sigma_0: ~30 um at the break-away force)', 'N/m', lo=0.0,
       lo_open=True, hi=1.0e8, read_only=True),
    _p('lugre_damping', 400.0, 'Friction, lugre: bristle damping sigma_1 at rest (faded with '
       'exp(-(v/v_s)^2) while sliding); ~sqrt(sigma_0 M), a damped pre-sliding mode', 'N*s/m',
       lo=0.0, hi=1.0e5, read_only=True),
]

FORCE_PARAMS = [
    _mode('lockstep computes step k when the inputs stamped k are all here; realtime computes on '
          'each state with the latest inputs'),
    _p('kappa', 4.3 * MM2, 'Sliding-mode robustness gain kappa (Table 2, read as 4.3 mm^2)', 'm^2', lo=0.0),
    _p('phi', 26.0, 'Boundary-layer thickness phi (Table 2: 26000 mN)', 'N', lo=0.0, lo_open=True),
    *_gas_and_geometry(),
    _p('polytropic_exponent', 1.0, 'Polytropic exponent gamma kept in u_eq (the paper derives '
       'Eq. 15-16 with gamma = 1)', '', lo=1.0, hi=1.67),
    _p('watchdog_s', 0.1, 'State older than this (wall time), or a force command older than this (sample '
       'time) than the state, commands the valve null (5 V)', 's', lo=0.0, lo_open=True, hi=60.0),
    _time_gap(),
    _p('valve_null_offset', 0.0, 'The model\'s valve null offset: the spool is centred at 5 V plus '
       'this, and a zero area is commanded there (pneumrac identify measures it); 0: the nominal '
       'null', 'V', lo=-1.0, hi=1.0),
    _p('valve_area_ratio_neg', 1.0, 'The model\'s full-travel orifice area of the negative direction '
       '(a -> atmosphere, supply -> b) as a fraction of valve_max_area (pneumrac identify measures '
       'both); 1: both directions alike', '', lo=0.5, hi=2.0),
]

MRAC_PARAMS = [
    _mode('lockstep computes step k when the inputs stamped k are all here; realtime computes on '
          'each state with the latest inputs'),
    _p('variant', 'extended', "'paper': Eq. 20 and 36 exactly as published; 'extended': plus "
       'projection, e1 dead zone, freeze and the at-rest remedy (README)', '',
       choices=('paper', 'extended')),
    _p('coulomb_model', 'asymmetric', "'asymmetric' (F_cpos, F_cneg) or 'symmetric' (one Coulomb "
       'parameter, the ablation of section 4)', '', choices=('asymmetric', 'symmetric')),
    _p('omega_n', 40.0, 'Reference model natural frequency (Table 3)', 'rad/s', lo=0.0, lo_open=True),
    _p('zeta', 1.0, 'Reference model damping ratio (Table 3)', '', lo=0.0, lo_open=True),
    _p('kv', 200.0, 'Tracking damping gain k_v (Table 3)', 'rad/s', lo=0.0, lo_open=True),
    _p('kp', 4000.0, 'Tracking stiffness gain k_p (Table 3)', 'rad/s^2', lo=0.0, lo_open=True),
    _p('eta', 30.0, 'Error-filter zero: e1 = de/dt + eta*e; SPR needs 0 < eta < kv (Table 3)', 'rad/s',
       lo=0.0, lo_open=True),
    _p('gamma1', 1.0e4, 'Adaptation gain of F_v (Table 3: 0.01 in mm, mN units)', 'kg^2/m^2', lo=0.0),
    _p('gamma2', 50.0, 'Adaptation gain of F_cpos (Table 3)', 'kg^2/s^2', lo=0.0),
    _p('gamma3', 50.0, 'Adaptation gain of F_cneg (Table 3)', 'kg^2/s^2', lo=0.0),
    _p('mass', 1.05, 'Modelled moving mass M of Eq. 20', 'kg', lo=0.0, lo_open=True),
    _p('theta', 0.0, 'Modelled inclination from vertical of Eq. 20', 'rad', lo=-math.pi, hi=math.pi),
    _p('gravity', 9.81, 'Gravitational acceleration of Eq. 20', 'm/s^2', lo=0.0),
    _p('fv_hat0', 0.0, 'Initial (and reset) viscous estimate', 'N*s/m'),
    _p('fcpos_hat0', 0.0, 'Initial (and reset) positive Coulomb estimate', 'N'),
    _p('fcneg_hat0', 0.0, 'Initial (and reset) negative Coulomb estimate', 'N'),
    _p('freeze_adaptation', False, 'Extended: hold the estimates (adaptation off)', ''),
    _p('projection', True, 'Extended: project the estimates onto [*_min, *_max]', ''),
    _p('fv_min', 0.0, 'Extended: lower bound of the viscous estimate', 'N*s/m'),
    _p('fv_max', 200.0, 'Extended: upper bound of the viscous estimate', 'N*s/m'),
    _p('fc_min', -40.0, 'Extended: lower bound of the Coulomb estimates (negative values carry '
       'an unmodelled gravity offset, section 5.3)', 'N'),
    _p('fc_max', 40.0, 'Extended: upper bound of the Coulomb estimates', 'N'),
    _p('fc_mean_min', 2.0, 'Extended: lower bound of the mean (F_cpos^ + F_cneg^)/2 of the Coulomb '
       'estimates, the friction that opposes motion both ways (2 N: below the seal friction of any '
       'plant of the tolerance table, whose lowest level is 2 N, and of paper.yaml\'s 3.6 / 3.0 N; '
       'the estimates start from 0 and, until they have learnt, a floor keeps the friction '
       'feed-forward from vanishing in the first holds); projected in the metric of Eq. 30 '
       '(F_cpos^ moves by 2 d gamma2/(gamma2 + gamma3), F_cneg^ by 2 d gamma3/(gamma2 + gamma3)), '
       'so with gamma2 = gamma3 both shift equally and the offset F_cpos^ - F_cneg^ stays. A negative '
       'mean is a relay pushing along the velocity that sustains a limit cycle '
       '(benchmarks/command_gaps.py); asymmetric model only; fc_min (-40) turns it off', 'N'),
    _p('e1_dead_zone', 4.0e-3, 'Extended: no adaptation while |e1| is below this: above the sensor '
       "model's velocity noise at rest (paper.yaml: the 15/6 um mains pick-up through the 33 Hz "
       'differentiator peaks at 3.9 mm/s; SensorModel.velocity_noise_peak)', 'm/s',
       lo=0.0),
    _p('adapt_error_max', 0.002, 'Extended: no adaptation while |e| exceeds this: a large model-following '
       'error during a fast transient comes from the flow-limited valve, not from friction', 'm',
       lo=0.0, lo_open=True),
    _p('rest_velocity', 0.01, 'Extended: |measured velocity| below this counts as at rest', 'm/s', lo=0.0),
    _p('rest_error', 2.0e-4, 'Extended: at rest, the friction direction is taken from e beyond this '
       'error (smooth sign, width rest_error)', 'm', lo=0.0, lo_open=True),
    _p('rest_friction_offset', True, 'Extended: at rest the friction term runs between the two '
       'Coulomb estimates, F_cpos^ (1 + s)/2 - F_cneg^ (1 - s)/2 with s = sat(e/rest_error): at e = 0 '
       'it is (F_cpos^ - F_cneg^)/2, the constant force an unmodelled load adds to one estimate and '
       'takes from the other, which the at-rest integral otherwise carries and loses at every '
       'break-away (false: F_cpos^ max(s, 0) + F_cneg^ min(s, 0), zero at e = 0)', ''),
    _p('adapt_at_rest', True, 'Extended: in a hold (the reference standing still) the Coulomb '
       'estimates keep adapting while the piston is at rest, through the at-rest regressor and from '
       'eta e (the part of e1 that is not velocity noise), so they learn the force that holds the '
       'piston, e.g. an unmodelled load, and keep it past break-away (false: the estimates learn '
       'during motion only, as in the paper)', ''),
    _p('rest_integral_gain', 100000.0, 'Extended: integral action on e while the model and the piston are '
       'at rest (reset at every new move)', 'N/(m*s)', lo=0.0),
    _p('rest_integral_reset', False, 'Extended: restart the at-rest integral from zero when e changes '
       'sign (prevents stick-slip hunting)', ''),
    _p('rest_integral_limit', 20.0, 'Extended: clamp of the at-rest integral (anti-windup)', 'N', lo=0.0),
    _p('rest_error_filter', 0.0, "Extended: time constant of a first-order low-pass on e for the "
       "at-rest friction direction s = sat(e / rest_error) (0: none). The at-rest term is a "
       "steep position feedback (F_c^ / rest_error, some 30 N/mm against M kp's 4 N/mm); with "
       '2-5 ms of loop lag it rings at ~40 Hz on a plant whose friction yields in pre-sliding '
       '(LuGre) instead of sticking; a few ms of filter takes its gain out at those '
       'frequencies and leaves its static push', 's', lo=0.0, hi=1.0),
    _p('rest_dither_amplitude', 0.0, 'Extended: in a hold (r standing still, the model at rest), a '
       'sinusoidal dither of this amplitude added to the desired force (0: none): it keeps the '
       "seals from sticking, so the piston creeps onto the target instead of breaking away from "
       'stiction in a slip that overshoots it (stick-slip hunting). Not in fd_dot: the force '
       "loop's own response at rest_dither_frequency sets how much reaches the piston", 'N',
       lo=0.0, hi=100.0),
    _p('rest_dither_frequency', 100.0, 'Extended: frequency of the hold dither (rest_dither_amplitude); '
       'keep it below half the sample rate', 'Hz', lo=0.0, lo_open=True, hi=500.0),
    _p('watchdog_s', 0.1, 'State older than this (wall time) freezes adaptation; a state gap longer than '
       'this (sample time), or no valve command for this long (realtime: the loop is open), makes the '
       'controller take the axis over again when it comes back', 's', lo=0.0, lo_open=True, hi=60.0),
    _time_gap(),
    *_travel(),
    _p('takeover_velocity', 0.05, 'Take-over (start, restart, state back after a stale period): the '
       'reference model starts at the measured position at rest and the gap to the reference closes '
       'with a move limited to this speed', 'm/s', lo=0.0, lo_open=True, hi=1.0),
    _p('takeover_acceleration', 0.5, 'Take-over: acceleration limit of that move', 'm/s^2',
       lo=0.0, lo_open=True, hi=50.0),
    _p('takeover_tolerance', 0.001, 'Take-over: a gap to the reference below this needs no move (the '
       'reference model closes it smoothly)', 'm', lo=0.0, hi=0.1),
    # -- robustness on plants that differ from the model (README, "What the controller does")
    _p('adapt_gate', 'step', "Extended: when adapt_error_max holds the adaptation. 'always': "
       "whenever |e| exceeds it; 'step': while |e| exceeds it from a jump of r (more than "
       'adapt_step_jump in one sample) or a take-over until the model has come to rest within it '
       "of r (the flow-limited transient of a step), and while the model is at rest (a "
       "disturbance, a command gap); not while the model moves on a smooth reference: that "
       'error is friction or load the estimates have yet to learn', '', choices=('always', 'step')),
    _p('adapt_step_jump', 0.001, "Extended, adapt_gate 'step': a change of r larger than this in one "
       'sample is a step', 'm', lo=0.0, lo_open=True, hi=1.0),
    _p('rest_integral_release', True, 'Extended: when the piston breaks away while the model is at '
       'rest (|x\'| reaches rest_velocity), the at-rest integral is released (set to zero): it '
       'held the static friction, which sliding friction no longer needs, and kept it pushing '
       'would carry the piston past the target into stick-slip hunting', ''),
    _p('rest_exit_time', 0.005, "Extended, in a hold (r standing still, the model at rest): the "
       "piston counts as moving (the at-rest rules end: friction direction from e, the "
       "integral, its release) once |x'| has stayed at or above rest_velocity this long; a "
       'crossing by velocity noise lasts a sample or two, a break-away slip tens of ms (0: '
       'from the first such sample, as always outside a hold)', 's', lo=0.0, hi=1.0),
    _p('fd_dot_acceleration', True, "Extended: the rate of the desired force (fd_dot, the force "
       "law's feed-forward) carries the measured acceleration (M kv x'' and F_v^ x''), as the "
       "derivative of Eq. 20 does; false: the reference model's terms only, so the force law "
       'does not differentiate a lagged, noisy acceleration (a 40 Hz limit cycle of the force '
       'loop with 2-3 ms of loop delay)', ''),
    _p('friction_regressor', 'measured', "Extended: the velocity of the friction terms of Eq. 20 "
       "and Eq. 36. 'measured': the measured x', as the paper; 'model' (desired compensation): "
       "while the reference moves (and |xm'| >= rest_velocity) the viscous term and the Coulomb "
       "direction take the model's xm', free of the sensor noise and of the loop's lag (the "
       'Coulomb term turns with the model at a reversal, not a few ms after the piston); in a '
       "hold, a step's transient included, the measured x' and the at-rest rules as with "
       "'measured'", '', choices=('measured', 'model')),
]

REFERENCE_PARAMS = [
    _mode('lockstep: each state is answered as it comes, reliably; realtime: the newest state only'),
    _p('waveform', 'step', 'step (one step at start_time), square, sine, ramp, chirp, constant, file, '
       'or goal (position goals and trajectories from an application, on pneumrac/goal and '
       'pneumrac/joint_trajectory)', '',
       choices=('step', 'square', 'sine', 'ramp', 'chirp', 'constant', 'file', 'goal')),
    _p('target', 'position', "'position' publishes r on /pneumrac/reference; 'force' publishes a force "
       'trajectory fd on /pneumrac/force_cmd (rod clamped, no MRAC)', '',
       choices=('position', 'force'), read_only=True),
    _p('amplitude', 0.03, 'Half the peak-to-peak swing (0.03 m: -30 <-> +30 mm; in N for force)',
       'm or N', lo=0.0),
    _p('offset', 0.0, 'Centre of the swing', 'm or N'),
    _p('frequency', 0.25, 'Sine/square frequency (square: 0.25 Hz = 2 s per level)', 'Hz', lo=0.0),
    _p('start_time', 0.5, 'The waveform starts here; before it the reference holds its initial level',
       's', lo=0.0),
    _p('ramp_rate', 0.02, 'Ramp slope (the ramp stops at offset + amplitude)', 'm/s or N/s'),
    _p('chirp_f0', 0.1, 'Chirp start frequency', 'Hz', lo=0.0),
    _p('chirp_f1', 2.0, 'Chirp end frequency', 'Hz', lo=0.0),
    _p('chirp_duration', 20.0, 'Chirp sweep time', 's', lo=0.0, lo_open=True),
    _p('file', '', 'CSV file of t,value rows (waveform file); linear interpolation, held at the ends', ''),
    _p('duration', 10.0, 'Length of the experiment in sample time since the first state; 0 = endless. '
       'One run length for the whole loop (set under /**, at start-up; plant_sim stops there)', 's',
       lo=0.0, read_only=True),
    _time_gap(),
    *_travel(),
    _p('max_velocity', 0.2, 'waveform goal: the speed limit of the reference on its way to a goal or '
       'along a trajectory (the valve moves the SLT-16 at up to ~1 m/s; a fifth of that keeps the '
       'model-following error small)', 'm/s', lo=0.0, lo_open=True, hi=5.0),
    _p('max_acceleration', 2.0, 'waveform goal: the acceleration limit of that reference', 'm/s^2',
       lo=0.0, lo_open=True, hi=100.0),
    _p('position_tolerance', 5.0e-5, 'pneumrac/in_position turns true once the reference stands and '
       '|r - x| stays below this for settle_time (Festo\'s "motion complete")', 'm', lo=0.0,
       lo_open=True, hi=0.01),
    _p('settle_time', 0.1, 'How long |r - x| must stay within position_tolerance', 's', lo=0.0, hi=10.0),
    _p('position_window_s', 0.02, 'in_position judges the mean of r - x over this window (one period '
       'of 50 Hz mains; 60 Hz is left at 16 %), so that the sensor\'s mains pick-up does not restart '
       'settle_time while the axis stands within the tolerance; 0: each sample alone', 's',
       lo=0.0, hi=1.0),
    _p('joint_name', 'axis', 'The joint this axis is in the robot model: the one joint of a '
       'pneumrac/joint_trajectory, and the name in joint_states (set under /**)', '', read_only=True),
    _p('approach_velocity', 0.05, 'Take-over: the move from the measured position to the scenario\'s '
       'first level is limited to this speed (design.md 7.2)', 'm/s', lo=0.0, lo_open=True, hi=1.0),
    _p('approach_acceleration', 0.5, 'Take-over: acceleration limit of that move', 'm/s^2',
       lo=0.0, lo_open=True, hi=50.0),
    _p('approach_tolerance', 0.001, 'Take-over: no approach move when the axis is within this of the '
       'first level (the MRAC\'s reference model, started at the measured position, absorbs it)', 'm',
       lo=0.0, hi=0.1),
]

HARDWARE_BRIDGE_PARAMS = [
    # -- the UDP link (docs/protocol.md); structural
    _p('bind_address', '127.0.0.1', 'Local IPv4 address the bridge receives device frames on '
       '(loopback by default; on a rig, the address of the interface facing the I/O device)', '',
       read_only=True),
    _p('bind_port', 5005, 'Local UDP port the bridge receives device frames on', '', lo=1, hi=65535,
       read_only=True),
    _p('device_address', '127.0.0.1', 'IPv4 address (or host name) of the I/O device: frames from any '
       'other source are dropped and counted, commands go there', '', read_only=True),
    _p('device_port', 5006, 'UDP port of the I/O device: the source port of its frames and the '
       'destination of the commands', '', lo=1, hi=65535, read_only=True),
    _p('rate_hz', 1000.0, 'Sample rate of the device (sensor frames per second, design.md 3); the '
       'period of the velocity and acceleration filters', 'Hz', lo=10.0, hi=20000.0, read_only=True),
    _p('heartbeat_period_s', 0.1, 'Period of the bridge heartbeat frames (protocol: 10 Hz)', 's',
       lo=0.001, hi=10.0, read_only=True),
    # -- watchdogs (wall time)
    _p('sensor_timeout_s', 0.05, 'No sensor frame for this long: stop publishing the state, fault '
       'sensor_timeout, safe state (50 periods at 1 kHz; a pneumatic axis at 0.5 m/s moves 25 mm '
       'in that time)', 's', lo=0.001, hi=10.0),
    _p('command_timeout_s', 0.1, 'No valve command from the controllers for this long: fault '
       'command_timeout, safe state (as the controllers\' own watchdog_s)', 's', lo=0.001, hi=10.0),
    _p('command_hold_s', 0.0025, 'Running, a sensor frame arrives and no valve command has answered '
       'any sample of the last this long (sample time) while the axis stands still (speed below '
       'command_hold_velocity): the valve is put at valve_null_voltage with a plain command (not '
       'the safe state) until the next command. At rest a command is the force loop\'s chatter '
       'about the null, and a device that keeps one through a late cycle pumps air and slips a '
       'held piston; in motion the last command is the best guess and is kept. 0: the device '
       'always keeps the last command', 's', lo=0.0, hi=10.0),
    _p('command_hold_velocity', 0.02, 'The speed (filtered, m/s) below which command_hold_s applies '
       '(the axis stands still: above the velocity noise at rest, 2 mm/s rms)', 'm/s', lo=0.0, hi=10.0),
    # -- calibration (design.md 5; structural, a change would jump the state)
    _p('position_gain', 0.01, 'Potentiometer scale: Midori LP-100F, 100 mm electrical stroke across '
       'its 0-10 V supply (x = (V - position_zero_voltage) * position_gain; negative for a '
       'reversed mounting)', 'm/V', lo=-1.0, hi=1.0, read_only=True),
    _p('position_zero_voltage', 5.0, 'Potentiometer voltage at x = 0, mid-stroke (half the 10 V '
       'supply)', 'V', lo=-15.0, hi=15.0, read_only=True),
    _p('pressure_a_gain', 1.0e5, 'Chamber a transducer scale: Festo SDE-16-10V/20mA, 0-10 bar gauge '
       'on 0-10 V (p = pressure_a_offset + pressure_a_gain * V)', 'Pa/V', lo=0.0, lo_open=True,
       read_only=True),
    _p('pressure_a_offset', 101000.0, 'Chamber a absolute pressure at 0 V: the atmospheric pressure '
       'the gauge reading adds to (P_atm, Table 1)', 'Pa', lo=0.0, read_only=True),
    _p('pressure_b_gain', 1.0e5, 'Chamber b transducer scale (SDE-16-10V/20mA, as chamber a)', 'Pa/V',
       lo=0.0, lo_open=True, read_only=True),
    _p('pressure_b_offset', 101000.0, 'Chamber b absolute pressure at 0 V (P_atm, Table 1)', 'Pa',
       lo=0.0, read_only=True),
    _p('sensor_voltage_min', -0.2, 'Lowest plausible channel voltage; below it the channel counts as '
       'broken (wire break, sensor unpowered): fault sensor_range, safe state', 'V', lo=-15.0, hi=15.0),
    _p('sensor_voltage_max', 10.5, 'Highest plausible channel voltage (LP-100F and SDE-16 give '
       '0-10 V); above it: fault sensor_range, safe state', 'V', lo=-15.0, hi=15.0),
    # -- valve (Festo MPYE-5-M5-010-B: 0-10 V input, 5 V = spool centred)
    _p('valve_min_voltage', 0.0, 'Commanded valve voltages are clipped to at least this (MPYE-5 '
       'input range 0-10 V)', 'V', lo=-10.0, hi=10.0),
    _p('valve_max_voltage', 10.0, 'Commanded valve voltages are clipped to at most this', 'V',
       lo=-10.0, hi=10.0),
    _p('valve_null_voltage', 5.0, 'Valve input of the safe state: spool centred, both chambers shut '
       '(MPYE-5: 5 V); sent with the SAFE flag, the device applies its own null', 'V',
       lo=-10.0, hi=10.0, read_only=True),
    # -- soft limits (safety)
    _p('soft_position_min', -0.045, 'Measured position below this: fault position_limit, safe state '
       '(5 mm inside the end stop at -stroke/2 of the SLT-16-100)', 'm', lo=-1.0, hi=1.0),
    _p('soft_position_max', 0.045, 'Measured position above this: fault position_limit, safe state '
       '(5 mm inside the end stop at +stroke/2)', 'm', lo=-1.0, hi=1.0),
    _p('pressure_max', 750000.0, 'Either chamber above this absolute pressure: fault pressure_limit, '
       'safe state (supply is 652.2 kPa abs, Table 1; the SDE-16 range ends at 1.1 MPa abs)', 'Pa',
       lo=0.0, lo_open=True),
    # -- the sensor model's filters (section 5), applied at the frame rate
    _p('velocity_filter_hz', 33.0, 'Velocity differentiating filter roll-off (section 5; plant_sim\'s '
       'velocity_filter_hz)', 'Hz', lo=0.1, read_only=True),
    _p('acceleration_filter_hz', 30.0, 'Acceleration differentiating filter roll-off (section 5; '
       'plant_sim\'s acceleration_filter_hz)', 'Hz', lo=0.1, read_only=True),
    _p('gap_fill_max', 50, 'Lost sensor frames are filled by linear interpolation for the filters up '
       'to this many periods; a longer gap restarts them at rest', '', lo=1, hi=100000, read_only=True),
    *_joint(with_geometry=True),
]

# The recorder and player (bag_recorder, bag_player): structural, set at start-up.
BAG_RECORDER_PARAMS = [
    _mode('realtime subscribes to every topic at once; lockstep subscribes to the plant\'s topics '
          'last (wait_for_loop_s)'),
    _p('path', '', 'Bag folder to create (must not exist); empty: pneumrac_YYYY_MM_DD-HH_MM_SS in '
       'the working directory', '', read_only=True),
    _p('storage', 'mcap', 'Storage format of the bag (mcap: the Jazzy default)', '',
       choices=('mcap', 'sqlite3'), read_only=True),
    _p('version', 9, 'rosbag2 metadata version (9: Jazzy; 8: readable by older distributions)', '',
       lo=8, hi=9, read_only=True),
    _p('topics', '', 'Comma-separated topics to record; empty: every topic of the contract '
       '(relative, so they follow the namespace) and /parameter_events. Types of topics outside '
       'that set are taken from the ROS graph once a publisher appears', '', read_only=True),
    _p('qos_depth', 5000, 'Depth of each reliable subscription queue (5 s of a 1 kHz topic '
       'buffered if the recorder falls behind)', '', lo=1, hi=1000000, read_only=True),
    _p('flush_period_s', 0.5, 'Every this long the buffered messages are handed to the storage file '
       '(MCAP chunk closed, sqlite3 transaction committed): a SIGKILL loses at most this much, '
       'and `pneumrac bag repair` recovers the rest', 's', lo=0.01, hi=1.0, read_only=True),
    _p('max_bag_duration', 0.0, 'Start a new storage file when the current one spans this much '
       'receive time (ros2 bag record --max-bag-duration); 0: no split by duration', 's',
       lo=0.0, read_only=True),
    _p('max_bag_size', 0, 'Start a new storage file when the current one holds about this many bytes '
       '(ros2 bag record --max-bag-size); 0: no split by size', 'bytes', lo=0, read_only=True),
    _p('wait_for_loop_s', 5.0, 'Subscribe to the plant\'s topics (state, truth) only once every other '
       'recorded contract topic has a matched publisher, or after this long: a lockstep plant that '
       'waits for this recorder (state_subscribers) then starts only when the recorder hears the '
       'whole loop, so the bag holds every topic from step 0. 0: subscribe to everything at once',
       's', lo=0.0, hi=600.0, read_only=True),
]

BAG_PLAYER_PARAMS = [
    _p('bag', '', 'Bag folder (or single .mcap/.db3 file) to play; required', '', read_only=True),
    _p('rate', 1.0, 'Playback rate factor (2.0: twice as fast as recorded)', '', lo=0.0,
       lo_open=True, hi=1000.0, read_only=True),
    _p('start_offset', 0.0, 'Skip this much of the bag from its first message (log time)', 's',
       lo=0.0, read_only=True),
    _p('loop', False, 'Play the bag again from start_offset each time it ends', '', read_only=True),
    _p('topics', '', 'Comma-separated bag topics to play; empty: every topic of the bag but '
       '/parameter_events', '', read_only=True),
    _p('remap', '', "Comma-separated 'bag_topic:=published_name' pairs (ROS remapping rules of "
       '--ros-args -r apply on top)', '', read_only=True),
    _p('clock', 'none', "Publish /clock from the bag: 'sample_time' (element 0, t, of the played "
       "pneumrac messages) or 'log_time' (the bag's receive times)", '',
       choices=('none', 'sample_time', 'log_time'), read_only=True),
    _p('clock_period_s', 0.01, 'Smallest step of the published /clock, in bag time (0: with every '
       'message)', 's', lo=0.0, read_only=True),
    _p('wait_for_subscribers', 0, 'Before playing, wait until every played topic has at least this '
       'many matched subscriptions (or wait_timeout_s passes)', '', lo=0, hi=1000, read_only=True),
    _p('wait_timeout_s', 10.0, 'Longest wait for wait_for_subscribers; then play anyway (warned)',
       's', lo=0.0, read_only=True),
    _p('order', 'log_time', "Play order: 'log_time' (as received by the recorder) or 'sample_time' "
       '(pneumrac messages by element 0, t, then as received: messages of one step stay before '
       'those of the next even where receive order across topics differed); lockstep_topics '
       "implies 'sample_time'", '', choices=('log_time', 'sample_time'), read_only=True),
    _p('lockstep_topics', '', 'Comma-separated output topics (Float64MultiArray, element 0 = t) '
       'of the nodes fed: before the first message of a new sample time the player waits until '
       'each has answered the previous one (lockstep replay: nothing is played faster than the '
       'nodes compute, however busy the machine; rate still bounds the pace); empty: off', '',
       read_only=True),
    _p('step_timeout_s', 1.0, 'Lockstep replay: longest wait for the answers of one sample time; '
       'then the player goes on (counted, warned)', 's', lo=0.0, lo_open=True, read_only=True),
    _p('qos_depth', 1000, 'Depth of each publisher (reliable, keep last)', '', lo=1, hi=1000000,
       read_only=True),
]

# The composed loop (``axis`` executable, ``pneumrac bringup``): what the process holds and how
# it runs; structural, read once at start-up.
AXIS_PARAMS = [
    _p('plant', 'sim', "The plant side of the loop: 'sim' (plant_sim) or 'hardware' (hardware_bridge, "
       'the real axis through its I/O device; give config/hardware.yaml last)', '',
       choices=('sim', 'hardware'), read_only=True),
    _p('record', False, 'Also record the run with a bag_recorder node in this process', '',
       read_only=True),
    _p('bag', '', 'Bag folder of that recorder (must not exist); empty: pneumrac_YYYY_MM_DD-HH_MM_SS',
       '', read_only=True),
    _p('observers', 0, 'Subscribers of the state outside this process (a separately started '
       'recorder) that the simulated plant waits for before its first step, besides the loop\'s own '
       'nodes in the process (plant_sim\'s state_subscribers does not apply here)', '', lo=0, hi=100,
       read_only=True),
    _p('priority', 0, 'SCHED_FIFO priority of every thread of the process (1-99; 0: normal '
       'scheduling); where not permitted, one warning and normal scheduling', '', lo=0, hi=99,
       read_only=True),
    _p('lock_memory', False, 'Lock the process in memory (mlockall) so the loop never waits for a '
       'page; where not permitted, one warning', '', read_only=True),
    _p('gc_control', True, 'Keep the garbage collector out of the loop: start-up objects frozen, '
       'automatic collection off, young generations collected between callbacks every 0.1 s', '',
       read_only=True),
]

# The commissioning run (``axis_identifier``, ``pneumrac identify --ros``): structural, read once.
AXIS_IDENTIFIER_PARAMS = [
    _mode('lockstep: reliable state input, a command for every state; realtime: the newest state '
          'only (the experiment is the same)'),
    _p('travel_min', -0.04, 'The experiment stays at or above this position; reaching it stops '
       'the experiment at the valve null', 'm', lo=-1.0, hi=1.0, read_only=True),
    _p('travel_max', 0.04, 'The experiment stays at or below this position (at least 0.03 m above '
       'travel_min)', 'm', lo=-1.0, hi=1.0, read_only=True),
    _p('pressure_max', 750000.0, 'Either chamber above this absolute pressure stops the experiment at '
       'the valve null (the hardware bridge\'s own limit is its pressure_max)', 'Pa', lo=0.0,
       lo_open=True, read_only=True),
    _p('max_duration', 60.0, 'The experiment stops if it has not ended after this much axis time (it '
       'takes about 25 s)', 's', lo=0.0, lo_open=True, hi=600.0, read_only=True),
    _p('watchdog_s', 0.5, 'No new state for this long (wall time) once the experiment has begun stops '
       'it at the valve null (a stale state)', 's', lo=0.0, lo_open=True, hi=60.0, read_only=True),
    _p('start_timeout_s', 0.0, 'Wall time to wait for the first state; 0: until it comes', 's',
       lo=0.0, read_only=True),
    _p('out', 'ident.yaml', 'The params file written for force_controller and mrac_controller when the '
       'experiment ends (give it after the scenario)', '', read_only=True),
    _p('report', '', 'A folder for identification.md and its figures; empty: no report', '',
       read_only=True),
]

NODE_PARAMS = {
    'axis': AXIS_PARAMS,
    'plant_sim': PLANT_PARAMS,
    'force_controller': FORCE_PARAMS,
    'mrac_controller': MRAC_PARAMS,
    'reference_generator': REFERENCE_PARAMS,
    'hardware_bridge': HARDWARE_BRIDGE_PARAMS,
    'bag_recorder': BAG_RECORDER_PARAMS,
    'bag_player': BAG_PLAYER_PARAMS,
    'axis_identifier': AXIS_IDENTIFIER_PARAMS,
}

SCHEMA = {node: {p.name: p for p in params} for node, params in NODE_PARAMS.items()}


def defaults(node):
    """Default values of ``node``'s parameters, as a dict."""
    return {p.name: p.default for p in NODE_PARAMS[node]}


def cross_check(node, values, source=''):
    """Conditions between parameters of one node (beyond each one's own range).

    Raises ParameterError naming the parameter and the rule.
    """
    if node == 'mrac_controller':
        if not values['eta'] < values['kv']:
            raise ParameterError('eta', f"must satisfy 0 < eta < kv for the strictly-positive-real "
                                 f"condition of Eq. 27 (eta={values['eta']:g}, kv={values['kv']:g})", source)
        if values['fv_min'] > values['fv_max']:
            raise ParameterError('fv_min', 'must be <= fv_max', source)
        if values['fc_min'] > values['fc_max']:
            raise ParameterError('fc_min', 'must be <= fc_max', source)
        if values['fc_mean_min'] > values['fc_max']:
            raise ParameterError('fc_mean_min', 'must be <= fc_max', source)
    if node in ('plant_sim', 'force_controller'):
        if not values['area_b'] < values['area_a']:
            raise ParameterError('area_b', 'must be smaller than area_a (single-rod cylinder, A_r > 0)',
                                 source)
        if not values['atmospheric_pressure'] < values['supply_pressure']:
            raise ParameterError('supply_pressure', 'must exceed atmospheric_pressure', source)
    if node == 'hardware_bridge':
        if not values['soft_position_min'] < values['soft_position_max']:
            raise ParameterError('soft_position_min', 'must be smaller than soft_position_max', source)
        if not values['valve_min_voltage'] <= values['valve_null_voltage'] <= values['valve_max_voltage']:
            raise ParameterError('valve_null_voltage', 'must lie within valve_min_voltage .. '
                                 'valve_max_voltage (the safe state must be a valid command)', source)
        if not values['valve_min_voltage'] < values['valve_max_voltage']:
            raise ParameterError('valve_min_voltage', 'must be smaller than valve_max_voltage', source)
        if not values['sensor_voltage_min'] < values['sensor_voltage_max']:
            raise ParameterError('sensor_voltage_min', 'must be smaller than sensor_voltage_max', source)
        if values['position_gain'] == 0.0:
            raise ParameterError('position_gain', 'must not be 0 (the position would not depend on the '
                                 'potentiometer)', source)
        period = 1.0 / values['rate_hz']
        for name in ('sensor_timeout_s', 'command_timeout_s'):
            if not values[name] > 2.0 * period:
                raise ParameterError(name, f'must exceed two sample periods (2/rate_hz = {2.0 * period:g} s): '
                                     'one late frame must not trip the watchdog', source)
        hold = values['command_hold_s']
        if hold and not period <= hold < values['command_timeout_s']:
            raise ParameterError('command_hold_s', f'must be 0 (off) or at least one sample period '
                                 f'(1/rate_hz = {period:g} s) and below command_timeout_s '
                                 f"({values['command_timeout_s']:g} s)", source)
        if not values['bind_address'] or not values['device_address']:
            raise ParameterError('device_address', 'bind_address and device_address must not be empty',
                                 source)
        if (values['bind_address'], values['bind_port']) == (values['device_address'],
                                                             values['device_port']):
            raise ParameterError('device_port', 'the device endpoint must differ from the bridge\'s own '
                                 '(bind_address:bind_port)', source)
    if node in ('reference_generator', 'mrac_controller'):
        if not values['travel_min'] < values['travel_max']:
            raise ParameterError('travel_min', 'must be smaller than travel_max', source)
        half = 0.5 * values['stroke']
        if values['travel_min'] < -half or values['travel_max'] > half:
            raise ParameterError('travel_max' if values['travel_max'] > half else 'travel_min',
                                 f'the travel must lie within the stroke (+-{half:g} m)', source)
    if node == 'reference_generator':
        if values['waveform'] == 'file' and not values['file']:
            raise ParameterError('file', "waveform 'file' needs a CSV path in 'file'", source)
        if values['target'] == 'force' and values['waveform'] == 'goal':
            raise ParameterError('waveform', "'goal' moves a position: it needs target 'position'",
                                 source)
        if values['target'] == 'position' and values['waveform'] not in ('file', 'goal'):
            lo, hi = values['offset'] - values['amplitude'], values['offset'] + values['amplitude']
            if values['waveform'] == 'ramp':
                lo, hi = sorted((values['offset'], values['offset'] + math.copysign(
                    values['amplitude'], values['ramp_rate'])))
            if values['waveform'] == 'constant':
                lo = hi = values['offset']
            if lo < values['travel_min'] or hi > values['travel_max']:
                name = 'amplitude' if values['amplitude'] > 0.0 else 'offset'
                raise ParameterError(name, f"the reference would span {lo:g} .. {hi:g} m (offset "
                                     f"{values['offset']:g} +- amplitude {values['amplitude']:g}), beyond "
                                     f"the travel {values['travel_min']:g} .. {values['travel_max']:g} m",
                                     source)


def validate(node, values, source=''):
    """Coerce and check a full set of ``node`` parameters; returns a new dict."""
    schema = SCHEMA[node]
    out = {}
    for name, value in values.items():
        if name not in schema:
            raise ParameterError(name, f'unknown parameter of {node}', source)
        out[name] = schema[name].coerce(value, source)
    cross_check(node, out, source)
    return out


# ----------------------------------------------------------------------------- params files

def _read_yaml(path):
    try:
        with open(path, encoding='utf-8') as f:
            doc = yaml.safe_load(f)
    except FileNotFoundError:
        raise ScenarioError(f'{path}: no such file') from None
    except IsADirectoryError:
        raise ScenarioError(f'{path}: is a folder, expected a ROS 2 params file') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' (line {mark.line + 1})' if mark else ''
        raise ScenarioError(f'{path}: not valid YAML{where}') from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ScenarioError(f'{path}: expected a mapping of node names to ros__parameters')
    return doc


def raw_sections(path):
    """The sections of one ROS 2 params file, in file order: ``[(key, {name: value})]``.

    ``key`` as written (``mrac_controller``, ``/mrac_controller``, ``/**``,
    ``/**/mrac_controller``, ``/axis1/mrac_controller``); each section must hold exactly
    ``ros__parameters``. Raises ScenarioError naming the file otherwise.
    """
    doc = _read_yaml(path)
    out = []
    for key, body in doc.items():
        if not isinstance(body, dict) or set(body) != {'ros__parameters'}:
            raise ScenarioError(f"{path}: '{key}' must hold exactly one key, ros__parameters")
        params = body['ros__parameters'] or {}
        if not isinstance(params, dict):
            raise ScenarioError(f"{path}: '{key}.ros__parameters' must be a mapping")
        out.append((str(key), params))
    return out


def _tokens(name):
    return [t for t in name.strip('/').split('/') if t]


def key_matches(key, fully_qualified_name):
    """Whether a params-file section ``key`` applies to the node ``fully_qualified_name``
    (``/ns/name``), by rcl's rules: a key without a leading slash is absolute, ``*`` stands
    for one name token and ``**`` for any number of them (``/**`` is every node)."""
    pattern, name = _tokens(key), _tokens(fully_qualified_name)

    def match(i, j):
        if i == len(pattern):
            return j == len(name)
        if pattern[i] == '**':
            return any(match(i + 1, k) for k in range(j, len(name) + 1))
        return j < len(name) and pattern[i] in ('*', name[j]) and match(i + 1, j + 1)
    return match(0, 0)


def sections_for(sections, name, namespace='/'):
    """The sections of ``sections`` (from :func:`raw_sections`) that apply to the node
    ``name`` in ``namespace``, as ``[(key, values)]`` with ``/**`` written so."""
    ns = namespace if namespace.endswith('/') else namespace + '/'
    fqn = ns + name
    return [('/**' if _tokens(key) == ['**'] else key, values)
            for key, values in sections if key_matches(key, fqn)]


def read_params_file(path, namespace='/', strict=True):
    """Parse one ROS 2 params file into ``{node: {name: value}}`` (unvalidated).

    The sections that apply to the project's nodes in ``namespace`` (default: none),
    by rcl's matching (:func:`key_matches`): ``node:``, ``/node:``, ``/**/node:`` and, in
    that namespace, ``/ns/node:``. ``/**`` (every node) is returned under ``'**'`` (applied
    to every node that declares the parameter). With ``strict``, a section whose node
    name is not one of the project's is refused (a typo would pass silently otherwise).
    """
    sections = raw_sections(path)
    out = {}
    for key, params in sections:
        tokens = _tokens(key)
        if tokens == ['**']:
            out.setdefault('**', {}).update(params)
            continue
        node = tokens[-1] if tokens else ''
        if strict and node not in NODE_PARAMS and node not in ('*', '**'):
            raise ScenarioError(f"{path}: unknown node '{key}' (known: {', '.join(NODE_PARAMS)})")
        for known in NODE_PARAMS:
            if sections_for([(key, params)], known, namespace):
                out.setdefault(known, {}).update(params)
    return out


def load_params(paths, namespace='/'):
    """Defaults overlaid by each params file in order; validated. ``{node: {name: value}}``."""
    result = {node: defaults(node) for node in NODE_PARAMS}
    for path in paths:
        for node, values in read_params_file(path, namespace).items():
            targets = NODE_PARAMS if node == '**' else (node,)
            for target in targets:
                schema = SCHEMA[target]
                for name, value in values.items():
                    if name not in schema:
                        if node == '**':
                            continue
                        raise ParameterError(f'{node}.{name}', f'unknown parameter of {node}', path)
                    result[target][name] = schema[name].coerce(value, f'{path}: {target}')
    for node, values in result.items():
        cross_check(node, values, ' '.join(str(p) for p in paths))
    return result


def package_share():
    """Folder holding config/ and launch/: the source tree, or share/pneumrac_ros when installed."""
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if os.path.isdir(os.path.join(here, 'config')):
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory('pneumrac_ros')
    except (ImportError, LookupError):
        import sys
        share = os.path.join(sys.prefix, 'share', 'pneumrac_ros')
        if os.path.isdir(share):
            return share
    raise ScenarioError('cannot find the pneumrac_ros config folder (source tree or share/pneumrac_ros)')


def config_path(*parts):
    return os.path.join(package_share(), 'config', *parts)


def scenario_path(name_or_path):
    """A scenario name from config/scenarios/, or a path to a params file."""
    if os.sep in name_or_path or name_or_path.endswith(('.yaml', '.yml')):
        if not os.path.isfile(name_or_path):
            raise ScenarioError(f'{name_or_path}: no such scenario file')
        return name_or_path
    path = config_path('scenarios', name_or_path + '.yaml')
    if not os.path.isfile(path):
        names = sorted(f[:-5] for f in os.listdir(config_path('scenarios')) if f.endswith('.yaml'))
        raise ScenarioError(f"unknown scenario '{name_or_path}' (known: {', '.join(names)})")
    return path


def scenario_params(scenario=None, params_file=None):
    """The validated parameters of a run: paper.yaml (or ``params_file``) overlaid by the scenario."""
    files = [params_file or config_path('paper.yaml')]
    if scenario:
        files.append(scenario_path(scenario))
    return load_params(files), files
