"""``pneumrac emulate-device``: the core plant behind the UDP protocol, in real time.

    pneumrac emulate-device [--bind HOST:PORT] [--bridge HOST:PORT] [--rate HZ]
                            [--params FILE ...] [--scenario NAME] [--duration S]
                            [--drop P] [--delay S] [--duplicate P] [--corrupt P]
                            [--inject-on both|tx|rx] [--seed N] [--host-timeout S]
                            [--seq-start N] [--priority N] [--quiet]

It behaves as the axis's I/O device of ``docs/protocol.md`` would: every sample
period (``--rate``, 1 kHz by default) it advances ``core.plant.Plant`` by one
period (the plant's own sensor model adds its noise and quantisation), turns the
measured position and pressures into channel voltages with the inverse of the
bridge's calibration (the ``hardware_bridge`` section of the params files), and
sends a SENSOR frame to ``--bridge``. Each COMMAND frame received from
``--bridge`` (frames from any other source are dropped and counted) drives the
valve from the moment it arrives, as a DAC update would, to the resolution of the
plant's physics step (``physics_substeps`` per period, 0.1 ms by default), not
from the next sample: a real device does not hold a command back for a period,
and the loop is sensitive to that much extra delay. The SAFE flag, no command
yet, or no valid command for ``--host-timeout`` seconds (its own watchdog) put
the valve at null, 5 V. It sends a HEARTBEAT every 0.1 s.

Plant parameters: the ``plant_sim`` section of ``--params`` (default
``config/paper.yaml``; give it several times to overlay files) overlaid by
``--scenario``; ``--rate`` replaces ``rate_hz``. The device timestamp of sample k
is k periods in microseconds, the plant's own time, so the bridge's state carries
the plant's sample times as plant_sim's does.

Fault injection (``--inject-on``: the frames it sends, those it receives, or
both): ``--drop P`` loses a frame with probability P, ``--corrupt P`` flips 1-3
random bits of it (always caught by the CRC-32 at these frame lengths),
``--duplicate P`` sends it twice, ``--delay S`` holds it S seconds (a received
command takes effect S later). ``--seed`` fixes the injection's random sequence
(the sensor noise has its own seed, ``plant_sim.noise_seed``). ``--seq-start``
starts the sequence numbers elsewhere than 0 (near 2**32 to exercise the wrap).

Timing: deadlines are k periods after the start on the monotonic clock; a late
step is caught up at once, but if the emulator falls more than
``MAX_CATCH_UP_S`` behind (the machine was busy) it pauses its plant rather
than bursting, counts an overrun and flags the next frame OVERRUN.
``--priority N`` asks for SCHED_FIFO priority N (when permitted).

Output: on stdout, one line per change of the valve output's state, machine
readable (``event mono=<CLOCK_MONOTONIC s> t=<plant s> <name> ...``; names
``start``, ``safe_on``, ``safe_off``, ``overrun``, ``stop``), so a test can time the safe
state from outside; on stderr, a summary at exit. ``--duration`` (plant seconds,
0 = until Ctrl-C or SIGTERM) ends the run with exit status 0.
"""

import argparse
import gc
import os
import random
import select
import signal
import socket
import sys
import time
from collections import deque

from ..argtypes import int_range, non_negative_float, positive_float, probability
from ..core import params as P
from ..core.errors import PneumracError
from ..core.plant import Plant
from ..core.valve import NULL_VOLTAGE, V_MAX, V_MIN
from . import frames
from .calibration import Calibration

HEARTBEAT_PERIOD_S = 0.1
MAX_CATCH_UP_S = 0.05
DEFAULT_BIND = '127.0.0.1:5006'
DEFAULT_BRIDGE = '127.0.0.1:5005'
MAX_LATENCY_SAMPLES = 200000


class EmulatorError(PneumracError):
    """Bad emulator options (an endpoint, a probability)."""


def parse_endpoint(text):
    """``'HOST:PORT'`` or ``'PORT'`` (host 127.0.0.1) -> (ipv4 address, port)."""
    host, sep, port = text.rpartition(':')
    if not sep:
        host, port = '127.0.0.1', text
    try:
        number = int(port)
    except ValueError:
        raise EmulatorError(f"endpoint '{text}': the port must be a number") from None
    if not 1 <= number <= 65535:
        raise EmulatorError(f"endpoint '{text}': the port must be 1-65535")
    try:
        address = socket.gethostbyname(host or '127.0.0.1')
    except OSError:
        raise EmulatorError(f"endpoint '{text}': cannot resolve host '{host}'") from None
    return address, number


