"""The C kernel: a control period of :class:`.plant.Plant` and a step of
:class:`.smc.ForceController` out of the interpreter.

``_ckernel`` is a small C extension (``pneumrac_ros/core/_ckernel.c``) that setup.py
builds where a C compiler and the Python headers exist (pip, ``colcon build``);
elsewhere the build skips it and the plant runs its Python methods, which give the
same numbers, only slower. ``PNEUMRAC_PURE_PYTHON=1`` in the environment turns the
kernel off for a whole process; ``Plant(params, accelerated=False)`` (and the same
keyword of ``ForceController``) for one object.

Each kernel function takes the object's constants (a bytes object of doubles, built
here in the order the extension names in ``CONSTANTS`` and ``FORCE_CONSTANTS``) and its
state as arguments, and returns the new state; the state lives in the Python objects
between steps, so the two paths can be swapped at any step.
"""

import os
import struct

try:
    from . import _ckernel
except ImportError:          # not built: no compiler where the package was installed
    _ckernel = None

#: The constants of the kernel, in the order of its Constants struct.
CONSTANTS = (
    'h', 'substeps',
    'p11', 'p12', 'p21', 'p22', 'g1', 'g2',
    'amax', 'db',
    'cf', 'cr', 'c1', 'c2', 'sqrt_t', 'e1', 'e2', 'r_lin', 'lin',
    'ps', 'patm', 'rt', 'gamma',
    'aa', 'ab', 'ar', 'half', 'va0', 'vb0',
    'g_cos', 'moving_mass', 'payload_mass', 'payload_time',
    'fc_pos', 'fc_neg', 'fs', 'inv_vs2', 'fv',
    'clamped',
    'mains60', 'mains180', 'w60', 'w180', 'ph60', 'ph180',
    'vel_w', 'vel_dt', 'vel_alpha',
    'paths', 'exponent', 'leak', 'gain_pos', 'gain_neg', 'drop_per_flow2',
    'lugre', 'sigma0', 'sigma1',
    'pos_cal', 'pos_gain', 'pos_off',
)
_PACK = struct.Struct(f'{len(CONSTANTS)}d').pack
#: The force controller's constants, in the order of its ForceConstants struct.
FORCE_CONSTANTS = (
    'cf', 'cr', 'c1', 'c2', 'sqrt_t', 'e1', 'e2', 'r_lin', 'lin',
    'ps', 'patm', 'rt', 'gamma',
    'aa', 'ab', 'dead_a', 'dead_b', 'stroke',
    'aa2', 'ab2',
    'kappa', 'phi', 'amax', 'db',
    'null_offset', 'amax_neg',
)
_PACK_FORCE = struct.Struct(f'{len(FORCE_CONSTANTS)}d').pack


def _build_problem() -> str:
    if _ckernel is None:
        return 'the _ckernel extension is not built (no C compiler at install time)'
    if (tuple(getattr(_ckernel, 'CONSTANTS', ())) != CONSTANTS
            or tuple(getattr(_ckernel, 'FORCE_CONSTANTS', ())) != FORCE_CONSTANTS):
        return 'the built _ckernel extension is stale (rebuild it: scripts/setup-venv)'
    return ''


def why_not() -> str:
    """Why objects of this process do not run the C kernel by default ('' when they do)."""
    if os.environ.get('PNEUMRAC_PURE_PYTHON', '') not in ('', '0'):
        return 'PNEUMRAC_PURE_PYTHON is set'
    return _build_problem()


def available() -> bool:
    """Whether plants and force controllers of this process run the C kernel by default."""
    return not why_not()


