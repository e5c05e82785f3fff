"""The paper's claimed numbers (model.md section 7) as data, and the comparison with ours.

Run keys used by the claims (dict run key -> ``metrics.Metrics``):

    'smc', 'mpc'                       the paper scenario (mu = 1)
    'mpc_mu0.5', 'mpc_mu2.5', 'mpc_mu6'  the mu sweep of Figs. 8-10 (MPC)

The paper leaves omega0, k2, k3, Ts and the SMC design unstated (model.md 9.22), so an exact match
is not expected; a verdict says whether our run shows the claimed behaviour:

- ``about`` claims (a value): yes within max(abs_tol, 20 %), partly within 2.5x that, else no;
- ``within`` claims (an upper bound on a time): yes when ours <= bound * 1.1, partly <= 2 x bound;
- ``diff`` claims (MPC faster than SMC by ...): like ``about``, but partly when the sign agrees;
- ``equal`` claims (a categorical answer): yes or no.

A time that never settles within the run is always a "no".
"""

from dataclasses import dataclass
import math
from typing import Callable
from typing import Optional

from belt_analysis.metrics import md_cell

SWEEP_KEYS = {0.5: 'mpc_mu0.5', 2.5: 'mpc_mu2.5', 6.0: 'mpc_mu6'}
YES = 'yes'
PARTLY = 'partly'
NO = 'no'


@dataclass(frozen=True)
class Claim:
    """One number the paper states, and how to measure it in our runs."""

    key: str  # short identifier
    where: str  # where the paper says it
    text: str  # the claim, as the paper states it
    value: float  # the paper's number
    unit: str  # 's', 'rad', 'rad/s', 'N*m', 'mu', ...
    kind: str  # 'about', 'within', 'diff', 'equal'
    measure: Callable  # fn(runs: dict key -> Metrics) -> float or None (what we measured)
    ours: str  # what our number is (metric definition)
    abs_tol: float = 0.3  # tolerance floor of 'about'/'diff' claims, in ``unit``
    note: str = ''  # known caveat (model.md 9.23, 9.24, design differences)

    @property
    def runs(self):
        """Run keys the measure needs (from the key's prefix)."""
        head = self.key.split('_')[0]
        if head == 'abstract':
            return ('smc', 'mpc')  # the paper's abstract compares these two
        if self.key == 'mu_best':
            return tuple(SWEEP_KEYS.values())
        if head.startswith('mu'):
            return ('mpc_' + head,)
        return (head,)


def _get(run, field):
    """Measure: one metric of one run (None when the run is missing)."""
    def measure(runs):
        m = runs.get(run)
        return None if m is None else getattr(m, field)
    return measure


def _diff(field):
    """Measure: SMC minus MPC of a settling time (None when either never settles)."""
    def measure(runs):
        s = runs.get('smc')
        m = runs.get('mpc')
        if s is None or m is None:
            return None
        a = getattr(s, field)
        b = getattr(m, field)
        return None if a is None or b is None else a - b
    return measure


def _abs_min_alpha(run):
    """Measure: the negative overshoot of alpha (its minimum), rad."""
    def measure(runs):
        m = runs.get(run)
        return None if m is None else m.min_alpha
    return measure


def _torque_start(runs):
    """Measure: the smallest |u(0)| over the MPC runs (the paper: all start at 5 N*m)."""
    vals = [abs(runs[k].u_initial) for k in ('mpc',) + tuple(SWEEP_KEYS.values()) if k in runs]
    return min(vals) if vals else None


def _best_mu(runs):
    """Measure: the mu of the sweep with the fastest angle settling (0.01 rad band)."""
    best = None
    for mu, key in SWEEP_KEYS.items():
        m = runs.get(key)
        if m is None or m.settle_alpha_abs is None:
            continue
        if best is None or m.settle_alpha_abs < best[1]:
            best = (mu, m.settle_alpha_abs)
    return None if best is None else best[0]


_SETTLE_NOTE = 'our 2 % band (of |x0| resp. max|u|); the paper states no band'

