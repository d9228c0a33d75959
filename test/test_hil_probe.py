"""benchmarks/hil_loop.py's stall probe: it runs, and a fault is put down to the machine only
when a stall of the machine overlaps the moments before it."""

import os
import signal
import subprocess
import sys
import time

from conftest import benchmark_module, only_stall_faults


def test_the_probe_reports_a_stall_it_was_put_through(tmp_path):
    H = benchmark_module('hil_loop')
    out = tmp_path / 'probe.log'
    with open(out, 'w') as f:
        probe = subprocess.Popen([sys.executable, '-c', H.PROBE_CODE, '0.02'], stdout=f)
        try:
            time.sleep(0.5)
            os.kill(probe.pid, signal.SIGSTOP)   # a stall of the probe of 0.3 s at least
            time.sleep(0.3)
            os.kill(probe.pid, signal.SIGCONT)
            time.sleep(0.3)
        finally:
            probe.terminate()
            probe.wait()
    gaps = H._probe_gaps(out.read_text())
    assert any(length >= 0.3 for _end, length in gaps), gaps


def test_a_fault_counts_as_the_machines_only_within_its_window():
    H = benchmark_module('hil_loop')
    log = ('[WARN] [1000.000000] [hardware_bridge]: safe state: waiting for valve commands\n'
           '[ERROR] [1010.500000] [hardware_bridge]: FAULT command_timeout: no valve command for 0.136 s\n'
           '[ERROR] [1020.000000] [hardware_bridge]: FAULT internal_error: the safety loop stalled\n')
    faults = H._fault_times(log, wall_to_mono=1000.0)
    assert faults == [(10.5, 'command_timeout'), (20.0, 'internal_error')]
    # a stall of 80 ms that ended 0.1 s before the first fault; none near the second
    stalls = [(10.4, 0.08), (15.0, 0.2)]
    assert H._machine_stall(10.5, stalls) == 0.08
    assert H._machine_stall(20.0, stalls) == 0.0
    # one that ended after the window, but began inside it, counts too
    assert H._machine_stall(30.0, [(30.2, 0.2)]) == 0.2
    assert H._machine_stall(30.0, [(29.5, 0.1)]) == 0.0


def test_the_emulators_event_lines_and_overruns_are_read():
    H = benchmark_module('hil_loop')
    log = ('event mono=100.5 t=0.000000 start bind=127.0.0.1:1 bridge=127.0.0.1:2 rate=1000\n'
           'event mono=105.0 t=4.500000 overrun late=0.0866\n'
           'emulate-device: 24744 steps; 2 overruns\n'
           'event mono=105.1 t=4.600000 safe_on reason=host_safe_flag\n')
    assert H._emulator_events(log) == [(100.5, 0.0, 'start'), (105.0, 4.5, 'overrun'),
                                       (105.1, 4.6, 'safe_on')]
    assert H._emulator_overruns(log) == [(105.0, 0.0866)]


def test_only_stall_faults_tells_a_stall_from_any_other_fault():
    stall = ('[ERROR] [1.0] [hardware_bridge]: FAULT internal_error: the safety loop stalled for 0.113 s\n'
             '[ERROR] [1.0] [hardware_bridge]: FAULT sensor_timeout: no sensor frame for 0.113 s\n'
             '[ERROR] [1.0] [hardware_bridge]: FAULT command_timeout: no valve command for 0.112 s\n')
    assert only_stall_faults(stall)
    assert only_stall_faults('FAULT, safe state until ~/clear_fault: sensor_timeout: no sensor frame')
    assert not only_stall_faults('[INFO] [1.0] [hardware_bridge]: running')           # no fault
    assert not only_stall_faults(stall + 'FAULT position_limit: x = 45.7 mm above soft_position_max')
    assert not only_stall_faults('FAULT internal_error: the monitor process is gone')