class CKernel:
    """A control period of a :class:`~.plant.Plant` and a step of a
    :class:`~.smc.ForceController` in C."""

    @staticmethod
    def constants(plant) -> bytes:
        """The kernel's constants from the plant's derived objects, as bytes of doubles."""
        model, cyl, fr, sp, sn = plant.model, plant.cylinder, plant.friction, plant.spool, plant.sensors
        flow, cfg = model.flow, plant.config
        return _PACK(
            plant.h, float(plant.substeps),
            sp.p11, sp.p12, sp.p21, sp.p22, sp.g1, sp.g2,
            model.valve_max_area, model.valve_dead_band,
            flow.cf, flow.cr, flow.c1, flow.c2, flow.sqrt_t, flow.e1, flow.e2, flow.r_lin, flow.lin,
            model.supply_pressure, model.atmospheric_pressure, model.rt, model.gamma,
            cyl.area_a, cyl.area_b, cyl.annulus_area, plant.half, cyl.va0, cyl.vb0,
            plant.g_cos, cfg.moving_mass, cfg.payload_mass, cfg.payload_time,
            fr.fc_pos, fr.fc_neg, fr.fs, fr.inv_vs2, fr.fv,
            1.0 if plant.clamped else 0.0,
            sn.mains60, sn.mains180, sn.w60, sn.w180, sn.ph60, sn.ph180,
            sn.vel.w, sn.vel.dt, sn.vel.alpha,
            1.0 if plant.paths else 0.0, cfg.valve_area_exponent, cfg.valve_leakage_area,
            plant.gain_pos, plant.gain_neg, plant.drop_per_flow2,
            1.0 if plant.lugre else 0.0, cfg.lugre_stiffness, cfg.lugre_damping,
            1.0 if sn.pos_cal else 0.0, sn.pos_gain, sn.pos_off)

    @staticmethod
    def advance(plant, y_cmd: float, early: float = 0.0, split: int = 0) -> None:
        """The substeps of one control period, as ``Plant._advance_python`` does them."""
        sp, sn = plant.spool, plant.sensors
        vel = sn.vel
        (plant.x, plant.v, plant.acc, plant.pa, plant.pb, plant.f_friction, plant.stuck,
         sp.y, sp.yd, vel.z, vel.x_prev, sn.velocity, plant.ps_valve, plant.z) = _ckernel.advance(
            plant._constants, y_cmd, plant.k, plant.x, plant.v, plant.acc, plant.pa, plant.pb,
            plant.f_friction, plant.stuck, sp.y, sp.yd, vel.z, vel.x_prev, sn.velocity,
            early, split, plant.ps_valve, plant.z)


    @staticmethod
    def force_constants(config) -> bytes:
        """The force law's constants from its :class:`~.smc.ForceParams`, as bytes."""
        model = config.model
        flow, cyl = model.flow, model.cylinder
        return _PACK_FORCE(
            flow.cf, flow.cr, flow.c1, flow.c2, flow.sqrt_t, flow.e1, flow.e2, flow.r_lin, flow.lin,
            model.supply_pressure, model.atmospheric_pressure, model.rt, model.gamma,
            cyl.area_a, cyl.area_b, cyl.dead_volume_a, cyl.dead_volume_b, cyl.stroke,
            cyl.area_a ** 2, cyl.area_b ** 2,
            config.kappa, config.phi, config.valve_max_area, config.valve_dead_band,
            config.valve_null_offset, config.valve_max_area * config.valve_area_ratio_neg)

    @staticmethod
    def force_step(constants: bytes, pa: float, pb: float, x: float, xdot: float, fd: float,
                   fd_dot: float) -> tuple[float, float, float, float, float, float]:
        """(f_act, e_f, u_eq, u, u_sat, voltage) of ``ForceController.step`` (finite input)."""
        return _ckernel.force_step(constants, pa, pb, x, xdot, fd, fd_dot)


_C = CKernel()


def choose(accelerated: bool | None) -> CKernel | None:
    """The kernel for a new plant: None (the Python methods) or the C kernel.

    ``accelerated`` None: C where :func:`available`; False: Python; True: C, whatever the
    environment says, or ValueError where it is not built.
    """
    if accelerated is None:
        return _C if available() else None
    if not accelerated:
        return None
    problem = _build_problem()
    if problem:
        raise ValueError(f'the C kernel was asked for, but {problem}')
    return _C
