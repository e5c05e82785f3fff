"""Tier 1: belt_sweep (grid parsing, parallel runs, CSV == direct simulate, progress, plots)."""

import io
import json
import math

from belt_analysis import sweep
from belt_core.controllers import make_controller
from belt_analysis.metrics import metric_names
from belt_analysis.metrics import metrics_of
from belt_analysis.plots import png_size
from belt_core.scenario import paper_scenario
from belt_core.simulate import simulate
import pytest

DURATION = 1.5  # s: short runs keep the test fast; the CSV check is exact anyway


def _cell(text):
    if text == '':
        return None
    if text in ('True', 'False'):
        return text == 'True'
    try:
        return float(text)
    except ValueError:
        return text


@pytest.fixture(scope='module')
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp('sweep')
    err = io.StringIO()
    import contextlib
    with contextlib.redirect_stderr(err):
        rc = sweep.main(['--grid', 'mu=0.5,6', '--grid', 'horizon=5,20', '--controllers',
                         'mpc:paper,smc:paper', '--duration', str(DURATION), '--workers', '2',
                         '--out', str(out), '--curves'])
    return rc, out, err.getvalue()


def test_sweep_runs_and_prints_progress(swept):
    rc, out, err = swept
    assert rc == 0
    # 2 mu x 2 horizons for the MPC; the SMC has no horizon: 2 points, duplicates dropped
    assert 'belt_sweep: 6 points on 2 worker(s)' in err
    assert 'belt_sweep: [####################] 6/6 points (100 %)' in err
    rows = sweep.read_csv(out / 'sweep.csv')
    assert len(rows) == 6
    assert [r['controller'] for r in rows].count('smc:paper') == 2
    assert all(r['horizon'] == '' for r in rows if r['kind'] == 'smc')
    cols = list(rows[0])
    assert cols[:8] == list(sweep.CSV_CONTEXT) and set(metric_names()) <= set(cols)
    spec = json.loads((out / 'sweep.json').read_text())
    assert spec['grid'] == {'mu': ['0.5', '6'], 'horizon': ['5', '20']}


@pytest.mark.parametrize('kind, preset, mu, overrides', [
    ('mpc', 'paper', 6.0, {'horizon': 20}),
    ('smc', 'paper', 0.5, {}),
])
def test_csv_matches_direct_simulation(swept, kind, preset, mu, overrides):
    """Two grid points of the CSV equal simulate() called directly (floats written as repr)."""
    _, out, _ = swept
    rows = sweep.read_csv(out / 'sweep.csv')
    row = next(r for r in rows if r['kind'] == kind and float(r['mu']) == mu
               and (not overrides or int(float(r['horizon'])) == overrides['horizon']))
    sc = paper_scenario(mu=mu, duration=DURATION)
    res = simulate(sc, make_controller(kind, preset, sc.plant, **overrides))
    ref = metrics_of(res).as_dict()
    for name in metric_names():
        got = _cell(row[name])
        want = ref[name]
        if want is None:
            assert got is None, name
        elif isinstance(want, float):
            assert got == pytest.approx(want, rel=1e-12, abs=1e-15), name
        else:
            assert got == want, name
    assert float(row['ts']) == res.ctrl_ts and float(row['duration']) == DURATION


def test_sweep_plots_are_png(swept):
    _, out, _ = swept
    for name in ('sweep_metrics.png', 'curves_alpha.png', 'curves_alpha_dot.png',
                 'curves_u.png'):
        w, h = png_size(out / name)
        assert w >= 400 and h >= 250 and (out / name).stat().st_size > 10_000


def test_bad_grid_is_a_clear_error(capsys, tmp_path):
    assert sweep.main(['--grid', 'bogus=1,2', '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--grid key 'bogus' is not a plant, scenario or mpc parameter" in err
    assert 'horizon' in err and 'Traceback' not in err
    assert sweep.main(['--grid', 'mu', '--out', str(tmp_path)]) == 2
    assert 'use KEY=V1,V2' in capsys.readouterr().err
    assert sweep.main(['--grid', 'horizon=five', '--out', str(tmp_path)]) == 2
    assert 'not a valid int' in capsys.readouterr().err
    assert sweep.main(['--controllers', 'mpc:nope', '--out', str(tmp_path)]) == 2
    assert 'preset must be one of' in capsys.readouterr().err


def test_invalid_point_is_reported_not_raised():
    """A value the params reject (horizon 0) becomes a row with an error message."""
    pts = sweep.build_points({'horizon': ['0']}, [('mpc', 'paper')],
                             base={'duration': 0.1})
    rows, _ = sweep.run_sweep(pts, workers=1, progress=sweep.Progress(1, io.StringIO()))
    assert 'horizon' in rows[0]['error']


def test_progress_line_tty_and_log():
    class Tty(io.StringIO):
        def isatty(self):
            return True
    s = Tty()
    p = sweep.Progress(3, s, min_interval=0.0)
    for _ in range(3):
        p.update()
    text = s.getvalue()
    assert text.count('\r') == 3 and text.endswith('3/3 points (100 %), ' + text.split(', ')[-1])
    assert text.endswith('s\n')
    log = io.StringIO()
    p = sweep.Progress(2, log, min_interval=math.inf)
    p.update()
    p.update()
    assert log.getvalue().count('\n') == 2  # first and last updates are always shown


def test_presets_are_valid():
    for name, p in sweep.PRESETS.items():
        ctrls = sweep.parse_controllers(p['controllers'])
        grid = {k: v.split(',') for k, v in p['grid'].items()}
        assert sweep.build_points(grid, ctrls), name
