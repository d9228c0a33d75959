"""The bridge <-> I/O device UDP protocol, version 1, and the sensor calibration.

Pure Python (plus ``core`` for the sensor model's differentiators): no rclpy, so the
device emulator, the bridge node and the tests share one implementation.
``docs/protocol.md`` is the normative description, byte by byte; this module
follows it. In short:

- every frame is ``header (24 bytes) | payload | CRC-32 (4 bytes)``, little-endian;
- the header holds magic ``b'PM'``, version, frame type, flags, payload length,
  the sender's session id, a sequence number (u32, per sender and frame type)
  and the sender's timestamp (u64, microseconds);
- SENSOR frames (device -> host): the three raw channel voltages (position
  potentiometer, chamber a and chamber b pressure transducers), the valve
  voltage output at the sampling instant and the sequence of the command applied;
- COMMAND frames (host -> device): the valve voltage and the SAFE flag;
- HEARTBEAT frames (both ways): link statistics of the sender.

Also here, because the bridge and the emulator must agree on them:
:class:`Calibration` (channel volts <-> SI units, a linear map per channel),
:class:`SequenceTracker` (duplicates, out-of-order frames, losses and sequence
wrap-around by serial-number arithmetic) and :class:`StateFilter` (velocity and
acceleration from sampled positions with ``core.sensors.FirstOrderDifferentiator``,
the differentiators of the simulator's sensor model).

And the host's side of the link, which the hardware_bridge node runs in a process
of its own (section "host side" below): :class:`SafetySupervisor` (limits,
watchdogs, latched faults) and :class:`HostLink` (the UDP socket, frames to
state, commands to frames, SAFE commands), with the small control protocol
between the node and that process.
"""

import json
import math
import os
import select
import socket
import struct
import sys
import time
import zlib
from dataclasses import dataclass

from ..core.sensors import FirstOrderDifferentiator

VERSION = 1
MAGIC = b'PM'

#: Frame types.
SENSOR = 1
COMMAND = 2
HEARTBEAT = 3
TYPE_NAMES = {SENSOR: 'sensor', COMMAND: 'command', HEARTBEAT: 'heartbeat'}

#: Header flag bits. COMMAND: SAFE = the host orders the safe state. SENSOR and
#: HEARTBEAT from the device: SAFE = the valve output is in the safe state (for any
#: reason), DEVICE_WATCHDOG = because the device's own command watchdog expired,
#: OVERRUN = the device missed at least one sampling deadline since its last frame.
FLAG_SAFE = 0x01
FLAG_DEVICE_WATCHDOG = 0x02
FLAG_OVERRUN = 0x04

#: "No sequence number" in the fields that refer to another frame.
NO_SEQ = 0xFFFFFFFF
SEQ_MOD = 1 << 32
SEQ_HALF = 1 << 31

HEADER = struct.Struct('<2sBBBBHIIQ')       # magic, version, type, flags, reserved, length,
                                            # session, sequence, timestamp_us
CRC = struct.Struct('<I')
SENSOR_PAYLOAD = struct.Struct('<Iffff')     # command_seq, valve_v, position_v, pa_v, pb_v
COMMAND_PAYLOAD = struct.Struct('<fI')       # valve_v, answers_seq
HEARTBEAT_PAYLOAD = struct.Struct('<III')    # rx_ok, rx_dropped, status
PAYLOADS = {SENSOR: SENSOR_PAYLOAD, COMMAND: COMMAND_PAYLOAD, HEARTBEAT: HEARTBEAT_PAYLOAD}
OVERHEAD = HEADER.size + CRC.size           # 28 bytes
FRAME_SIZE = {t: OVERHEAD + s.size for t, s in PAYLOADS.items()}   # 48, 36, 40 bytes
MAX_FRAME = 512                             # receive buffer; larger datagrams are malformed

#: Why :func:`unpack` refused a datagram (the bridge counts drops by these keys).
DROP_REASONS = ('short', 'magic', 'version', 'crc', 'type', 'length', 'value')


class FrameError(ValueError):
    """A datagram that is not a valid version-1 frame; ``reason`` is one of DROP_REASONS."""

    def __init__(self, reason, detail):
        self.reason = reason
        super().__init__(f'{reason}: {detail}')


# ----------------------------------------------------------------------------- frames

@dataclass(frozen=True)
class SensorFrame:
    """One sample of the device (device -> host).

    Voltages in V as read at the device's ADC pins; ``timestamp_us`` is the sampling
    instant on the device's monotonic clock; ``command_seq`` the sequence of the
    command frame in effect (NO_SEQ before the first); ``valve_v`` the voltage the
    device was driving the valve with.
    """
    session: int
    seq: int
    timestamp_us: int
    position_v: float
    pressure_a_v: float
    pressure_b_v: float
    valve_v: float = 5.0
    command_seq: int = NO_SEQ
    flags: int = 0

    frame_type = SENSOR

    @property
    def safe(self):
        return bool(self.flags & FLAG_SAFE)

    def payload(self):
        return SENSOR_PAYLOAD.pack(self.command_seq, self.valve_v, self.position_v,
                                   self.pressure_a_v, self.pressure_b_v)


