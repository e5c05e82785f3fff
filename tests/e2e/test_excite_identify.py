"""Tier 3: belt_excite end to end (recorder, lockstep plant with measurement noise, excitation
node as processes on real DDS), then belt_identify on the bag, then the plant loading the
identified YAML."""

import os
import subprocess
import sys

from belt_core.params import PAPER_PLANT
from harness import REPO
from harness import wait_for
import pytest
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.e2e, pytest.mark.long]

CONFIG = os.path.join(REPO, 'config')


def test_excite_record_identify_and_load(ros_env, domain_id, procs, tmp_path):
    out = tmp_path / 'excite'
    # 4 s of the paper set with the plant's measurement noise (alpha_std 1 mrad, alpha_dot_std
    # 0.01 rad/s), paced at real time so the recorder keeps every tick.
    cmd = [os.path.join(os.path.dirname(sys.executable), 'belt_excite'), '--duration', '4',
           '--alpha-std', '0.001', '--alpha-dot-std', '0.01', '--noise-seed', '3',
           '--domain-id', str(domain_id), '--out', str(out)]
    proc = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    # (under load the recorder can miss ticks; identify cuts the record into segments there)
    assert 'belt_identify: ' in proc.stdout and ' samples, dt = 1 ms' in proc.stdout
    doc = yaml.safe_load((out / 'identified.yaml').read_text())
    par = doc['/**']['ros__parameters']
    fit_md = (out / 'fit.md').read_text()
    for name in ('omega0_sq', 'mu', 'k2', 'k3', 'b'):
        truth = getattr(PAPER_PLANT, name)
        # the acceptance bound (2 %); the 4 s test in tests/core shows ~0.5 % worst (k3)
        assert abs(par[name] - truth) <= 0.02 * truth, (name, par[name], fit_md)
    assert os.path.getsize(out / 'fit.png') > 10_000
    # The nodes load the YAML directly: the plant reports the identified model.
    plant = procs.start(['belt_plant', '--ros-args', '--params-file',
                         os.path.join(CONFIG, 'paper.yaml'), '--params-file',
                         str(out / 'identified.yaml')])
    wait_for(lambda: 'belt_plant: plant_set=paper' in plant.output()[1], 60.0,
             what='the plant start-up line')
    line = next(ln for ln in plant.output()[1].splitlines() if 'belt_plant: plant_set' in ln)
    assert f'omega0_sq={par["omega0_sq"]:g} 1/s^2' in line and f'k3={par["k3"]:g}' in line
    assert plant.stop() == 0
