"""The README's two commands, end to end.

`tools/test` is what runs this file, so it is exercised by CI itself; here we check that the
bootstrap it relies on is idempotent, and run the main job `tools/demo` for real: headless
comparison, ROS 2 processes with live swaps, MCAP bag, report.
"""

import json
import os
import subprocess
import time

from belt_core import topics
import pytest

import harness

pytestmark = [pytest.mark.ros, pytest.mark.e2e, pytest.mark.slow]


def test_bootstrap_is_idempotent_and_quick():
    start = time.monotonic()
    proc = subprocess.run([os.path.join(harness.REPO, 'tools', 'bootstrap')],
                          capture_output=True, text=True, timeout=600)
    elapsed = time.monotonic() - start
    assert proc.returncode == 0, proc.stderr
    venv = proc.stdout.strip().splitlines()[-1]
    assert os.path.samefile(os.path.join(venv, 'bin', 'python'), os.path.join(
        harness.VENV_BIN, 'python')), 'the tests do not run in the bootstrapped venv'
    # Already set up (this test runs inside it): nothing to install, so no pip output.
    assert 'installing' not in proc.stderr, proc.stderr
    print(f'a no-op bootstrap took {elapsed:.1f} s')  # timing: printed, not judged


@pytest.mark.long
def test_main_job_runs_end_to_end(tmp_path, domain_id):
    out = tmp_path / 'demo'
    env = harness.ros_environ(domain_id, tmp_path / 'roslog')
    proc = subprocess.run([os.path.join(harness.REPO, 'tools', 'demo'), '--out', str(out),
                           '--domain-id', str(domain_id)],
                          capture_output=True, text=True, timeout=300, env=env,
                          cwd=str(tmp_path))
    assert proc.returncode == 0, f'{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}'
    # Headless part: every controller against the paper's claims.
    assert 'paper-faithful presets:' in proc.stdout
    assert os.path.isfile(out / 'headless' / 'metrics.json')
    # ROS part: the bag and the report, and where they are.
    bag = out / 'demo.mcap'
    assert os.path.isfile(bag) and os.path.getsize(bag) > 10_000
    assert str(bag) in proc.stdout
    summary = json.loads((out / 'ros_summary.json').read_text())
    counts = summary['counts']
    # 11 s of the timeline at 1 kHz plus start-up; the margin covers a loaded machine.
    assert counts['/belt/joint_state'] > 5000, counts
    for c in topics.CONTROLLERS:
        assert counts['/' + topics.torque_cmd(c)] > 500, counts
    assert counts.get('/diagnostics', 0) > 0 and counts.get('/parameter_events', 0) > 0
    assert all(code == 0 for code in summary['exit_codes'].values()), summary['exit_codes']
    assert [what for _t, what in summary['events']] == [
        'reset', 'swap->smc', 'reset', 'reset', 'swap->mpc', 'reset', 'swap->smc']
    report = json.loads((out / 'summary.json').read_text())
    swaps = report['bags'][0]['swaps']
    assert len(swaps) == 3, swaps
    for s in swaps:
        # Bumpless: around a swap the applied torque changes by no more than the gap between
        # the two controllers' commands at that instant, than the largest step a controller
        # makes by itself elsewhere in the run, or than the new controller's own command steps
        # in the window (the SMC's switching right after a reset is one; all from one bag).
        bound = max(s['command_gap_nm'], s['normal_max_step_nm'], s['new_own_step_nm'])
        assert s['jump_nm'] <= bound + 1e-6, s
    text = (out / 'report.md').read_text()
    assert text.startswith('# beltdrive run report') and 'paper' in text
    assert str(out / 'report.md') in proc.stdout
    for fig in report['figures']:
        assert os.path.getsize(os.path.join(out, fig)) > 5_000, fig