@dataclass(frozen=True)
class CommandFrame:
    """A valve command (host -> device). ``safe`` orders the safe state: the device then
    drives its own null voltage whatever ``valve_v`` says. ``answers_seq`` is the
    sequence of the sensor frame this command was computed from (NO_SEQ if none)."""
    session: int
    seq: int
    timestamp_us: int
    valve_v: float
    safe: bool = False
    answers_seq: int = NO_SEQ

    frame_type = COMMAND

    @property
    def flags(self):
        return FLAG_SAFE if self.safe else 0

    def payload(self):
        return COMMAND_PAYLOAD.pack(self.valve_v, self.answers_seq)


@dataclass(frozen=True)
class HeartbeatFrame:
    """Link statistics of the sender (both ways): frames it accepted and dropped."""
    session: int
    seq: int
    timestamp_us: int
    rx_ok: int = 0
    rx_dropped: int = 0
    status: int = 0
    flags: int = 0

    frame_type = HEARTBEAT

    def payload(self):
        return HEARTBEAT_PAYLOAD.pack(self.rx_ok & 0xFFFFFFFF, self.rx_dropped & 0xFFFFFFFF,
                                      self.status & 0xFFFFFFFF)


def pack(frame):
    """The datagram of ``frame`` (a SensorFrame, CommandFrame or HeartbeatFrame)."""
    body = frame.payload()
    header = HEADER.pack(MAGIC, VERSION, frame.frame_type, frame.flags & 0xFF, 0, len(body),
                         frame.session & 0xFFFFFFFF, frame.seq & 0xFFFFFFFF,
                         frame.timestamp_us & 0xFFFFFFFFFFFFFFFF)
    data = header + body
    return data + CRC.pack(zlib.crc32(data))


def peek_version(data):
    """The version byte of a datagram that starts with the magic, else None."""
    if len(data) >= 3 and data[:2] == MAGIC:
        return data[2]
    return None


def unpack(data):
    """Parse one datagram; returns a frame object or raises :class:`FrameError`.

    Checks, in this order: length of at least a header and a CRC, magic, version
    (any other version is refused before anything else is read: its layout may
    differ), CRC-32, frame type, payload length, finite voltages.
    """
    n = len(data)
    if n < OVERHEAD:
        raise FrameError('short', f'{n} bytes, a frame has at least {OVERHEAD}')
    if n > MAX_FRAME:
        raise FrameError('length', f'{n} bytes, larger than any version-{VERSION} frame')
    magic, version, ftype, flags, _reserved, length, session, seq, ts = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise FrameError('magic', f'magic {magic!r}, expected {MAGIC!r}')
    if version != VERSION:
        raise FrameError('version', f'protocol version {version}, this end speaks {VERSION}')
    (crc,) = CRC.unpack_from(data, n - CRC.size)
    if zlib.crc32(memoryview(data)[:n - CRC.size]) != crc:
        raise FrameError('crc', 'CRC-32 mismatch')
    layout = PAYLOADS.get(ftype)
    if layout is None:
        raise FrameError('type', f'unknown frame type {ftype}')
    if length != layout.size or n != OVERHEAD + length:
        raise FrameError('length', f'{TYPE_NAMES[ftype]} frame: payload length field {length}, '
                         f'datagram {n} bytes; expected {layout.size} and {OVERHEAD + layout.size}')
    values = layout.unpack_from(data, HEADER.size)
    if ftype == SENSOR:
        cmd_seq, valve_v, pos_v, pa_v, pb_v = values
        if not all(map(math.isfinite, (valve_v, pos_v, pa_v, pb_v))):
            raise FrameError('value', 'non-finite voltage in a sensor frame')
        return SensorFrame(session, seq, ts, pos_v, pa_v, pb_v, valve_v, cmd_seq, flags)
    if ftype == COMMAND:
        valve_v, answers = values
        safe = bool(flags & FLAG_SAFE)
        if not safe and not math.isfinite(valve_v):
            raise FrameError('value', 'non-finite valve voltage in a command frame')
        return CommandFrame(session, seq, ts, valve_v, safe, answers)
    rx_ok, rx_dropped, status = values
    return HeartbeatFrame(session, seq, ts, rx_ok, rx_dropped, status, flags)


# ----------------------------------------------------------------------------- sequences

