"""Hardware in the loop on one machine: the emulated device, the loop, a recorder.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST .venv/bin/python benchmarks/hil_loop.py \\
        [--runs 10] [--duration 20] [--separate] [--drop P --corrupt P --duplicate P]
        [--priority N] [--emulator-priority N] [--in-process-recorder] [--freeze] [--no-probe]

Each run: ``pneumrac emulate-device --scenario step_60mm`` (the axis at rest at
-30 mm) in its own process, started 3 s before the loop, so the device has been
streaming for a while when the controllers take it over; then the loop on the
hardware bridge, composed in one process (``pneumrac bringup --hardware``) or, with
``--separate``, as four processes (bridge, force controller, MRAC, reference
generator, each with config/hardware.yaml last); and a ``bag_recorder`` in its own
process (``--in-process-recorder``: the composed process records the bag itself, as
``pneumrac bringup`` does by default). No real-time priority unless ``--priority N`` (SCHED_FIFO for the loop);
``--emulator-priority N`` gives the emulator SCHED_FIFO N (its own ``--priority``): a
real I/O device does not share the host's cores, and a loop at SCHED_FIFO otherwise
starves the normal-priority emulator on a 2-core machine.

Per run it prints the worst steady-state error of the steps (``pneumrac analyze``'s
``steady_state_error_mm`` of the recorded bag), whether the bridge faulted (its
log), and the emulator's loop latency (sample sent -> its command received) p50 and
p99. ``--freeze``: after 10 s the loop's process is frozen (SIGSTOP) and the time
until the device sees the safe state is measured from the emulator's event lines
(the floor: 2 x command_timeout_s = 0.2 s).

Beside the loop runs a probe, a process of its own that only sleeps 2 ms at a time and
notes every wake-up more than 20 ms late (``--no-probe``: none). Each run prints the
probe's stalls and the emulator's own overruns (a device on its own hardware would not
have them), and names a bridge fault that came within 0.3 s of a stall of either of
40 ms or more: the machine stalled (the scheduler, the VM), not only the loop's process.
"""

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

from pneumrac_ros import bags
from pneumrac_ros.analysis import compute_metrics
from pneumrac_ros.core import params as core_params
from pneumrac_ros.experiments.processes import _env, free_udp_ports, node_command, stop_processes

CONTROLLERS = ('force_controller', 'mrac_controller', 'reference_generator')

#: The probe: a process of its own, no part of the loop, that sleeps 2 ms at a time and
#: prints every wake-up that came more than PROBE_GAP_S late. A stall it shares with the
#: loop is the machine's (the scheduler, the VM), not the loop's.
PROBE_GAP_S = 0.02
PROBE_CODE = '''
import sys, time
gap = float(sys.argv[1])
last = time.monotonic()
while True:
    time.sleep(0.002)
    now = time.monotonic()
    if now - last > gap:
        print(f"gap end={now:.6f} ms={(now - last) * 1e3:.1f}", flush=True)
    last = now
'''
#: A fault is counted as the machine's when the probe or the emulator stalled this long
#: within FAULT_WINDOW_S before it (the bridge's watchdogs fire at the end of a stall).
MACHINE_STALL_S = 0.04
FAULT_WINDOW_S = (0.3, 0.05)




def _pneumrac():
    exe = node_command('pneumrac')
    return [sys.executable, '-m', 'pneumrac_ros.cli'] if exe[0] == sys.executable else exe


def _log_matches(text, pattern):
    """The matches of ``pattern`` at the start of the lines of a log's ``text``."""
    return [m for m in map(re.compile(pattern).match, text.splitlines()) if m]


def _emulator_events(text):
    """[(monotonic s, device t, name)] of the emulator's event lines."""
    return [(float(m.group(1)), float(m.group(2)), m.group(3))
            for m in _log_matches(text, r'event mono=([0-9.]+) t=([0-9.]+) (\w+)')]


def _emulator_overruns(text):
    """[(end, length)] of the emulator's overruns (it fell behind its own clock), monotonic s."""
    return [(float(m.group(1)), float(m.group(2)))
            for m in _log_matches(text, r'event mono=([0-9.]+) t=[0-9.]+ overrun late=([0-9.]+)')]