CLAIMS = (
    Claim('smc_angle_settle', 'Sec. IV, Fig. 5', 'SMC angle stabilises at zero around 6.1 s',
          6.1, 's', 'about', _get('smc', 'settle_alpha_rel'), 'alpha 2 % settling',
          note=_SETTLE_NOTE),
    Claim('mpc_angle_settle', 'Sec. IV, Fig. 5', 'MPC angle reaches the target at about 1.20 s '
          'and stays', 1.2, 's', 'about', _get('mpc', 'settle_alpha_rel'), 'alpha 2 % settling',
          note=_SETTLE_NOTE),
    Claim('smc_vel_settle', 'Sec. IV, Fig. 6', 'SMC velocity stabilises around 3.7 s', 3.7, 's',
          'about', _get('smc', 'settle_alpha_dot_rel'), 'alpha_dot 2 % settling',
          note=_SETTLE_NOTE),
    Claim('mpc_vel_settle', 'Sec. IV, Fig. 6', 'MPC velocity reaches the target at about 1.20 s',
          1.2, 's', 'about', _get('mpc', 'settle_alpha_dot_rel'), 'alpha_dot 2 % settling',
          note=_SETTLE_NOTE),
    Claim('smc_torque_settle', 'Sec. IV, Fig. 7', 'SMC torque stabilises around 5.0 s', 5.0, 's',
          'about', _get('smc', 'settle_u_rel'), 'u 2 % (of max|u|) settling',
          note=_SETTLE_NOTE),
    Claim('mpc_torque_settle', 'Sec. IV, Fig. 7', 'MPC torque decays to zero, settled at 2.60 s',
          2.6, 's', 'about', _get('mpc', 'settle_u_rel'), 'u 2 % (of max|u|) settling',
          note=_SETTLE_NOTE),
    Claim('smc_angle_peak', 'Sec. IV, Fig. 5', 'SMC angle peak 1.5 rad at 0.90 s', 1.5, 'rad',
          'about', _get('smc', 'overshoot'), '|min alpha| (largest excursion past zero)',
          abs_tol=0.1, note='uncertain target (model.md 9.24): alpha starts at 1.047 and must '
          'first decrease; read as |min alpha|'),
    Claim('smc_angle_peak_time', 'Sec. IV, Fig. 5', '... at 0.90 s', 0.9, 's', 'about',
          _get('smc', 't_min_alpha'), 'time of min alpha', abs_tol=0.2,
          note='uncertain target (model.md 9.24)'),
    Claim('smc_vel_max', 'Sec. IV, Fig. 6', 'SMC velocity maximum 1.30 rad/s at 1.80 s', 1.3,
          'rad/s', 'about', _get('smc', 'max_alpha_dot'), 'max alpha_dot', abs_tol=0.1),
    Claim('smc_vel_max_time', 'Sec. IV, Fig. 6', '... at 1.80 s', 1.8, 's', 'about',
          _get('smc', 't_max_alpha_dot'), 'time of max alpha_dot', abs_tol=0.2),
    Claim('smc_torque_peak', 'Sec. IV, Fig. 7', 'SMC torque peak 1.34 N*m at 2.7 s', 1.34, 'N*m',
          'about', _get('smc', 'peak_abs_u'), 'peak |u|', abs_tol=0.1,
          note='our equivalent control at x0 is ~29 N*m, so the SMC starts saturated at 5; the '
          "paper's SMC design is not given (model.md 9.22)"),
    Claim('mpc_torque_start', 'Figs. 7-10', 'all MPC torque curves start at 5 N*m', 5.0, 'N*m',
          'about', _torque_start, 'min over MPC runs of |u(0)|', abs_tol=0.05),
    Claim('abstract_angle', 'abstract, conclusion', 'MPC about 2 s faster than SMC in angle', 2.0,
          's', 'diff', _diff('settle_alpha_rel'), 'SMC - MPC alpha 2 % settling', abs_tol=0.5,
          note="Sec. IV's own numbers imply 6.1 - 1.2 = 4.9 s (model.md 9.23)"),
    Claim('abstract_velocity', 'abstract, conclusion', 'MPC about 1 s faster than SMC in '
          'velocity', 1.0, 's', 'diff', _diff('settle_alpha_dot_rel'),
          'SMC - MPC alpha_dot 2 % settling', abs_tol=0.5,
          note="Sec. IV's own numbers imply 3.7 - 1.2 = 2.5 s (model.md 9.23)"),
    Claim('mu0.5_angle', 'Fig. 8', 'mu = 0.5: angle 1.04 -> 0 within 1 s (then a slight rise to '
          '0.01 rad)', 1.0, 's', 'within', _get('mpc_mu0.5', 'settle_alpha_abs'),
          'alpha 0.01 rad settling', note='the later rise to 0.01 rad is at the band edge'),
    Claim('mu0.5_vel', 'Fig. 9', 'mu = 0.5: velocity stable by 3 s', 3.0, 's', 'within',
          _get('mpc_mu0.5', 'settle_alpha_dot_abs'), 'alpha_dot 0.01 rad/s settling'),
    Claim('mu0.5_torque', 'Fig. 10', 'mu = 0.5: torque -> 0 in 1-2 s', 2.0, 's', 'within',
          _get('mpc_mu0.5', 'settle_u_abs'), 'u 0.01 N*m settling'),
    Claim('mu2.5_angle', 'Fig. 8', 'mu = 2.5: smooth angle 1.04 -> 0 within 1 s', 1.0, 's',
          'within', _get('mpc_mu2.5', 'settle_alpha_abs'), 'alpha 0.01 rad settling'),
    Claim('mu2.5_vel', 'Fig. 9', 'mu = 2.5: velocity -2 -> steady within 1 s', 1.0, 's',
          'within', _get('mpc_mu2.5', 'settle_alpha_dot_abs'), 'alpha_dot 0.01 rad/s settling'),
    Claim('mu2.5_torque', 'Fig. 10', 'mu = 2.5: torque 5 -> 0 within 1 s', 1.0, 's', 'within',
          _get('mpc_mu2.5', 'settle_u_abs'), 'u 0.01 N*m settling'),
    Claim('mu6_undershoot', 'Fig. 8', 'mu = 6: negative overshoot to -0.025 rad', -0.025, 'rad',
          'about', _abs_min_alpha('mpc_mu6'), 'min alpha', abs_tol=0.005),
    Claim('mu6_angle', 'Fig. 8', 'mu = 6: angle stable within 3 s', 3.0, 's', 'within',
          _get('mpc_mu6', 'settle_alpha_abs'), 'alpha 0.01 rad settling'),
    Claim('mu6_torque', 'Fig. 10', 'mu = 6: torque -> 0 in 2-3 s', 3.0, 's', 'within',
          _get('mpc_mu6', 'settle_u_abs'), 'u 0.01 N*m settling'),
    Claim('mu_best', 'Sec. IV', 'mu = 2.5 is the best (fastest, least overshoot)', 2.5, 'mu',
          'equal', _best_mu, 'mu with the fastest alpha 0.01 rad settling'),
)
"""Every claim of model.md section 7, in the order of that section."""


