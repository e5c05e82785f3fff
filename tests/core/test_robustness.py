"""The robustness study (belt_sweep --preset robustness): draws, determinism, summary."""

import math

from belt_analysis import robustness as rb
from belt_analysis import sweep
from belt_analysis.metrics import compute_metrics
from belt_core.controllers import make_controller
from belt_core.disturbance import Disturbance
from belt_core.scenario import paper_scenario
from belt_core.simulate import simulate
import numpy as np
import pytest

STUDY = rb.SETS['paper']
TINY = rb.StudySet('paper', STUDY.x0, 3.0, 2.0, 1.0, 0.01, (1e-3, 1e-2))


def test_draws_seeded_bounded_and_cover_every_delay():
    ds = [rb.draw(STUDY, 5, i, 0.3, 3) for i in range(200)]
    assert ds == [rb.draw(STUDY, 5, i, 0.3, 3) for i in range(200)]  # same seed, same draws
    assert ds != [rb.draw(STUDY, 6, i, 0.3, 3) for i in range(200)]
    f = np.array([[d['factors'][k] for k in rb.FACTORS] for d in ds])
    assert f.min() >= 0.7 and f.max() <= 1.3
    # 200 uniform draws on [0.7, 1.3]: the extremes come within 0.02 of the ends (P > 0.999)
    assert f.min() < 0.72 and f.max() > 1.28
    assert {d['delay_ticks'] for d in ds} == {0, 1, 2, 3}
    assert {d['load'] for d in ds} == {1.0, -1.0}


def test_zero_spread_run_is_the_simulator_run():
    """spread 0, no delay: the study's row is simulate() of the paper plant with the load."""
    d = rb.draw(TINY, 0, 0, 0.0, 0)
    row = rb.run_one(('smc:tuned', TINY, d))
    sc = paper_scenario(duration=3.0).replace(
        disturbance=Disturbance(load_step_torque=d['load'], load_step_time=2.0),
        noise=rb.scenario_of(TINY, d).noise, seed=d['noise_seed'])
    res = simulate(sc, make_controller('smc', 'tuned', sc.plant))
    whole = compute_metrics(res.t, res.x, res.u)
    pre = compute_metrics(res.t[:2001], res.x[:2001], res.u[:2001])
    assert row['iae'] == whole.iae and row['tv_u'] == whole.tv_u  # same run, same numbers
    assert row['settle_alpha_rel'] == pre.settle_alpha_rel


def test_input_delay_shifts_the_applied_torque():
    """Scenario.input_delay_ticks = d: the command of tick k acts from tick k + d on."""
    sc = paper_scenario(duration=0.2)
    ctrl = make_controller('smc', 'tuned', sc.plant)
    for d in (1, 3):
        res = simulate(sc.replace(input_delay_ticks=d), ctrl)
        m = 10  # ticks per control period (10 ms / 1 ms)
        assert np.all(res.u[:d] == 0.0)
        for j in range(res.u_cmd.size - 1):
            seg = res.u[j * m + d:(j + 1) * m + d]
            assert np.all(seg == res.u_cmd[j]), (d, j)


def test_study_deterministic_and_summary_statistics():
    tasks = rb.tasks_of(TINY, ['open', 'smc:paper', 'smc:tuned'], 4, 3, 0.3, 3)
    rows = rb.run_study(tasks, workers=1, progress=sweep.Progress(len(tasks), min_interval=1e9))
    again = rb.run_study(tasks, workers=2,
                         progress=sweep.Progress(len(tasks), min_interval=1e9))
    strip = (lambda rs: [{k: v for k, v in r.items() if k != 'wall_s'} for r in rs])
    assert strip(rows) == strip(again)  # seeded: one process or a pool, the same rows
    summary = rb.summarize(rows, ['open', 'smc:paper', 'smc:tuned'])
    for s in summary:
        rs = [r for r in rows if r['controller'] == s['controller']]
        assert s['runs'] == 4 and s['errors'] == 0
        settle = np.array([math.nan if r['settle_alpha_rel'] is None else r['settle_alpha_rel']
                           for r in rs])
        assert s['fail_fraction'] == pytest.approx(np.mean(np.isnan(settle)), abs=0)
        iae = np.array([r['iae'] for r in rs])
        assert s['iae_median'] == pytest.approx(np.median(iae), rel=1e-12)
        assert s['iae_p90'] == pytest.approx(np.percentile(iae, 90), rel=1e-12)
    by = {s['controller']: s for s in summary}
    # 3 s runs, load at 2 s: the open loop (3.9 s nominal, decay rate mu <= 1.3 1/s) cannot
    # settle within 2 s, the tuned SMC (0.9 s nominal, +-30 % mismatch) does in most draws
    assert by['open']['fail_fraction'] == 1.0
    assert by['smc:tuned']['fail_fraction'] <= 0.5
    assert by['open']['peak_abs_u_median'] == 0.0
    table = rb.format_summary(summary)
    assert '| `smc:tuned` |' in table and '100.0 % of 4' in table


def test_cli_through_belt_sweep(tmp_path, capsys):
    code = sweep.main(['--preset', 'robustness', '--draws', '2', '--controllers',
                       'open,smc:tuned', '--workers', '1', '--out', str(tmp_path)])
    assert code == 0
    out = tmp_path / 'paper'
    assert (out / 'robustness.csv').is_file() and (out / 'summary.md').is_file()
    assert (out / 'box_iae.png').stat().st_size > 1000
    assert sweep.main(['--preset', 'robustness', '--controllers', 'mpc:nope']) == 2
    assert 'preset must be one of' in capsys.readouterr().err


def test_delay_compensated_variants_plug_in():
    """'+dc' wraps the preset in belt_core.delay.compensated, told the drawn delay."""
    assert 'smc:tuned+dc' in rb.default_controllers(STUDY)
    assert 'mpc:wrist_belt' not in rb.default_controllers(STUDY)  # made for the other set
    d0 = rb.draw(TINY, 0, 0, 0.3, 0)  # no delay: the compensator is the controller itself
    a, b = rb.run_one(('smc:tuned', TINY, d0)), rb.run_one(('smc:tuned+dc', TINY, d0))
    assert a['iae'] == b['iae'] and a['tv_u'] == b['tv_u']
    d3 = dict(d0, delay_ticks=3)
    plain, comp = rb.run_one(('smc:tuned', TINY, d3)), rb.run_one(('smc:tuned+dc', TINY, d3))
    assert not plain['error'] and not comp['error'] and plain['iae'] != comp['iae']
