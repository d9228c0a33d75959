"""benchmarks/bench_plant.py: the bench plant over noise seeds (its plumbing; the figures are
in the README)."""

import math

from conftest import benchmark_module


def test_each_scenario_runs_once_per_noise_seed_and_the_seed_matters():
    B = benchmark_module('bench_plant')
    table = B.run(2, jobs=1)
    assert list(table) == [s for s, _key in B.ROWS]
    for scenario, rows in table.items():
        assert [seed for seed, _v, _st in rows] == [1, 2]
        for _seed, value, status in rows:
            assert value is not None and math.isfinite(value) and value > 0.0, (scenario, rows)
            assert status in ('ok', 'limit cycle', 'soft limit', 'failed')
    # another noise sequence is another run: the figures differ
    (_, v1, _), (_, v2, _) = table['step_60mm']
    assert v1 != v2