def seq_diff(newer, older):
    """Serial-number distance (RFC 1982) from ``older`` to ``newer`` modulo 2**32:
    positive when ``newer`` follows ``older`` (by less than 2**31), negative or zero
    otherwise. Wrap-around (0xFFFFFFFF -> 0) is a distance of +1."""
    d = (newer - older) % SEQ_MOD
    return d if d < SEQ_HALF else d - SEQ_MOD


class SequenceTracker:
    """The receiver's view of one sender's stream of one frame type.

    ``accept(session, seq)`` returns one of:

    - ``'first'``: the first frame seen, accepted;
    - ``'restart'``: a new session id (the sender restarted), accepted; the count
      starts again from this frame;
    - ``'new'``: the next frame or a later one, accepted; frames skipped are added
      to ``lost`` (a frame that arrives later anyway is then ``'old'``);
    - ``'duplicate'``: the sequence of the last accepted frame, dropped;
    - ``'old'``: earlier than the last accepted frame (reordered or late), dropped.
    """

    def __init__(self):
        self.session = None
        self.last = None
        self.accepted = 0
        self.lost = 0
        self.duplicates = 0
        self.out_of_order = 0
        self.restarts = 0

    def accept(self, session, seq):
        if self.last is None or session != self.session:
            verdict = 'first' if self.last is None else 'restart'
            if verdict == 'restart':
                self.restarts += 1
            self.session, self.last = session, seq
            self.accepted += 1
            return verdict
        d = seq_diff(seq, self.last)
        if d == 0:
            self.duplicates += 1
            return 'duplicate'
        if d < 0:
            self.out_of_order += 1
            return 'old'
        self.lost += d - 1
        self.last = seq
        self.accepted += 1
        return 'new'


class SequenceCounter:
    """The sender's side: the next sequence number of one frame type, wrapping at 2**32."""

    def __init__(self, start=0):
        self.value = start % SEQ_MOD

    def next(self):
        v = self.value
        self.value = (v + 1) % SEQ_MOD
        return v


# ----------------------------------------------------------------------------- calibration

@dataclass(frozen=True)
class Calibration:
    """Channel volts <-> SI, one linear map per channel.

    Position (Midori LP-100F, 100 mm electrical stroke on a 0-10 V supply, a voltage
    divider): ``x = (V - position_zero_voltage) * position_gain`` in m, x = 0 at
    mid-stroke (5 V). Pressures (Festo SDE-16-10V/20mA, 0-10 bar gauge on 0-10 V):
    ``p = pressure_offset + pressure_gain * V`` in Pa absolute, the offset being the
    atmospheric pressure the gauge reading is relative to.
    """
    position_gain: float = 0.01
    position_zero_voltage: float = 5.0
    pressure_a_gain: float = 1.0e5
    pressure_a_offset: float = 101000.0
    pressure_b_gain: float = 1.0e5
    pressure_b_offset: float = 101000.0

    @classmethod
    def from_params(cls, p):
        """From a hardware_bridge parameter dict (extra keys ignored)."""
        return cls(p['position_gain'], p['position_zero_voltage'],
                   p['pressure_a_gain'], p['pressure_a_offset'],
                   p['pressure_b_gain'], p['pressure_b_offset'])

    def to_si(self, position_v, pressure_a_v, pressure_b_v):
        """(x [m], pa [Pa abs], pb [Pa abs]) of three channel voltages."""
        return ((position_v - self.position_zero_voltage) * self.position_gain,
                self.pressure_a_offset + self.pressure_a_gain * pressure_a_v,
                self.pressure_b_offset + self.pressure_b_gain * pressure_b_v)

    def to_volts(self, x, pa, pb):
        """The inverse: the channel voltages a sensor gives for (x, pa, pb)."""
        return (self.position_zero_voltage + x / self.position_gain,
                (pa - self.pressure_a_offset) / self.pressure_a_gain,
                (pb - self.pressure_b_offset) / self.pressure_b_gain)


# ----------------------------------------------------------------------------- filtering

