"""``pneumrac plot`` and ``pneumrac export``: the paper's figures and CSV files of real sim bags."""

import csv
import struct

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from pneumrac_ros import bags, contract
from pneumrac_ros.analysis import export, plots
from pneumrac_ros.bags import BagWriter
from pneumrac_ros.cli import main
from pneumrac_ros.core import params as P
from pneumrac_ros.core import runner

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def _sim(name, duration):
    values, _ = P.scenario_params(name)
    return runner.run(values, duration=duration)


@pytest.fixture(scope='module')
def step_bag(tmp_path_factory):
    """5 s of step_60mm (up at 0.5 s, down at 2.5 s, up at 4.5 s), every topic."""
    path = tmp_path_factory.mktemp('step') / 'step_60mm'
    bags.write_arrays(path, _sim('step_60mm', 5.0))
    return path


def _parameter_event(name, value, sec):
    types = bags.typestore().types
    pv = types['rcl_interfaces/msg/ParameterValue'](
        type=3, bool_value=False, integer_value=0, double_value=value, string_value='',
        byte_array_value=np.zeros(0, np.uint8), bool_array_value=np.zeros(0, bool),
        integer_array_value=np.zeros(0, np.int64), double_array_value=np.zeros(0, np.float64),
        string_array_value=[])
    return types[bags.PARAMETER_EVENT](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=0), node='/mrac_controller',
        new_parameters=[], changed_parameters=[types['rcl_interfaces/msg/Parameter'](
            name=name, value=pv)], deleted_parameters=[])


def _write_with_events(path, arrays, events):
    """A lockstep-like bag (log time = t) of ``arrays`` plus /parameter_events."""
    with BagWriter(path) as w:
        w.add_connection('/parameter_events', bags.PARAMETER_EVENT)
        for stamp, msg in events:
            w.write_raw('/parameter_events', msg, stamp)
        for topic, a in arrays.items():
            for row in a:
                w.write(topic, row, int(round(row[0] * 1e9)))
    return path


def _png_size(path):
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC
    assert head[12:16] == b'IHDR'
    return struct.unpack('>II', head[16:24])


# ----------------------------------------------------------------------------- plot

def test_plot_step_bag_draws_fig5_and_force_figure(step_bag, tmp_path):
    result = plots.plot_bag(step_bag, tmp_path / 'fig')
    names = [f.name for f in result.files]
    assert names == ['fig5_step.png', 'force_tracking.png', 'index.md']
    assert result.kind == 'step' and result.figure == 'Fig. 5'
    assert result.skipped == []
    # 3 x 3 panels of 5 x 3.2 in at 100 dpi (Agg canvas), 2 x 2 of 6.5 x 3.2 in.
    assert _png_size(tmp_path / 'fig' / 'fig5_step.png') == (1500, 960)
    assert _png_size(tmp_path / 'fig' / 'force_tracking.png') == (1300, 640)
    for f in result.files[:-1]:
        assert f.stat().st_size > 20_000
    index = (tmp_path / 'fig' / 'index.md').read_text()
    assert '![' in index and 'fig5_step.png' in index and 'Fig. 5' in index


def test_plot_payload_and_sine_and_force_layouts(step_bag, tmp_path):
    # The payload layout of the same kind of run (forced), Fig. 8.
    result = plots.plot_bag(step_bag, tmp_path / 'f8', payload=True)
    assert [f.name for f in result.files][0] == 'fig8_step_payload.png'
    sine = tmp_path / 'sine_0p5hz'
    bags.write_arrays(sine, _sim('sine_0p5hz', 4.5))
    result = plots.plot_bag(sine, tmp_path / 'f6')
    assert result.kind == 'sine' and result.figure == 'Fig. 6'
    assert [f.name for f in result.files] == ['fig6_sine_0p5hz.png', 'force_tracking.png',
                                              'index.md']
    force = tmp_path / 'force_1hz'
    bags.write_arrays(force, _sim('force_1hz', 3.0))
    result = plots.plot_bag(force, tmp_path / 'f4')
    assert result.kind == 'force' and result.figure == 'Fig. 4'
    assert [f.name for f in result.files] == ['fig4a_force_1hz.png', 'index.md']
    assert result.skipped == []      # no reference/MRAC is expected in a force run
    with pytest.raises(plots.PlotError, match='figure 5 is a step run'):
        plots.plot_bag(force, tmp_path / 'bad', figure='5')


def test_plot_marks_gain_changes_from_parameter_events(tmp_path):
    arrays = _sim('step_60mm', 3.0)
    bag = _write_with_events(tmp_path / 'gains', arrays,
                             [(1_500_000_000, _parameter_event('kp', 5000.0, 1)),
                              (2_250_000_000, _parameter_event('gamma2', 40.0, 2))])
    result = plots.plot_bag(bag, tmp_path / 'fig')
    assert result.events == [(1.5, 'kp=5000'), (2.25, 'gamma2=40')]
    index = (tmp_path / 'fig' / 'index.md').read_text()
    assert '`kp=5000`' in index and 't = 1.500 s' in index
    assert (tmp_path / 'fig' / 'fig5_step.png').stat().st_size > 20_000