class FaultInjector:
    """Drop, corrupt or duplicate datagrams with given probabilities (one seeded RNG)."""

    def __init__(self, rng, drop=0.0, duplicate=0.0, corrupt=0.0):
        self.rng = rng
        self.drop = drop
        self.duplicate = duplicate
        self.corrupt = corrupt
        self.dropped = self.duplicated = self.corrupted = 0

    @property
    def active(self):
        return self.drop > 0.0 or self.duplicate > 0.0 or self.corrupt > 0.0

    def apply(self, data):
        """The datagrams to deliver in place of ``data`` (none, one or two)."""
        if not self.active:
            return [data]
        rng = self.rng
        if rng.random() < self.drop:
            self.dropped += 1
            return []
        if rng.random() < self.corrupt:
            self.corrupted += 1
            buf = bytearray(data)
            for bit in rng.sample(range(len(buf) * 8), rng.randint(1, 3)):
                buf[bit // 8] ^= 1 << (bit % 8)
            data = bytes(buf)
        if rng.random() < self.duplicate:
            self.duplicated += 1
            return [data, data]
        return [data]


class DeviceEmulator:
    """The I/O device: plant, channels, the protocol's device side, a real-time loop.

    Commands take effect when they arrive, as a DAC update would, to the resolution
    of the physics step (``physics_substeps`` per sample period): the plant is
    built at rate ``rate_hz * physics_substeps`` with one substep (the same
    integration step as plant_sim's), and every ``physics_substeps``-th
    measurement is a sample. Each period is computed when its end is due on the
    wall clock, with every command applied from the physics step at which it
    arrived (so the physics is causal with respect to the wall clock).
    """

    def __init__(self, plant_params, calibration, bind, bridge, *, tx_faults=None, rx_faults=None,
                 delay_tx=0.0, delay_rx=0.0, host_timeout_s=0.25, duration=0.0, seq_start=0,
                 out=None, clock=time.monotonic):
        p = dict(plant_params)
        self.substeps = int(p['physics_substeps'])
        self.period = 1.0 / p['rate_hz']
        self.h = self.period / self.substeps
        self.period_us = 1e6 * self.period
        p['rate_hz'] = p['rate_hz'] * self.substeps
        p['physics_substeps'] = 1
        # the plant's delays count its samples: here each physics step is one
        p['transport_delay_samples'] = p['transport_delay_samples'] * self.substeps
        p['sensor_delay_samples'] = p['sensor_delay_samples'] * self.substeps
        self.plant = Plant(p)
        self.cal = calibration
        self.bridge = bridge
        self.tx_faults = tx_faults or FaultInjector(random.Random(0))
        self.rx_faults = rx_faults or FaultInjector(random.Random(0))
        self.delay_tx = delay_tx
        self.delay_rx = delay_rx
        self.host_timeout_s = host_timeout_s
        self.duration = duration
        self.out = out
        self.clock = clock
        self.session = frames.new_session()
        self.sensor_seq = frames.SequenceCounter(seq_start)
        self.beat_seq = frames.SequenceCounter(seq_start)
        self.cmd_tracker = frames.SequenceTracker()
        self.beat_tracker = frames.SequenceTracker()
        try:
            self.sock = frames.bind_udp(bind)
        except OSError as exc:
            raise EmulatorError(f'cannot bind {bind[0]}:{bind[1]}: {exc.strerror}') from None
        self.bind = self.sock.getsockname()
        # the valve output
        self.output_v = NULL_VOLTAGE
        self.safe = True
        self.safe_reason = 'no command yet'
        self.watchdog = False
        self.command_seq = frames.NO_SEQ
        self.last_command_wall = None
        self.overrun_flag = False
        # delayed traffic: (release wall time, datagram); accepted commands: (effective time, frame)
        self.tx_queue = deque()
        self.rx_queue = deque()
        self.sent_wall = {}          # sensor sequence -> wall time sent (for the latency)
        # counters
        self.k = 0
        self.sent = self.send_errors = 0
        self.rx_ok = 0
        self.rx_drops = dict.fromkeys(frames.DROP_REASONS, 0)
        self.rx_foreign = self.rx_unexpected = 0
        self.commands_applied = 0
        self.overruns = 0
        self.latencies = []
        self.t0 = None
        self._next_beat = 0.0

    @property
    def t(self):
        """Plant time of the last sample, s."""
        return self.k * self.period

    # ------------------------------------------------------------------ output
    def _event(self, now, name, detail=''):
        if self.out is not None:
            extra = f' {detail}' if detail else ''
            print(f'event mono={now:.6f} t={self.t:.6f} {name}{extra}', file=self.out, flush=True)

    def _set_output(self, now, safe, voltage, reason):
        if safe != self.safe:
            self._event(now, 'safe_on' if safe else 'safe_off', f'reason={reason.replace(" ", "_")}')
        self.safe = safe
        self.safe_reason = reason
        self.output_v = NULL_VOLTAGE if safe else voltage

    # ------------------------------------------------------------------ sending
    def _send(self, now, data, faults, delay):
        for datagram in faults.apply(data):
            if delay > 0.0:
                self.tx_queue.append((now + delay, datagram))
            else:
                self._sendto(datagram)

    def _sendto(self, datagram):
        try:
            self.sock.sendto(datagram, self.bridge)
            self.sent += 1
        except OSError:
            self.send_errors += 1

    def _flush_tx(self, now):
        q = self.tx_queue
        while q and q[0][0] <= now:
            self._sendto(q.popleft()[1])

    def _send_sample(self, now):
        _t, x, _xdot, _xddot, pa, pb = self.plant.measured
        pos_v, pa_v, pb_v = self.cal.to_volts(x, pa, pb)
        flags = ((frames.FLAG_SAFE if self.safe else 0)
                 | (frames.FLAG_DEVICE_WATCHDOG if self.watchdog else 0)
                 | (frames.FLAG_OVERRUN if self.overrun_flag else 0))
        self.overrun_flag = False
        seq = self.sensor_seq.next()
        frame = frames.SensorFrame(self.session, seq, int(round(self.k * self.period_us)),
                                   pos_v, pa_v, pb_v, self.output_v, self.command_seq, flags)
        # the moment it leaves (``now`` is the start of the period, before the physics ran)
        self.sent_wall[seq] = self.clock()
        if len(self.sent_wall) > 1024:
            del self.sent_wall[next(iter(self.sent_wall))]
        self._send(now, frames.pack(frame), self.tx_faults, self.delay_tx)

    def _heartbeat(self, now):
        flags = ((frames.FLAG_SAFE if self.safe else 0)
                 | (frames.FLAG_DEVICE_WATCHDOG if self.watchdog else 0))
        frame = frames.HeartbeatFrame(self.session, self.beat_seq.next(),
                                      int(round(self.k * self.period_us)), self.rx_ok,
                                      self.rx_dropped(), 0, flags)
        self._send(now, frames.pack(frame), self.tx_faults, self.delay_tx)

    # ------------------------------------------------------------------ receiving
    def rx_dropped(self):
        return (sum(self.rx_drops.values()) + self.rx_foreign + self.rx_unexpected
                + self.cmd_tracker.duplicates + self.cmd_tracker.out_of_order)

    def _drain(self):
        while True:
            try:
                data, source = self.sock.recvfrom(frames.MAX_FRAME + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            now = self.clock()
            if source != self.bridge:
                self.rx_foreign += 1
                continue
            for datagram in self.rx_faults.apply(data):
                self._receive(now, datagram)

    def _receive(self, now, data):
        try:
            frame = frames.unpack(data)
        except frames.FrameError as exc:
            self.rx_drops[exc.reason] += 1
            return
        if isinstance(frame, frames.CommandFrame):
            if self.cmd_tracker.accept(frame.session, frame.seq) in ('duplicate', 'old'):
                return
            self.rx_ok += 1
            sent = self.sent_wall.get(frame.answers_seq)
            if sent is not None and len(self.latencies) < MAX_LATENCY_SAMPLES:
                self.latencies.append(now - sent)
            self.rx_queue.append((now + self.delay_rx, frame))
        elif isinstance(frame, frames.HeartbeatFrame):
            if self.beat_tracker.accept(frame.session, frame.seq) in ('duplicate', 'old'):
                return
            self.rx_ok += 1
        else:
            self.rx_unexpected += 1          # a sensor frame sent to the device

    def _apply(self, when, frame):
        self.last_command_wall = when
        self.command_seq = frame.seq
        self.commands_applied += 1
        self.watchdog = False
        if frame.safe:
            self._set_output(when, True, NULL_VOLTAGE, 'host safe flag')
        else:
            self._set_output(when, False, min(max(frame.valve_v, V_MIN), V_MAX), 'command')

    def _apply_due(self, when):
        q = self.rx_queue
        while q and q[0][0] <= when:
            self._apply(q[0][0], q.popleft()[1])

    def _check_watchdog(self, when):
        if (not self.safe and self.last_command_wall is not None
                and when - self.last_command_wall > self.host_timeout_s):
            self.watchdog = True
            self._set_output(when, True, NULL_VOLTAGE, 'device watchdog')

    # ------------------------------------------------------------------ the loop
    def step(self, now):
        """One sample period, computed at its end: every physics step with the command
        that had arrived by its start (wall time), then the sample is sent."""
        self._drain()
        start = self.t0 + self.k * self.period
        for j in range(self.substeps):
            when = start + j * self.h
            self._apply_due(when)
            self._check_watchdog(when)
            self.plant.advance(self.output_v)
        self.k += 1
        self._send_sample(now)
        if now >= self._next_beat:
            self._next_beat = now + HEARTBEAT_PERIOD_S
            self._heartbeat(now)

    def finished(self):
        return self.duration > 0.0 and self.t >= self.duration - 0.5 * self.period

    def run(self, should_stop=lambda: False):
        """Serve in real time until ``duration`` or ``should_stop()``; returns the step count."""
        clock = self.clock
        now = clock()
        self.t0 = now
        self._event(now, 'start', f'bind={self.bind[0]}:{self.bind[1]} '
                    f'bridge={self.bridge[0]}:{self.bridge[1]} rate={1.0 / self.period:g}')
        self._send_sample(now)
        self._heartbeat(now)
        self._next_beat = now + HEARTBEAT_PERIOD_S
        while not should_stop() and not self.finished():
            now = clock()
            deadline = self.t0 + (self.k + 1) * self.period
            wait = deadline - now
            if wait > 0.0:
                if self.tx_queue:
                    wait = min(wait, max(self.tx_queue[0][0] - now, 0.0))
                if select.select([self.sock], [], [], wait)[0]:
                    self._drain()
                self._flush_tx(clock())
                continue
            if -wait > MAX_CATCH_UP_S:
                self.overruns += 1
                self.overrun_flag = True
                self.t0 = now - (self.k + 1) * self.period
                self._event(now, 'overrun', f'late={-wait:.4f}')
            self.step(now)
            self._flush_tx(now)
        now = clock()
        self._event(now, 'stop', f'steps={self.k}')
        return self.k

    def close(self):
        self.sock.close()

    # ------------------------------------------------------------------ report
    def summary(self):
        lat = sorted(self.latencies)

        def pct(q):
            return 1e3 * lat[min(len(lat) - 1, int(q * len(lat)))]

        # no command answered a sample we sent (none came, or none named its sample): no
        # percentiles to give, and 'nan ms' would read like a measurement
        latency = (f'p50 {pct(0.5):.2f} ms, p99 {pct(0.99):.2f} ms' if lat
                   else 'no paired commands')
        drops = ', '.join(f'{k} {v}' for k, v in self.rx_drops.items() if v) or 'none'
        return (f'emulate-device: {self.k} steps ({self.t:.3f} s), {self.sent} datagrams sent '
                f'(injected: {self.tx_faults.dropped} dropped, {self.tx_faults.corrupted} corrupted, '
                f'{self.tx_faults.duplicated} duplicated); received {self.rx_ok} valid '
                f'(injected: {self.rx_faults.dropped} dropped, {self.rx_faults.corrupted} corrupted, '
                f'{self.rx_faults.duplicated} duplicated; refused: {drops}; duplicates '
                f'{self.cmd_tracker.duplicates}, out of order {self.cmd_tracker.out_of_order}, lost '
                f'{self.cmd_tracker.lost}, foreign {self.rx_foreign}); {self.commands_applied} commands '
                f'applied; loop latency (sample sent -> its command received) {latency}; '
                f'{self.overruns} overruns; output '
                f'{"SAFE (" + self.safe_reason + ")" if self.safe else "commanded"}')


# ----------------------------------------------------------------------------- command line

def _sequence(text):
    try:
        v = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer (decimal or 0x...)") from None
    if not 0 <= v < frames.SEQ_MOD:
        raise argparse.ArgumentTypeError(f'{text} is not a 32-bit sequence number')
    return v


def build_parser():
    p = argparse.ArgumentParser(
        prog='pneumrac emulate-device',
        description='Serve the core plant over the UDP I/O-device protocol (docs/protocol.md) in '
                    'real time, for hardware_bridge on the same machine.')
    p.add_argument('--bind', default=DEFAULT_BIND, help=f'device address HOST:PORT (default {DEFAULT_BIND})')
    p.add_argument('--bridge', default=DEFAULT_BRIDGE,
                   help=f'the bridge HOST:PORT: frames go there, commands only from there '
                        f'(default {DEFAULT_BRIDGE})')
    p.add_argument('--rate', type=positive_float, default=None,
                   help='sample rate, Hz (default: plant_sim.rate_hz, 1000)')
    p.add_argument('--params', action='append', metavar='FILE',
                   help='ROS 2 params file(s), overlaid in order (default config/paper.yaml): '
                        'plant_sim for the plant, hardware_bridge for the calibration')
    p.add_argument('--scenario', help='scenario name from config/scenarios/ or a params file, on top')
    p.add_argument('--duration', type=non_negative_float, default=0.0,
                   help='stop after this many plant seconds (default 0: run until stopped)')
    p.add_argument('--drop', type=probability, default=0.0, help='probability of losing a frame')
    p.add_argument('--corrupt', type=probability, default=0.0,
                   help='probability of flipping 1-3 bits of a frame')
    p.add_argument('--duplicate', type=probability, default=0.0, help='probability of sending a frame twice')
    p.add_argument('--delay', type=non_negative_float, default=0.0, help='extra latency of every frame, s')
    p.add_argument('--inject-on', choices=('both', 'tx', 'rx'), default='both',
                   help='apply the injections to frames sent (tx), received (rx) or both (default)')
    p.add_argument('--seed', type=int, default=1, help='seed of the fault injection (default 1)')
    p.add_argument('--host-timeout', type=non_negative_float, default=0.25,
                   help='device watchdog: no valid command for this long -> valve null (default 0.25 s)')
    p.add_argument('--seq-start', type=_sequence, default=0,
                   help='first sequence number (e.g. 0xfffff000 to exercise the wrap-around)')
    p.add_argument('--priority', type=int_range(0, 99, 'a SCHED_FIFO priority'), default=0,
                   help='SCHED_FIFO priority (0: normal scheduling)')
    p.add_argument('--quiet', action='store_true', help='no event lines on stdout')
    return p


def _load(args):
    files = list(args.params or [P.config_path('paper.yaml')])
    if args.scenario:
        files.append(P.scenario_path(args.scenario))
    values = P.load_params(files)
    plant = dict(values['plant_sim'])
    if args.rate is not None:
        plant['rate_hz'] = P.SCHEMA['plant_sim']['rate_hz'].coerce(args.rate, '--rate')
    return plant, Calibration.from_params(values['hardware_bridge'])


def _set_priority(priority):
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        print(f'emulate-device: SCHED_FIFO {priority} not permitted ({exc}); normal scheduling',
              file=sys.stderr)


def main(argv=None):
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    plant_params, calibration = _load(args)
    bind, bridge = parse_endpoint(args.bind), parse_endpoint(args.bridge)
    if bind == bridge:
        raise EmulatorError('--bind and --bridge must differ')
    both, tx, rx = args.inject_on == 'both', args.inject_on == 'tx', args.inject_on == 'rx'
    rng = random.Random(args.seed)
    tx_faults = FaultInjector(rng, args.drop, args.duplicate, args.corrupt) if (both or tx) else None
    rx_faults = FaultInjector(rng, args.drop, args.duplicate, args.corrupt) if (both or rx) else None
    emulator = DeviceEmulator(
        plant_params, calibration, bind, bridge, tx_faults=tx_faults, rx_faults=rx_faults,
        delay_tx=args.delay if (both or tx) else 0.0, delay_rx=args.delay if (both or rx) else 0.0,
        host_timeout_s=args.host_timeout, duration=args.duration, seq_start=args.seq_start,
        out=None if args.quiet else sys.stdout)
    _set_priority(args.priority)
    gc.collect()
    gc.freeze()          # the long-lived objects out of the collector's way: shorter pauses
    stop = []

    def on_signal(signum, frame):
        stop.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        emulator.run(lambda: bool(stop))
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        emulator.close()
        print(emulator.summary(), file=sys.stderr, flush=True)
    return 0


if __name__ == '__main__':
    try:
        sys.exit(main())
    except PneumracError as exc:
        print(f'pneumrac emulate-device: error: {exc}', file=sys.stderr)
        sys.exit(2)
