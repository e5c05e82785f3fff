"""belt_sim runs the paper scenario and prints the tables (a separate process, bounded time)."""

import json
import os
import subprocess
import sys

import numpy as np

from belt_analysis import paper
from belt_analysis.cli import main
from belt_analysis.metrics import compute_metrics

TIMEOUT = 180  # s: the full run takes seconds; the bound only stops a hang on a loaded machine


def _run(args, tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    return subprocess.run([sys.executable, '-m', 'belt_analysis.cli'] + args, capture_output=True,
                          text=True, timeout=TIMEOUT, cwd=tmp_path, env=env)


def test_belt_sim_paper_scenario_prints_tables_and_writes_results(tmp_path):
    out = tmp_path / 'out'
    proc = _run(['--out', str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = proc.stdout
    assert 'damping: physical (d = +1)' in text
    assert 'smc_paper 10 ms' in text and 'mpc_recommended 10 ms' in text
    for col in ('open_loop', 'smc_paper', 'smc_tuned', 'mpc_paper', 'mpc_recommended'):
        assert f'| {col} ' in text.splitlines()[next(i for i, ln in enumerate(
            text.splitlines()) if ln.startswith('| metric |'))]
    assert "Against the paper's claims" in text
    assert '| SMC angle stabilises at zero around 6.1 s' in text
    assert 'paper-faithful presets:' in text
    names = sorted(os.listdir(out))
    assert 'metrics.json' in names and 'metrics.csv' in names and 'paper_comparison.md' in names
    assert 'paper__smc_tuned.npz' in names and 'paper_mu2.5__mpc_paper_mu2.5.npz' in names
    with np.load(out / 'paper__smc_paper.npz') as z:
        assert z['x'].shape == (10001, 2) and z['u_cmd'].shape == (1000,)
        assert json.loads(str(z['controller_json']))['params']['lambda_'] == 0.5
        # the stored metrics are the metrics of the stored arrays
        m = compute_metrics(z['t'], z['x'], z['u'])
        assert json.loads(str(z['metrics_json']))['iae'] == m.iae
    data = json.loads((out / 'metrics.json').read_text())
    assert data['paper__smc_paper']['damping'] == 'physical'
    assert data['paper__smc_paper']['ts'] == 0.01


def test_belt_sim_options_in_process(capsys):
    assert main(['--duration', '2', '--controllers', 'open,smc:tuned', '--no-sweep',
                 '--damping', 'as_printed', '--ts', '0.005']) == 0
    text = capsys.readouterr().out
    assert 'damping: as_printed (d = -1)' in text and 'smc_tuned 5 ms' in text
    assert 'mpc_paper' not in text


def test_belt_sim_rejects_a_bad_controller_list(tmp_path):
    proc = _run(['--controllers', 'smc'], tmp_path)
    assert proc.returncode == 2 and 'kind:preset' in proc.stderr


def test_console_script_is_installed():
    assert os.path.exists(os.path.join(os.path.dirname(sys.executable), 'belt_sim'))


def test_every_claim_is_judged_with_the_full_run_keys():
    class M:
        def __getattr__(self, name):
            return 1.0

    runs = {k: M() for k in ('smc', 'mpc', *paper.SWEEP_KEYS.values())}
    rows = paper.compare(runs)
    # Every metric 1.0 (settling times 1 s, peaks 1, u(0) 1 N*m, the SMC - MPC differences
    # 0 s), judged by hand with the rules of paper.judge: 'about' is yes within
    # tol = max(abs_tol, 20 % of the claim), partly within 2.5 tol; 'within' is yes up to 1.1x
    # the claim, partly up to 2x; a 'diff' of 0 s has no sign, so no; mu_best is the first
    # sweep key of the tie (0.5), not 2.5.
    want = {
        'smc_angle_settle': 'no',         # 1 vs 6.1 s, tol 1.22
        'mpc_angle_settle': 'yes',        # 1 vs 1.2 s, tol 0.24
        'smc_vel_settle': 'no',           # 1 vs 3.7 s, tol 0.74
        'mpc_vel_settle': 'yes',
        'smc_torque_settle': 'no',        # 1 vs 5 s, tol 1
        'mpc_torque_settle': 'no',        # 1 vs 2.6 s, tol 0.52: off by 1.6 > 1.3
        'smc_angle_peak': 'partly',       # 1 vs 1.5 rad, tol 0.3: off by 0.5 <= 0.75
        'smc_angle_peak_time': 'yes',     # 1 vs 0.9 s, tol 0.2
        'smc_vel_max': 'partly',          # 1 vs 1.3 rad/s, tol 0.26
        'smc_vel_max_time': 'partly',     # 1 vs 1.8 s, tol 0.36: off by 0.8 <= 0.9
        'smc_torque_peak': 'partly',      # 1 vs 1.34 N*m, tol 0.268
        'mpc_torque_start': 'no',         # 1 vs 5 N*m, tol 1: off by 4 > 2.5
        'abstract_angle': 'no', 'abstract_velocity': 'no',
        'mu0.5_angle': 'yes', 'mu0.5_vel': 'yes', 'mu0.5_torque': 'yes',
        'mu2.5_angle': 'yes', 'mu2.5_vel': 'yes', 'mu2.5_torque': 'yes',
        'mu6_undershoot': 'no',           # 1 vs -0.025 rad
        'mu6_angle': 'yes', 'mu6_torque': 'yes',
        'mu_best': 'no',
    }
    assert {r.claim.key: r.verdict for r in rows} == want
    assert len(rows) == len(paper.CLAIMS) == len(want)
    assert all(r.verdict == 'n/a' for r in paper.compare({}))


def test_judge_rules():
    c = paper.CLAIMS[0]  # SMC angle ~6.1 s
    assert paper.judge(c, 6.0)[0] == 'yes'
    assert paper.judge(c, 8.5)[0] == 'partly'
    assert paper.judge(c, 1.0)[0] == 'no'
    assert paper.judge(c, None) == ('no', 'never settles within the run')
    diff = next(c for c in paper.CLAIMS if c.key == 'abstract_angle')
    assert paper.judge(diff, 4.9)[0] == 'partly' and paper.judge(diff, -1.0)[0] == 'no'
