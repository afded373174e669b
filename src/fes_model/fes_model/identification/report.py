"""Identification report: YAML summary and a figure of measured against fitted response."""

from pathlib import Path

import numpy as np
import yaml


def report_dict(results, profile_path=None, prior_name=''):
    """Plain dict of every fit (estimates with intervals, R^2, warnings)."""
    return {
        'prior_profile': prior_name,
        'output_profile': str(profile_path) if profile_path else None,
        'fits': [{
            'test_kind': r.test_kind, 'r_squared': float(r.r_squared),
            'rms_residual': float(r.rmse), 'residual_unit': r.signal_unit,
            'n_samples': int(r.n_samples), 'n_effective': float(r.n_effective),
            'converged': bool(r.converged), 'not_identifiable': r.not_identifiable,
            'warnings': list(r.warnings),
            'estimates': {n: e.as_dict() for n, e in r.estimates.items()},
        } for r in results],
    }


def write_report(results, out_dir, stem, profile_path=None, prior_name=''):
    """Write ``<stem>_report.yaml`` and ``<stem>_fit.png`` in ``out_dir``; return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    yaml_path = out / f'{stem}_report.yaml'
    yaml_path.write_text(yaml.safe_dump(report_dict(results, profile_path, prior_name),
                                        sort_keys=False), encoding='utf-8')
    fig_path = out / f'{stem}_fit.png'
    plot_fits(results, fig_path)
    return yaml_path, fig_path


def plot_fits(results, path):
    """Figure: measured and fitted signal of each fit, residual below."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(results), figsize=(6.5 * len(results), 5.5), squeeze=False,
                             gridspec_kw={'height_ratios': [3, 1]})
    for col, r in enumerate(results):
        ax, ax_r = axes[0, col], axes[1, col]
        t = np.asarray(r.time_s if r.time_s is not None else np.arange(len(r.measured)))
        x = np.arange(t.size) if r.test_kind == 'isometric' else t
        style = {'isometric': 'o', 'isokinetic': '.'}.get(r.test_kind, '-')
        ax.plot(x, r.measured, style, color='0.5', lw=0.8, label='measured')
        ax.plot(x, r.fitted, {'o': 'x', '.': ','}.get(style, '-'), color='C3', lw=1.2,
                label='fitted')
        ax.set_title(f'{r.test_kind}: R$^2$ = {r.r_squared:.4f}')
        ax.set_ylabel(f'{r.signal_label} [{r.signal_unit}]', fontsize=8)
        ax.legend(fontsize=8)
        ax_r.plot(x, np.asarray(r.fitted) - np.asarray(r.measured), style, color='C0', lw=0.6)
        ax_r.set_ylabel(f'residual [{r.signal_unit}]', fontsize=8)
        ax_r.set_xlabel('plateau' if r.test_kind == 'isometric' else 'time [s] (trials '
                        'concatenated)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
