"""Tier 1: belt_analysis.plots and the paper-figure command write real PNGs."""

from belt_analysis import plots
from belt_analysis import report
import numpy as np


def test_paper_figures_short(tmp_path):
    """Figs. 5-10 (paper presets only, 1 s runs to stay fast) as PNG files."""
    names = report.paper_figures(str(tmp_path), presets=('paper',), smc_presets=('paper',),
                                 duration=1.0)
    assert names == ['fig5_angle_paper.png', 'fig6_velocity_paper.png',
                     'fig7_torque_paper.png', 'fig8_angle_mu_sweep_paper.png',
                     'fig9_velocity_mu_sweep_paper.png', 'fig10_torque_mu_sweep_paper.png']
    for n in names:
        w, h = plots.png_size(tmp_path / n)
        assert 600 <= w <= 1200 and 250 <= h <= 800, (n, w, h)
        assert (tmp_path / n).stat().st_size > 10_000


def test_hist_with_empty_and_nan_series(tmp_path):
    path = plots.plot_hist({'mpc': [np.nan, np.nan], 'smc': np.abs(np.random.default_rng(0)
                                                                     .normal(size=50))},
                           tmp_path / 'h.png', 'title', 'x', log_x=True)
    assert plots.png_size(path)[0] == 800


def test_sweep_plot_marks_never(tmp_path):
    rows = [{'mu': 0.5, 'iae': 1.0, 'settle': None}, {'mu': 2.5, 'iae': 0.5, 'settle': 0.4}]
    path = plots.plot_sweep(rows, 'mu', ['iae', 'settle'], tmp_path / 's.png', 't')
    assert plots.png_size(path)[1] > 300