def _probe_gaps(text):
    """[(end, length)] of the probe's late wake-ups, monotonic s."""
    return [(float(m.group(1)), float(m.group(2)) * 1e-3)
            for m in _log_matches(text, r'gap end=([0-9.]+) ms=([0-9.]+)')]


def _fault_times(loop_log, wall_to_mono):
    """[(monotonic s, fault name)] of the bridge's FAULT lines (ROS log stamps are wall time)."""
    return [(float(m.group(1)) - wall_to_mono, m.group(2))
            for m in re.finditer(r'\[(?:ERROR|FATAL)\] \[([0-9.]+)\] \[[^\]]*\]: FAULT (\w+)', loop_log)]


def _machine_stall(t_fault, stalls):
    """The longest of ``stalls`` [(end, length)] that overlaps the window before t_fault."""
    lo, hi = t_fault - FAULT_WINDOW_S[0], t_fault + FAULT_WINDOW_S[1]
    hits = [length for end, length in stalls if end >= lo and end - length <= hi]
    return max(hits, default=0.0)


def one_run(args, env, folder, k):
    bridge_port, device_port = free_udp_ports(2)
    ports = ['-p', f'hardware_bridge:bind_port:={bridge_port}',
             '-p', f'hardware_bridge:device_port:={device_port}']
    hardware = core_params.config_path('hardware.yaml')
    files = [core_params.config_path('paper.yaml'), core_params.scenario_path('step_60mm'), hardware]
    bag = os.path.join(folder, f'run{k}')
    logs = {name: open(os.path.join(folder, f'run{k}_{name}.log'), 'w+')
            for name in ('emulator', 'loop', 'recorder')}
    emu_cmd = _pneumrac() + ['emulate-device', '--scenario', 'step_60mm',
                             '--bind', f'127.0.0.1:{device_port}', '--bridge', f'127.0.0.1:{bridge_port}',
                             '--drop', str(args.drop), '--corrupt', str(args.corrupt),
                             '--duplicate', str(args.duplicate), '--seed', str(k + 1)]
    if args.emulator_priority:
        emu_cmd += ['--priority', str(args.emulator_priority)]
    procs = [subprocess.Popen(emu_cmd, env=env, stdout=logs['emulator'], stderr=subprocess.STDOUT)]
    probe_path = os.path.join(folder, f'run{k}_probe.log')
    probe = None
    if args.probe:
        with open(probe_path, 'w') as probe_out:     # the child keeps its own descriptor
            probe = subprocess.Popen([sys.executable, '-c', PROBE_CODE, repr(PROBE_GAP_S)],
                                     stdout=probe_out, stderr=subprocess.STDOUT)
    chrt = ['chrt', '-f', str(args.priority)] if args.priority else []
    try:
        time.sleep(3.0)                       # the device streams before the loop takes over
        if not args.in_process_recorder:
            procs.append(subprocess.Popen(
                node_command('bag_recorder') + ['--ros-args', '-p', f'path:={bag}', '-p', 'mode:=realtime'],
                env=env, stdout=logs['recorder'], stderr=subprocess.STDOUT))
        time.sleep(1.0)
        if args.separate:
            loop = [chrt + node_command('hardware_bridge') + ['--ros-args', '--params-file', hardware]
                    + ports]
            for name in CONTROLLERS:
                cmd = node_command(name) + ['--ros-args']
                for f in files:
                    cmd += ['--params-file', f]
                loop.append(chrt + cmd + ['-p', f'duration:={args.duration!r}'])
            for cmd in loop:
                procs.append(subprocess.Popen(cmd, env=env, stdout=logs['loop'], stderr=subprocess.STDOUT))
        else:
            record = ['--bag', bag] if args.in_process_recorder else ['--no-bag']
            cmd = chrt + _pneumrac() + ['bringup', '--hardware', *record, '--scenario', 'step_60mm',
                                        '--duration', str(args.duration), '--ros-args'] + ports
            procs.append(subprocess.Popen(cmd, env=env, stdout=logs['loop'], stderr=subprocess.STDOUT))
        start = time.monotonic()
        frozen_at = None
        end = start + args.duration + 15.0
        while time.monotonic() < end:
            if not args.separate and procs[-1].poll() is not None:
                break
            if args.separate and time.monotonic() - start > args.duration + 5.0:
                break
            if args.freeze and frozen_at is None and time.monotonic() - start > 10.0:
                frozen_at = time.monotonic()
                for p in procs[2:]:
                    os.kill(p.pid, signal.SIGSTOP)
                time.sleep(1.0)
                break
            time.sleep(0.1)
    finally:
        if args.freeze:
            for p in procs[2:]:
                if p.poll() is None:
                    os.kill(p.pid, signal.SIGCONT)
        stop_processes(procs[2:] + procs[1:2] + procs[:1])
        if probe is not None:
            stop_processes([probe])
        for f in logs.values():
            f.flush()
    logs['loop'].seek(0)
    loop_log = logs['loop'].read()
    logs['emulator'].seek(0)
    emu_log = logs['emulator'].read()
    for f in logs.values():
        f.close()
    faults = sorted(set(re.findall(r'FAULT (\w+)', loop_log)))
    # stalls of the machine: the probe's, and the emulator's own overruns (a device on its
    # own hardware would not have them); the bridge's faults, and which of them fell in one
    wall_to_mono = time.time() - time.monotonic()
    probe_gaps = []
    if args.probe:
        with open(probe_path, encoding='utf-8') as f:
            probe_gaps = _probe_gaps(f.read())
    emu_late = _emulator_overruns(emu_log)
    machine = [g for g in probe_gaps + emu_late if g[1] >= MACHINE_STALL_S]
    fault_events = _fault_times(loop_log, wall_to_mono)
    machine_faults = [name for t, name in fault_events if _machine_stall(t, machine) > 0.0]
    probe_max = max((g[1] for g in probe_gaps), default=0.0)
    m = re.search(r'loop latency \(sample sent -> its command received\) p50 ([0-9.]+) ms, p99 ([0-9.]+) ms',
                  emu_log)
    p50, p99 = (float(m.group(1)), float(m.group(2))) if m else (None, None)   # no paired commands
    try:
        data = bags.first_row_per_t(bags.read_bag(bag).arrays)
        metrics = compute_metrics(data)
        sse = metrics.get('steady_state_error_mm')
    except (bags.BagError, OSError) as exc:
        sse, metrics = None, {'error': str(exc)}
    freeze_s = None
    if frozen_at is not None:
        safe = [e for e in _emulator_events(emu_log) if e[2] == 'safe_on' and e[0] >= frozen_at]
        freeze_s = safe[0][0] - frozen_at if safe else None
    return dict(sse=sse, faults=faults, p50=p50, p99=p99, freeze_s=freeze_s,
                machine_faults=machine_faults, probe_gaps=len(probe_gaps), probe_max=probe_max,
                emulator_late_max=max((g[1] for g in emu_late), default=0.0))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=10)
    ap.add_argument('--duration', type=float, default=20.0, help='s of the scenario per run')
    ap.add_argument('--separate', action='store_true', help='the loop as four processes')
    ap.add_argument('--drop', type=float, default=0.0)
    ap.add_argument('--corrupt', type=float, default=0.0)
    ap.add_argument('--duplicate', type=float, default=0.0)
    ap.add_argument('--priority', type=int, default=0, help='SCHED_FIFO priority of the loop (chrt)')
    ap.add_argument('--emulator-priority', type=int, default=0,
                    help='SCHED_FIFO priority of the emulator (its --priority; 0: normal scheduling)')
    ap.add_argument('--in-process-recorder', action='store_true',
                    help="composed: the loop's process records the bag itself (bringup --bag), no "
                         'recorder process')
    ap.add_argument('--freeze', action='store_true', help='SIGSTOP the loop after 10 s; time the safe state')
    ap.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', '43')))
    ap.add_argument('--keep', action='store_true', help='keep the bags and logs')
    ap.add_argument('--no-probe', dest='probe', action='store_false',
                    help='no stall probe process beside the loop')
    args = ap.parse_args(argv)
    env = _env()
    env['ROS_DOMAIN_ID'] = str(args.domain)
    folder = tempfile.mkdtemp(prefix='pneumrac_hil_')
    if args.in_process_recorder and args.separate:
        ap.error('--in-process-recorder is for the composed loop')
    kind = 'separate processes' if args.separate else 'composed'
    if args.in_process_recorder:
        kind += ', the loop recording its own bag'
    faults = ', '.join(f'--{k} {getattr(args, k)}' for k in ('drop', 'corrupt', 'duplicate')
                       if getattr(args, k))
    print(f'HIL step_60mm, {kind}{", " + faults if faults else ""}'
          f'{f", SCHED_FIFO {args.priority}" if args.priority else ", normal scheduling"}'
          f'{f", emulator at SCHED_FIFO {args.emulator_priority}" if args.emulator_priority else ""}: '
          f'{args.runs} runs of {args.duration:g} s (logs in {folder})')
    results = []
    for k in range(args.runs):
        r = one_run(args, env, folder, k)
        results.append(r)
        sse = f"{r['sse']:.4f} mm" if r['sse'] is not None else 'no steps'
        freeze = f", frozen -> device safe in {r['freeze_s'] * 1e3:.0f} ms" if r['freeze_s'] is not None else ''
        latency = (f"p50 {r['p50']:.2f} ms, p99 {r['p99']:.2f} ms" if r['p99'] is not None
                   else 'none (the emulator saw no command answer a sample)')
        machine = ''
        if args.probe:
            machine = (f"; probe: {r['probe_gaps']} stalls > {PROBE_GAP_S * 1e3:.0f} ms"
                       + (f" (max {r['probe_max'] * 1e3:.0f} ms)" if r['probe_gaps'] else ''))
        if r['emulator_late_max'] > 0.0:
            machine += f"; emulator {r['emulator_late_max'] * 1e3:.0f} ms late"
        if r['machine_faults']:
            machine += f" (in a machine stall: {', '.join(r['machine_faults'])})"
        print(f"  run {k + 1}: steady-state error (worst step) {sse}; faults: "
              f"{', '.join(r['faults']) or 'none'}; emulator loop latency {latency}{machine}{freeze}",
              flush=True)
    p99 = sorted(r['p99'] for r in results if r['p99'] is not None)
    p99_text = f'{p99[0]:.2f}-{p99[-1]:.2f} ms' if p99 else 'none (no paired commands)'
    if args.freeze:
        # the freeze is meant to fault the bridge (command_timeout): the figure is the time
        # from SIGSTOP to the device's safe state, against 2 x command_timeout_s
        files = [core_params.config_path('paper.yaml'), core_params.config_path('hardware.yaml')]
        limit = 2.0 * core_params.load_params(files)['hardware_bridge']['command_timeout_s']
        took = [r['freeze_s'] for r in results]
        safe = [t for t in took if t is not None and t <= limit]
        worst = max((t for t in took if t is not None), default=float('nan'))
        print(f'{len(safe)} of {len(results)} frozen runs: device safe within {limit * 1e3:.0f} ms '
              f'(2 x command_timeout_s); worst {worst * 1e3:.0f} ms')
    else:
        ok = [r for r in results if r['sse'] is not None and r['sse'] < (0.1 if faults else 0.05)
              and not r['faults']]
        faulted = [r for r in results if r['faults']]
        in_stall = [r for r in faulted if r['machine_faults']]
        print(f'{len(ok)} of {len(results)} runs below {0.1 if faults else 0.05} mm without a fault; '
              f'emulator p99 {p99_text}'
              + (f'; {len(in_stall)} of the {len(faulted)} faulted runs faulted in a stall of the '
                 f'machine (the probe or the emulator >= {MACHINE_STALL_S * 1e3:.0f} ms)' if faulted else ''))
    if not args.keep:
        shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