class StateFilter:
    """Velocity and acceleration from the sampled position, as the simulator's sensors.

    Velocity: ``FirstOrderDifferentiator(velocity_filter_hz)`` on the position
    samples; acceleration: ``FirstOrderDifferentiator(acceleration_filter_hz)`` on
    the velocity (both with first-order hold, exact for a position ramp), at the
    device's sample period ``dt``.

    ``update(x, steps)``: ``steps`` sample periods have passed since the previous
    sample (more than one when frames were lost). The missing samples are filled
    by linear interpolation, which is what the first-order hold assumes anyway, so a
    lost frame does not kick the derivative. A gap longer than ``max_fill`` periods
    restarts the filters at the new position (velocity and acceleration 0).
    """

    def __init__(self, velocity_filter_hz, acceleration_filter_hz, dt, max_fill=50):
        if not dt > 0.0:
            raise ValueError(f'dt must be > 0, got {dt!r}')
        self.dt = dt
        self.max_fill = int(max_fill)
        self.vel = FirstOrderDifferentiator(velocity_filter_hz, dt)
        self.acc = FirstOrderDifferentiator(acceleration_filter_hz, dt)
        self.x = None
        self.xdot = 0.0
        self.xddot = 0.0
        self.restarts = 0

    def reset(self, x):
        """Start at rest at position ``x``."""
        self.vel.reset(x)
        self.acc.reset(0.0)
        self.x = x
        self.xdot = 0.0
        self.xddot = 0.0

    def update(self, x, steps=1):
        """Feed the sample ``x`` taken ``steps`` periods after the previous one;
        returns (xdot, xddot)."""
        if self.x is None or steps > self.max_fill or steps < 1:
            if self.x is not None:
                self.restarts += 1
            self.reset(x)
            return 0.0, 0.0
        x0 = self.x
        for i in range(1, steps + 1):
            xi = x if i == steps else x0 + (x - x0) * (i / steps)
            self.xdot = self.vel.update(xi)
            self.xddot = self.acc.update(self.xdot)
        self.x = x
        return self.xdot, self.xddot


# ============================================================================= host side
#
# The hardware_bridge node runs ``HostLink`` in a thread of its own (frames in, state
# out, commands out, the watchdogs, the limits, SAFE) and starts a ``SafetyMonitor``
# process beside it. rclpy's publish() holds the GIL while the middleware works, and a
# publish can block (up to a second, with Fast DDS's shared-memory transport, after a
# subscriber was killed): that freezes every thread of the node's process, the
# watchdogs too. The monitor shares the node's UDP socket (the same source address and
# port, which the device accepts) and needs nothing else: when the node's safety loop
# stops beating for ``monitor_timeout``, or the node is gone, it sends SAFE commands
# itself. The data path keeps the fewest hops (the loop's delay margin is ~2 ms).

FAULTS = ('position_limit', 'pressure_limit', 'sensor_range', 'sensor_timeout', 'command_timeout',
          'device_restart', 'internal_error')

class SafetySupervisor:
    """Safe-state logic of the bridge, without ROS: limits, watchdogs, latched faults.

    ``params`` is the bridge's parameter dict (read at every check, so accepted live
    changes apply at once). Times are wall-clock seconds (monotonic).
    """

    def __init__(self, params):
        self.p = params
        self.faults = {}                 # name -> what happened, in order of occurrence
        self.raised = 0
        self.last_sample_wall = None
        self.last_command_wall = None
        self.conditions = {}             # causes present in the newest sample

    # -- inputs
    def sample(self, now, x, pa, pb, volts):
        """A sensor sample (SI values and the raw channel volts); returns new faults."""
        self.last_sample_wall = now
        self.conditions = self.check_sample(x, pa, pb, volts)
        new = []
        for name, detail in self.conditions.items():
            self._raise(name, detail, new)
        return new + self.tick(now)

    def command(self, now):
        self.last_command_wall = now

    def restart(self, detail):
        new = []
        self._raise('device_restart', detail, new)
        return new

    def internal(self, detail):
        new = []
        self._raise('internal_error', detail, new)
        return new

    def tick(self, now):
        """The watchdogs; returns new faults."""
        p, new = self.p, []
        if self.last_sample_wall is not None and now - self.last_sample_wall > p['sensor_timeout_s']:
            self._raise('sensor_timeout', f'no sensor frame for {now - self.last_sample_wall:.3f} s '
                        f"(sensor_timeout_s = {p['sensor_timeout_s']:g} s)", new)
        if self.last_command_wall is not None and now - self.last_command_wall > p['command_timeout_s']:
            self._raise('command_timeout', f'no valve command for {now - self.last_command_wall:.3f} s '
                        f"(command_timeout_s = {p['command_timeout_s']:g} s)", new)
        return new

    def check_sample(self, x, pa, pb, volts):
        """The fault causes present in one sample: {name: detail}."""
        p, out = self.p, {}
        lo, hi = p['sensor_voltage_min'], p['sensor_voltage_max']
        bad = [f'{name} {v:.3f} V' for name, v in zip(('position', 'pressure a', 'pressure b'), volts)
               if not lo <= v <= hi]
        if bad:
            out['sensor_range'] = (f"{', '.join(bad)} outside sensor_voltage_min .. sensor_voltage_max "
                                   f'= {lo:g} .. {hi:g} V (broken wire or sensor?)')
        if x < p['soft_position_min']:
            out['position_limit'] = (f'x = {x * 1e3:.3f} mm below soft_position_min = '
                                     f"{p['soft_position_min'] * 1e3:g} mm")
        elif x > p['soft_position_max']:
            out['position_limit'] = (f'x = {x * 1e3:.3f} mm above soft_position_max = '
                                     f"{p['soft_position_max'] * 1e3:g} mm")
        high = [f'{name} = {v / 1e3:.1f} kPa' for name, v in (('pa', pa), ('pb', pb))
                if v > p['pressure_max']]
        if high:
            out['pressure_limit'] = (f"{', '.join(high)} above pressure_max = "
                                     f"{p['pressure_max'] / 1e3:g} kPa")
        return out

    def _raise(self, name, detail, new):
        if name not in self.faults:
            self.faults[name] = detail
            self.raised += 1
            new.append(name)

    # -- outputs
    def sensor_fresh(self, now):
        return self.last_sample_wall is not None and now - self.last_sample_wall <= self.p['sensor_timeout_s']

    def command_fresh(self, now):
        return (self.last_command_wall is not None
                and now - self.last_command_wall <= self.p['command_timeout_s'])

    def state(self, now):
        """'fault', 'running' or 'waiting' (safe, no fault: no device frames or no commands yet)."""
        if self.faults:
            return 'fault'
        return 'running' if self.sensor_fresh(now) and self.command_fresh(now) else 'waiting'

    def safe(self, now):
        return self.state(now) != 'running'

    def waiting_for(self, now):
        if not self.sensor_fresh(now):
            return 'sensor frames from the device'
        return 'valve commands from the controllers'

    def clear(self, now):
        """Clear every fault, unless a cause persists; returns (success, message)."""
        if not self.faults:
            return True, 'no fault active'
        if not self.sensor_fresh(now):
            blocking = {'sensor_timeout': 'no sensor frames from the device'}
        else:
            blocking = dict(self.conditions)
        if blocking:
            why = '; '.join(f'{k}: {v}' for k, v in blocking.items())
            return False, f'fault not cleared, its cause persists: {why}'
        cleared = ', '.join(self.faults)
        self.faults.clear()
        self.last_command_wall = None    # re-armed: the next valve command resumes control
        return True, f'cleared {cleared}; the next valve command resumes control'