def test_plot_with_missing_topics_draws_the_rest_and_says_what_was_skipped(tmp_path, capsys):
    arrays = _sim('step_60mm', 3.0)
    bag = tmp_path / 'partial'
    bags.write_arrays(bag, {t: arrays[t] for t in (contract.STATE, contract.REFERENCE)})
    assert main(['plot', str(bag), '--out', str(tmp_path / 'fig')]) == 0
    out = capsys.readouterr().out
    assert 'fig5_step.png' in out and 'force_tracking.png' in out
    assert 'skipped: Fig. 5 (i) negative direction Coulomb friction estimation: needs ' \
           '/pneumrac/mrac/state (not in the bag)' in out
    assert 'needs /pneumrac/valve_cmd' in out and 'needs /pneumrac/force/state' in out
    assert 'Not drawn' in (tmp_path / 'fig' / 'index.md').read_text()


# ----------------------------------------------------------------------------- export

def test_export_round_trip_full_precision(step_bag, tmp_path, capsys):
    assert main(['export', str(step_bag), '--csv', str(tmp_path / 'csv')]) == 0
    printed = capsys.readouterr().out.split()
    data = bags.read_bag(step_bag)
    assert sorted(printed) == sorted(str(tmp_path / 'csv' / export.csv_name(t))
                                     for t in data.arrays)
    assert export.csv_name(contract.MRAC_STATE) == 'pneumrac_mrac_state.csv'
    for topic, a in data.arrays.items():
        with open(tmp_path / 'csv' / export.csv_name(topic), newline='') as f:
            rows = list(csv.reader(f))
        assert tuple(rows[0]) == contract.FIELDS[topic] == data.labels[topic]
        back = np.array([[float(v) for v in r] for r in rows[1:]])
        assert_array_equal(back, a)      # bit for bit: repr round-trips float64
    # With stamps: the log times as a first column.
    files = export.export_csv(step_bag, tmp_path / 'csv2', stamps=True)
    with open(files[0], newline='') as f:
        rows = list(csv.reader(f))
    topic = next(iter(data.arrays))
    assert rows[0][0] == 'log_time_ns'
    assert_array_equal(np.array([int(r[0]) for r in rows[1:]]), data.stamps[topic])


def test_export_writes_parameter_events(tmp_path):
    arrays = {contract.REFERENCE: np.array([[0.0, 0.0], [1.0, 0.01], [2.0, 0.01]])}
    bag = _write_with_events(tmp_path / 'ev', arrays,
                             [(1_000_000_000, _parameter_event('kv', 150.25, 1))])
    files = export.export_csv(bag, tmp_path / 'csv')
    assert [f.name for f in files] == ['pneumrac_reference.csv', 'parameter_events.csv']
    with open(files[1], newline='') as f:
        rows = list(csv.reader(f))
    assert rows == [['log_time_ns', 'stamp_ns', 'node', 'event', 'name', 'value'],
                    ['1000000000', '1000000000', '/mrac_controller', 'changed', 'kv', '150.25']]


# ----------------------------------------------------------------------------- bad input

def _no_pneumrac_topics(path):
    with BagWriter(path) as w:
        w.add_connection('/parameter_events', bags.PARAMETER_EVENT)
        w.write_raw('/parameter_events', _parameter_event('kp', 1.0, 0), 1)
    return path


@pytest.mark.parametrize('command', [['plot', '{bag}', '--out', '{out}'],
                                     ['export', '{bag}', '--csv', '{out}']])
@pytest.mark.parametrize('case', ['missing', 'not_a_bag', 'no_topics', 'text_file'])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, command, case):
    if case == 'missing':
        bag, expect = tmp_path / 'nope', 'no such file or directory'
    elif case == 'not_a_bag':
        bag = tmp_path / 'folder'
        bag.mkdir()
        (bag / 'notes.txt').write_text('hello')
        expect = 'not a rosbag2 bag'
    elif case == 'text_file':
        bag = tmp_path / 'notes.txt'
        bag.write_text('hello')
        expect = 'not a rosbag2 bag'
    else:
        bag, expect = _no_pneumrac_topics(tmp_path / 'events_only'), 'none of the pneumrac topics'
    argv = [a.format(bag=bag, out=tmp_path / 'out') for a in command]
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith('pneumrac: error: ') and expect in lines[0]
    assert 'Traceback' not in captured.err + captured.out
    assert not (tmp_path / 'out').exists() or not any((tmp_path / 'out').iterdir())


def test_plot_refuses_unwritable_output(step_bag, tmp_path, capsys):
    target = tmp_path / 'file'
    target.write_text('x')
    assert main(['plot', str(step_bag), '--out', str(target / 'sub')]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'cannot create the output folder' in err
