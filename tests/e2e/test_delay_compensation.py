"""delay_compensation on a real controller process: the command is the law at the state the
model predicts one delay after the sample (checked against the exact solution of a linear
plant), the parameter changes live and bad values are rejected leaving the old one."""

from belt_verify.probe import Probe
from belt_core.controllers import make_controller
from belt_core.model import jacobian
from belt_core.params import PlantParams
import numpy as np
import pytest
from scipy.linalg import expm

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

# A linear plant (k2 = k3 = 0), so the state after the delay has a closed form.
LINEAR = PlantParams(k2=0.0, k3=0.0)
DELAY = 0.004  # s
X = np.array([0.05, -0.1])  # rad, rad/s: inside the boundary layer, unsaturated
EFFORT = 0.3  # N*m, the torque applied at the sample (held over the delay)


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context, name='belt_test_probe')
    yield p
    p.close()


def exact_prediction(x, u, delay):
    """x(t + delay) of the linear plant with u held: the matrix exponential of [[A, B], [0, 0]]."""
    a_c, b_c = jacobian(0.0, x, u, LINEAR)
    m = np.zeros((3, 3))
    m[:2, :2], m[:2, 2] = a_c, b_c
    return (expm(m * delay) @ np.array([x[0], x[1], u]))[:2]


def command_for(probe, x, effort):
    """Publish one fresh state (a new 10 ms control period) until its command comes back.

    The period is after every one a command came back for: the next period boundary alone
    was the previous call's period again when its round trip took less than the rest of that
    period, and its old command was taken for the answer (a py312 CI run, 2026-12-25)."""
    for _ in range(20):
        answered = max((c[0] for c in probe.commands['smc']), default=0)
        stamp = max(probe.now_ns() // 10_000_000 + 1, answered // 10_000_000 + 1) * 10_000_000
        probe.publish_state(stamp, x[0], x[1], effort)
        try:
            probe.spin_until(lambda: any(c[0] == stamp for c in probe.commands['smc']), 1.0,
                             'the command of the injected state')
        except TimeoutError:
            continue  # not matched yet (discovery): publish again
        return next(c[1] for c in probe.commands['smc'] if c[0] == stamp), stamp * 1e-9
    raise TimeoutError('no command for an injected state in 20 tries')


def test_delay_compensation_computes_from_the_predicted_state_and_changes_live(procs, probe):
    # state_timeout 10 s: an injected state never goes stale; 100 Hz, phase-locked (default).
    procs.start(['belt_smc', '--ros-args', '-p', 'k2:=0.0', '-p', 'k3:=0.0',
                 '-p', 'state_timeout:=10.0', '-p', f'delay_compensation:={DELAY}'])
    u, t = command_for(probe, X, EFFORT)
    law = make_controller('smc', 'paper', LINEAR)
    predicted = exact_prediction(X, EFFORT, DELAY)
    u_exact = law.compute(t + DELAY, predicted, EFFORT).u
    u_plain = law.compute(t, X, EFFORT).u
    # The test means something only if the prediction moves the command (by ~0.05 N*m).
    assert abs(u_exact - u_plain) > 1e-2
    # RK4 with 0.1 ms sub-steps on a 5 rad/s mode: error ~ (omega h)^5 ~ 1e-17 relative, and
    # the law is Lipschitz with a gain of order 100 N*m per rad: 1e-9 N*m is ample.
    assert abs(u - u_exact) < 1e-9, (u, u_exact, u_plain)

    # Live: off, then the law from the measured state itself.
    assert all(r.successful for r in probe.set_params('belt_smc', delay_compensation=0.0))
    u_off, t_off = command_for(probe, X, EFFORT)
    assert abs(u_off - law.compute(t_off, X, EFFORT).u) < 1e-12  # the same law, same inputs

    # Rejected values leave the old one (0.0) in place.
    for bad in (-0.001, 0.5):
        res = probe.set_params('belt_smc', delay_compensation=bad)
        assert not res[0].successful and res[0].reason
    assert probe.get_params('belt_smc', 'delay_compensation') == {'delay_compensation': 0.0}
    u_again, t_again = command_for(probe, X, EFFORT)
    assert abs(u_again - law.compute(t_again, X, EFFORT).u) < 1e-12