#: Counters of the host link, in this order on the node's ``~/diagnostics``.
LINK_COUNTERS = ('t', 'frames', 'lost', 'duplicates', 'out_of_order', 'foreign', 'crc', 'version',
                 'malformed', 'timestamp_errors', 'device_restarts', 'commands_sent',
                 'safe_commands_sent', 'stale_valve_cmd', 'safe', 'fault', 'faults_raised',
                 'device_safe', 'device_watchdog', 'loop_latency_mean_s', 'loop_latency_max_s',
                 'stalls', 'monitor_takeovers')

SAFE_REPEAT_S = 0.01      # SAFE commands at least this often while safe (plus one per frame)
ANSWERS_KEPT = 512        # sample times remembered, to tag commands with their sensor frame
SHUTDOWN_SAFE_FRAMES = 3  # UDP may lose one: say it three times
LATENCY_WINDOW_S = 0.5    # the loop latency is averaged over this long


def resolve(host, port, what):
    """(IPv4 address, port) of ``host``; raises ValueError naming the parameter."""
    try:
        return socket.gethostbyname(host), port
    except OSError:
        raise ValueError(f"{what}: cannot resolve '{host}' to an IPv4 address") from None


class HostLink:
    """The host's side of the protocol: frames in, state out, commands out, safety.

    ``params``: the hardware_bridge parameters (a dict updated in place by live changes).
    ``publish(values)`` gets each state (t, x, xdot, xddot, pa, pb); ``log(severity,
    text)`` each log line; ``beat()`` is called on every loop iteration (the monitor's
    heartbeat). ``serve(lock, running)`` is the loop of the node's safety thread; the
    other entry points (``command``, ``clear``, ``snapshot``, ``monitor_took_over``) are
    called with ``lock`` held.
    """

    def __init__(self, params, publish, log, beat=lambda: None, clock=time.monotonic):
        p = params
        self.p = p
        self.publish = publish
        self.log_line = log
        self.beat = beat
        self.clock = clock
        self.period = 1.0 / p['rate_hz']
        self.period_us = 1e6 * self.period
        self.cal = Calibration.from_params(p)
        self.filter = StateFilter(p['velocity_filter_hz'], p['acceleration_filter_hz'], self.period,
                                  p['gap_fill_max'])
        self.sup = SafetySupervisor(p)
        self.device = resolve(p['device_address'], p['device_port'], 'device_address')
        bind = resolve(p['bind_address'], p['bind_port'], 'bind_address')
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise ValueError(f'bind_port: cannot bind UDP {bind[0]}:{bind[1]}: {exc.strerror}') from None
        self.sock.setblocking(False)
        self.bind = self.sock.getsockname()
        # the loop wakes at least this often, frames or not (watchdogs, SAFE repeats)
        self.tick_s = min(max(0.25 * min(p['sensor_timeout_s'], p['command_timeout_s']), 0.001), 0.01)
        self.session = int.from_bytes(os.urandom(4), 'little') or 1
        self.cmd_seq = SequenceCounter()
        self.beat_seq = SequenceCounter()
        self.sensor_track = SequenceTracker()
        self.beat_track = SequenceTracker()
        self.ts_prev = None
        self.ts_base = 0
        self.t_base = 0.0
        self.t_last = None
        self.answers = {}                # sample time t -> (sensor sequence, wall time received)
        self.device_flags = 0
        self.device_beat = None
        self.frames = 0
        self.drops = dict.fromkeys(DROP_REASONS, 0)
        self.foreign = self.timestamp_errors = 0
        self.commands_sent = self.safe_sent = self.send_errors = 0
        self.stale_cmd = self.stalls = self.takeovers = 0
        self._lat_sum, self._lat_n, self._lat_max = 0.0, 0, 0.0
        self._lat_t0 = clock()
        self.latency_mean = self.latency_max = 0.0
        self._last_safe_sent = -math.inf
        self._next_beat = 0.0
        self._last_loop = None
        self._last_state = None
        self.changed = True              # something the diagnostics should show at once
        self._log_last = {}

    # ------------------------------------------------------------------ the loop
    def serve(self, lock, running):
        """The safety thread: until ``running()`` is false; ends with SAFE commands."""
        try:
            while running():
                readable = select.select([self.sock], [], [], self.tick_s)[0]
                with lock:
                    now = self.clock()
                    if readable:
                        self._drain(now)
                    self._tick(now)
                self.beat()
        finally:
            self.safe_now(SHUTDOWN_SAFE_FRAMES)

    def safe_now(self, times=1):
        for _ in range(times):
            self._send_safe(self.clock())

    def close(self):
        self.sock.close()

    def _drain(self, now):
        for _ in range(1000):
            try:
                data, source = self.sock.recvfrom(MAX_FRAME + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self._on_datagram(now, data, source)

    def _log(self, severity, text, key=None, throttle_s=0.0):
        if key is not None:
            now = self.clock()
            if now - self._log_last.get(key, -math.inf) < throttle_s:
                return
            self._log_last[key] = now
        self.log_line(severity, text)

    # ------------------------------------------------------------------ device -> state
    def _on_datagram(self, now, data, source):
        if source != self.device:
            self.foreign += 1
            self.changed = True
            self._log('warning', f'dropped a frame from {source[0]}:{source[1]}: not the device '
                      f'({self.device[0]}:{self.device[1]}); {self.foreign} so far', 'foreign', 2.0)
            return
        try:
            frame = unpack(data)
        except FrameError as exc:
            self.drops[exc.reason] += 1
            if exc.reason == 'version':
                self._log('error', f'device frame dropped: {exc} (docs/protocol.md, versioning); '
                          f"{self.drops['version']} so far", 'version', 2.0)
            else:
                self._log('warning', f'device frame dropped: {exc}', 'malformed', 2.0)
            return
        if isinstance(frame, SensorFrame):
            self._on_sensor(now, frame)
        elif isinstance(frame, HeartbeatFrame):
            if self.beat_track.accept(frame.session, frame.seq) not in ('duplicate', 'old'):
                self.device_beat = frame
        else:
            self.drops['type'] += 1          # a command frame sent to the host

    def _on_sensor(self, now, frame):
        verdict = self.sensor_track.accept(frame.session, frame.seq)
        if verdict in ('duplicate', 'old'):
            return
        ts = frame.timestamp_us
        steps = 0
        if verdict in ('first', 'restart'):
            if verdict == 'restart':
                self._announce(now, self.sup.restart(f'new device session {frame.session:#010x} '
                                                     '(the device restarted)'))
            self.ts_base = ts
            self.t_base = 0.0 if self.t_last is None else self.t_last + self.period
        else:
            dts = ts - self.ts_prev
            if dts <= 0:
                self.timestamp_errors += 1
                self._log('warning', f'sensor frame {frame.seq} dropped: its timestamp does not advance',
                          'timestamp', 2.0)
                return
            steps = max(1, int(round(dts / self.period_us)))
        self.ts_prev = ts
        self.frames += 1
        t = self.t_base + (ts - self.ts_base) * 1e-6
        self.t_last = t
        volts = (frame.position_v, frame.pressure_a_v, frame.pressure_b_v)
        x, pa, pb = self.cal.to_si(*volts)
        if steps == 0 or not self.sup.sensor_fresh(now):
            self.filter.reset(x)
            xdot = xddot = 0.0
        else:
            xdot, xddot = self.filter.update(x, steps)
        self.device_flags = frame.flags
        self._announce(now, self.sup.sample(now, x, pa, pb, volts))
        self.answers[t] = (frame.seq, now)
        if len(self.answers) > ANSWERS_KEPT:
            del self.answers[next(iter(self.answers))]
        if self.sup.safe(now):
            self._send_safe(now)
        self.publish((t, x, xdot, xddot, pa, pb))
        self._transition(now)

    # ------------------------------------------------------------------ commands -> device
    def command(self, now, t_cmd, voltage):
        """A valve command from the controllers, stamped with the state's t."""
        p = self.p
        if self.t_last is not None and self.t_last - t_cmd > p['command_timeout_s']:
            self.stale_cmd += 1
            self._log('warning', f'stale valve command (t = {t_cmd:.6f} s, state at {self.t_last:.6f} s): '
                      'not sent', 'stale', 2.0)
            return
        self.sup.command(now)
        answered = self.answers.get(t_cmd)
        if answered is not None:
            lat = now - answered[1]
            self._lat_sum += lat
            self._lat_n += 1
            self._lat_max = max(self._lat_max, lat)
        if not self.sup.safe(now):
            v = min(max(voltage, p['valve_min_voltage']), p['valve_max_voltage'])
            self._send(CommandFrame(self.session, self.cmd_seq.next(), int(now * 1e6), v, False,
                                    NO_SEQ if answered is None else answered[0]))
            self.commands_sent += 1
        self._transition(now)

    def clear(self, now):
        ok, message = self.sup.clear(now)
        self.changed = True
        self._transition(now)
        return ok, message

    def monitor_took_over(self, now, stalled_s):
        """The monitor sent SAFE while this process was stalled: a latched fault if the
        controllers were driving the valve then (otherwise the output was SAFE anyway)."""
        self.takeovers += 1
        if self._last_state == 'running':
            self._announce(now, self.sup.internal(
                f'the bridge process stalled for {stalled_s:.3f} s and its monitor commanded SAFE'))

    def _send(self, frame):
        try:
            self.sock.sendto(pack(frame), self.device)
        except OSError:
            self.send_errors += 1

    def _send_safe(self, now):
        self._last_safe_sent = now
        self.safe_sent += 1
        self._send(CommandFrame(self.session, self.cmd_seq.next(), int(now * 1e6),
                                self.p['valve_null_voltage'], True))

    # ------------------------------------------------------------------ watchdogs, heartbeat
    def _tick(self, now):
        if self._last_loop is not None and now - self._last_loop > self.p['sensor_timeout_s']:
            # this loop runs every tick_s: a gap this long means the process was not running it;
            # a fault if the controllers were driving the valve meanwhile
            self.stalls += 1
            if self._last_state == 'running':
                self._announce(now, self.sup.internal(f'the safety loop stalled for '
                                                      f'{now - self._last_loop:.3f} s'))
        self._last_loop = now
        self._announce(now, self.sup.tick(now))
        if self.sup.safe(now) and now - self._last_safe_sent >= SAFE_REPEAT_S:
            self._send_safe(now)
        if now >= self._next_beat:
            self._next_beat = now + self.p['heartbeat_period_s']
            dropped = (sum(self.drops.values()) + self.foreign + self.sensor_track.duplicates
                       + self.sensor_track.out_of_order)
            self._send(HeartbeatFrame(self.session, self.beat_seq.next(), int(now * 1e6), self.frames,
                                      dropped, 0))
        if now - self._lat_t0 >= LATENCY_WINDOW_S:
            self._lat_t0 = now
            if self._lat_n:
                self.latency_mean, self.latency_max = self._lat_sum / self._lat_n, self._lat_max
            self._lat_sum, self._lat_n, self._lat_max = 0.0, 0, 0.0
        self._transition(now)

    def _announce(self, now, new_faults):
        if new_faults:
            self._send_safe(now)
            self.changed = True
        for name in new_faults:
            self._log('error', f'FAULT {name}: {self.sup.faults[name]}: safe state (valve '
                      f"{self.p['valve_null_voltage']:g} V) until ~/clear_fault")

    def _transition(self, now):
        state = self.sup.state(now)
        if state == self._last_state:
            return
        if state != 'running':
            self._send_safe(now)
        self._last_state = state
        self.changed = True
        if state == 'running':
            self._log('info', 'running: valve commands pass to the device')
        elif state == 'waiting':
            self._log('warning', f'safe state: waiting for {self.sup.waiting_for(now)}')

    # ------------------------------------------------------------------ diagnostics
    def snapshot(self, now):
        """State, faults and counters, for the diagnostics."""
        flags = self.device_flags
        beat = self.device_beat
        counters = dict(
            t=self.t_last or 0.0, frames=self.frames, lost=self.sensor_track.lost,
            duplicates=self.sensor_track.duplicates, out_of_order=self.sensor_track.out_of_order,
            foreign=self.foreign, crc=self.drops['crc'], version=self.drops['version'],
            malformed=sum(v for k, v in self.drops.items() if k not in ('crc', 'version')),
            timestamp_errors=self.timestamp_errors, device_restarts=self.sensor_track.restarts,
            commands_sent=self.commands_sent, safe_commands_sent=self.safe_sent,
            stale_valve_cmd=self.stale_cmd, safe=float(self.sup.safe(now)),
            fault=float(bool(self.sup.faults)), faults_raised=self.sup.raised,
            device_safe=float(bool(flags & FLAG_SAFE)),
            device_watchdog=float(bool(flags & FLAG_DEVICE_WATCHDOG)),
            loop_latency_mean_s=self.latency_mean, loop_latency_max_s=self.latency_max,
            stalls=self.stalls, monitor_takeovers=self.takeovers)
        self.changed = False
        return {'state': self.sup.state(now), 'faults': dict(self.sup.faults),
                'waiting_for': self.sup.waiting_for(now), 'counters': counters,
                'device': {'rx_ok': beat.rx_ok, 'rx_dropped': beat.rx_dropped} if beat else None}


# ----------------------------------------------------------------------------- the monitor

MON_BEAT = b'H'           # node -> monitor: the safety loop ran
MON_PARAMS = b'P'         # node -> monitor: JSON {"timeout": s, "null": V, "device": [host, port]}
MON_QUIT = b'Q'           # node -> monitor: SAFE and exit
MON_TOOK_OVER = b'T'      # monitor -> node: JSON {"stalled": s}: it commanded SAFE meanwhile


class SafetyMonitor:
    """Beside the node: SAFE commands when its safety loop stops beating, or it is gone.

    ``udp``: a duplicate of the node's UDP socket (so the frames leave from the address
    and port the device accepts); ``control``: an AF_UNIX SOCK_SEQPACKET socket to the
    node. Its SAFE frames carry a session of its own: the device takes them as from a
    restarted host (docs/protocol.md, section 5), and the node's next frames likewise.
    """

    def __init__(self, udp, control, device, timeout_s, null_v, clock=time.monotonic):
        self.udp = udp
        self.control = control
        self.device = tuple(device)
        self.timeout_s = timeout_s
        self.null_v = null_v
        self.clock = clock
        self.session = int.from_bytes(os.urandom(4), 'little') or 1
        self.seq = SequenceCounter()
        self.last_beat = None           # armed by the first beat (the node may take a while to start)
        self.taking_over = False
        self.takeovers = 0

    def _safe(self, now):
        try:
            self.udp.sendto(pack(CommandFrame(self.session, self.seq.next(), int(now * 1e6),
                                              self.null_v, True)), self.device)
        except OSError:
            pass

    def run(self):
        period = SAFE_REPEAT_S
        try:
            while True:
                readable = select.select([self.control], [], [], period)[0]
                now = self.clock()
                if readable:
                    try:
                        msg = self.control.recv(4096)
                    except OSError:
                        msg = b''
                    if not msg or msg[:1] == MON_QUIT:
                        return
                    if msg[:1] == MON_PARAMS:
                        cfg = json.loads(msg[1:])
                        self.timeout_s, self.null_v = cfg['timeout'], cfg['null']
                    elif msg[:1] == MON_BEAT:
                        if self.taking_over:
                            self.taking_over = False
                            stalled = now - self.last_beat
                            try:
                                self.control.send(MON_TOOK_OVER + json.dumps({'stalled': stalled}).encode())
                            except OSError:
                                return
                        self.last_beat = now
                    continue
                if self.last_beat is not None and now - self.last_beat > self.timeout_s:
                    if not self.taking_over:
                        self.taking_over = True
                        self.takeovers += 1
                    self._safe(now)
        finally:
            for _ in range(SHUTDOWN_SAFE_FRAMES):
                self._safe(self.clock())


def _exit_on_signal(signum, frame):
    raise SystemExit(0)             # unwinds through SafetyMonitor.run's finally: SAFE commands


def monitor_main(argv=None):
    """Entry of the monitor process: ``python -c '...monitor_main()' UDP_FD CONTROL_FD``;
    its settings come as the first control message (MON_PARAMS)."""
    import signal
    argv = sys.argv[1:] if argv is None else argv
    udp = socket.socket(fileno=int(argv[0]))
    control = socket.socket(fileno=int(argv[1]))
    # Ctrl-C in a terminal reaches the whole process group: the node decides when this
    # process ends (quit message, or end-of-file when the node is gone).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_signal)
    msg = control.recv(4096)
    if not msg.startswith(MON_PARAMS):
        return 2
    cfg = json.loads(msg[1:])
    SafetyMonitor(udp, control, cfg['device'], cfg['timeout'], cfg['null']).run()
    return 0