@dataclass(frozen=True)
class ComparisonRow:
    """One claim against our run(s)."""

    claim: Claim
    ours: Optional[float]  # our number with the paper-faithful presets (None: never/missing)
    verdict: str  # 'yes', 'partly', 'no' (or 'n/a' when the run is missing)
    note: str  # why, in a few words
    ours_alt: Optional[float] = None  # the same measure with the tuned/recommended presets
    verdict_alt: str = ''


def judge(claim, ours):
    """Verdict ('yes'/'partly'/'no') and a short reason for one measured value."""
    v = claim.value
    if ours is None or (isinstance(ours, float) and math.isnan(ours)):
        return NO, 'never settles within the run' if claim.unit == 's' else 'not measurable'
    if claim.kind == 'equal':
        return (YES, 'same') if ours == v else (NO, f'ours is {ours:g}')
    if claim.kind == 'within':
        if ours <= 1.1 * v:
            return YES, f'{ours:.2f} <= {v:g}'
        if ours <= 2.0 * v:
            return PARTLY, f'{ours:.2f} > {v:g} but <= 2x'
        return NO, f'{ours:.2f} >> {v:g}'
    tol = max(claim.abs_tol, 0.2 * abs(v))
    err = ours - v
    if abs(err) <= tol:
        return YES, f'off by {err:+.2f} {claim.unit}'
    if claim.kind == 'diff':
        if ours * v > 0.0:
            return PARTLY, f'same sign, off by {err:+.2f} {claim.unit}'
        return NO, 'opposite sign: MPC not faster' if ours < 0 else f'off by {err:+.2f}'
    if abs(err) <= 2.5 * tol:
        return PARTLY, f'off by {err:+.2f} {claim.unit}'
    return NO, f'off by {err:+.2f} {claim.unit}'


def compare(runs, runs_alt=None, claims=CLAIMS):
    """ComparisonRows of each claim for ``runs`` (and optionally ``runs_alt``, same keys)."""
    rows = []
    for c in claims:
        ours = c.measure(runs)
        missing = not _has_runs(c, runs)
        if missing:
            verdict, why = 'n/a', 'run not done'
        else:
            verdict, why = judge(c, ours)
        note = why if not c.note else f'{why}; {c.note}'
        alt, valt = None, ''
        if runs_alt is not None and _has_runs(c, runs_alt):
            alt = c.measure(runs_alt)
            valt = judge(c, alt)[0]
        rows.append(ComparisonRow(claim=c, ours=ours, verdict=verdict, note=note, ours_alt=alt,
                                  verdict_alt=valt))
    return rows


def _has_runs(claim, runs):
    """Whether ``runs`` holds every run ``claim`` needs."""
    return all(k in runs for k in claim.runs)


def _fmt(v):
    """A number cell: 'never' for None."""
    if v is None:
        return 'never'
    return f'{v:.3g}' if abs(v) < 0.01 and v != 0 else f'{v:.2f}'


def format_comparison(rows, alt_label='tuned / recommended', ours_label='paper presets'):
    """Markdown table of ComparisonRows (cells escaped; 'n/a' where a run is missing)."""
    has_alt = any(r.verdict_alt for r in rows)
    head = f'| claim (where) | paper | ours: {ours_label} | reproduced |'
    sep = '|---|---|---|---|'
    if has_alt:
        head += f' ours: {alt_label} |'
        sep += '---|'
    head += ' our measure; note |'
    sep += '---|'
    lines = [head, sep]
    for r in rows:
        c = r.claim
        ours = 'n/a' if r.verdict == 'n/a' else _fmt(r.ours)
        line = (f'| {md_cell(c.text)} ({c.where}) | {c.value:g} {c.unit} | {ours} | '
                f'{r.verdict} |')
        if has_alt:
            alt = f'{_fmt(r.ours_alt)} ({r.verdict_alt})' if r.verdict_alt else 'n/a'
            line += f' {alt} |'
        line += f' {md_cell(c.ours)}: {md_cell(r.note)} |'
        lines.append(line)
    return '\n'.join(lines)
