"""Reports of closed-loop runs: figures in the manner of the paper's Figs. 3-5, metrics, verdict.

``report BAG --subject NAME --out DIR`` makes the report of any recorded run bag; ``make demo``
calls :func:`make_report` for every subject and :func:`write_comparison` for the comparison.
"""

import argparse
import json
import sys
from pathlib import Path

from fes_bags.bag_io import BagError
from fes_controller import metrics as metrics_mod
import numpy as np

from fes_bringup.run_data import load_run

MUSCLE_NAMES = ('hip_flexor', 'hip_extensor', 'knee_flexor', 'knee_extensor')
# Excitation above which a muscle counts as "on" in the onset/offset table (dimensionless).
ONSET_THRESHOLD = 0.05
GRID_STEP_S = 0.01


def gait_cycles(t, events):
    """Heel-strike times and toe-off times from per-sample event flags."""
    heel = t[(events & 1) != 0]
    toe = t[(events & 2) != 0]
    return _dedupe(heel), _dedupe(toe)


def _dedupe(times, min_gap_s=0.1):
    out = []
    for value in times:
        if not out or value - out[-1] > min_gap_s:
            out.append(float(value))
    return out


def onset_offset_table(t, excitation, event_t, events, threshold=ONSET_THRESHOLD):
    """Onset and offset of each muscle's excitation relative to the gait events.

    Each row: muscle, onset and offset time (s), the same as % of the gait cycle that the onset
    falls in (0 % = heel strike), and the peak excitation of the burst. Bursts are the intervals
    where the excitation exceeds ``threshold``. The gait events are taken from every reference
    sample (``event_t``, ``events``), not from a resampled grid, so none is lost.
    """
    heel, toe = gait_cycles(np.asarray(event_t), np.asarray(events).astype(int))
    rows = []
    for i, name in enumerate(MUSCLE_NAMES):
        on = excitation[:, i] > threshold
        edges = np.diff(on.astype(int))
        starts = list(np.where(edges == 1)[0] + 1)
        ends = list(np.where(edges == -1)[0] + 1)
        if on[0]:
            starts.insert(0, 0)
        if on[-1]:
            ends.append(len(on) - 1)
        for s, e in zip(starts, ends):
            onset, offset = float(t[s]), float(t[min(e, len(t) - 1)])
            rows.append({
                'muscle': name, 'onset_s': onset, 'offset_s': offset,
                'onset_pct_cycle': _cycle_pct(onset, heel),
                'offset_pct_cycle': _cycle_pct(offset, heel),
                'peak_excitation': float(np.max(excitation[s:e + 1, i])),
            })
    return rows, heel, toe


def _cycle_pct(time_s, heel_strikes):
    """Percentage of the gait cycle (heel strike to heel strike) at ``time_s``, or None."""
    for a, b in zip(heel_strikes[:-1], heel_strikes[1:]):
        if a <= time_s < b:
            return 100.0 * (time_s - a) / (b - a)
    if len(heel_strikes) >= 2 and time_s >= heel_strikes[-1]:
        period = heel_strikes[-1] - heel_strikes[-2]
        pct = 100.0 * (time_s - heel_strikes[-1]) / period
        return pct if pct < 100.0 else None
    return None


def _plot(grid, run, subject, out_dir):
    """Write fig3_inputs.png, fig_tracking.png, fig_excitation.png, fig_pulse_width.png."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t = grid['t']
    files = {}
    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    axes[0].plot(t, np.degrees(grid['hip_des']), label='hip (desired)')
    axes[0].plot(t, np.degrees(grid['knee_des']), label='knee (desired)')
    axes[0].set_ylabel('angle (deg)')
    axes[1].plot(t, np.degrees(grid['trunk_angle_rad']), color='k')
    axes[1].set_ylabel('trunk (deg)')
    axes[2].plot(t, grid['hip_acceleration_x_m_s2'], label='x')
    axes[2].plot(t, grid['hip_acceleration_y_m_s2'], label='y')
    axes[2].set_ylabel('hip acc (m/s²)')
    axes[3].plot(t, grid['grf_x_n'], label='X_G')
    axes[3].plot(t, grid['grf_y_n'], label='Y_G')
    axes[3].set_ylabel('GRF (N)')
    axes[3].set_xlabel('time (s)')
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc='upper right', fontsize=8)
    fig.suptitle(f'{subject}: inputs of the simulation (cf. paper Fig. 3)')
    files['inputs'] = _save(fig, out_dir / 'fig3_inputs.png', plt)

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, joint in zip(axes, ('hip', 'knee')):
        ax.plot(t, np.degrees(grid[f'{joint}_des']), 'k--', label='desired')
        ax.plot(t, np.degrees(grid[joint]), 'C0', label='actual')
        ax.set_ylabel(f'{joint} angle (deg)')
        ax.grid(alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    axes[-1].set_xlabel('time (s)')
    fig.suptitle(f'{subject}: desired and actual joint angles (cf. paper Figs. 4-5)')
    files['tracking'] = _save(fig, out_dir / 'fig_tracking.png', plt)

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    exc = grid['excitation']
    for ax, joint, (f, e) in zip(axes, ('hip', 'knee'), ((0, 1), (2, 3))):
        ax.fill_between(t, 0, exc[:, f], step='post', color='C3', alpha=0.6,
                        label=f'{joint} flexor (+)')
        ax.fill_between(t, 0, -exc[:, e], step='post', color='C0', alpha=0.6,
                        label=f'{joint} extensor (-)')
        ax.set_ylim(-1.05, 1.05)
        ax.set_ylabel('excitation u')
        ax.axhline(0, color='k', lw=0.5)
        ax.grid(alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    axes[-1].set_xlabel('time (s)')
    fig.suptitle(f'{subject}: excitations, flexors up and extensors down (cf. paper Figs. 4-5)')
    files['excitation'] = _save(fig, out_dir / 'fig_excitation.png', plt)

    fig, ax = plt.subplots(1, 1, figsize=(8, 3.5))
    for i, name in enumerate(MUSCLE_NAMES):
        ax.step(t, grid['pulse_width_us'][:, i], where='post', label=name)
    ax.set_ylabel('pulse width (us)')
    ax.set_xlabel('time (s)')
    ax.grid(alpha=0.3)
    ax.legend(loc='upper right', fontsize=8)
    fig.suptitle(f'{subject}: pulse widths delivered by the stimulator bridge')
    files['pulse_width'] = _save(fig, out_dir / 'fig_pulse_width.png', plt)
    return files


def _save(fig, path, plt):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def _fault_count(run):
    """Faults the bridge reported while the gait was played (the stop at the end excluded)."""
    t_start, t_end = run.window()
    faults = 0
    last = None
    for ns, status in run.status:
        t = (ns - run.t0_ns) * 1e-9
        if t_start <= t <= t_end and status.fault != 0 and status.fault != last:
            faults += 1
        last = status.fault
    return faults


def solve_percentiles_ms(solve_ms):
    """Return the steps that solved, their median and 99th percentile solve time, ms.

    A step that did not solve (a zero held before the trial, after it, on a stale state)
    reports a solve time of 0; counted in, they made the median 0 whenever they were more
    than half of the run's steps (two of three paraplegic runs of 2026-12-22).

    Returns
    -------
    tuple
        (number of steps that solved, p50 or None, p99 or None): None without any.
    """
    solved = np.asarray(solve_ms, dtype=float)
    solved = solved[solved > 0.0]
    if not solved.size:
        return 0, None, None
    return int(solved.size), float(np.median(solved)), float(np.percentile(solved, 99))


def make_report(bag_path, out_dir, subject, deadline_s=0.02):
    """Compute metrics of one run bag and write its figures and ``report.md``.

    Returns
    -------
    dict
        The subject's entry of ``summary.json``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    run = load_run(bag_path)
    grid = run.on_grid(GRID_STEP_S)
    metrics = metrics_mod.compute_metrics(
        time_s=grid['t'], hip_des=grid['hip_des'], hip=grid['hip'],
        knee_des=grid['knee_des'], knee=grid['knee'], excitation=grid['excitation'],
        hip_max=run.hip_angle_max_rad or None, knee_max=run.knee_angle_max_rad or None)
    verdict = metrics_mod.feasibility_verdict(metrics)
    solve_ms = run.diag['solve_time_s'] * 1e3
    solves, solve_p50_ms, solve_p99_ms = solve_percentiles_ms(solve_ms)
    summary = dict(metrics)
    summary.update({
        'feasible': bool(verdict['feasible']),
        'tracking_within_bounds': bool(verdict['tracking_within_bounds']),
        'feasibility_rule': verdict['rule'],
        'feasibility_reason': verdict['reason'],
        'solve_p50_ms': solve_p50_ms,
        'solve_p99_ms': solve_p99_ms,
        'controller_solves': solves,
        'deadline_misses': int(np.sum(run.diag['deadline_missed'])),
        'controller_steps': int(len(solve_ms)),
        'stimulator_faults': _fault_count(run),
        'max_pulse_width_us': float(np.max(run.pulse_width_us)) if run.pulse_width_us.size
        else 0.0,
        'bag': str(bag_path),
        'topic_counts': run.topic_counts,
    })
    rows, heel, toe = onset_offset_table(grid['t'], grid['excitation'], run.ref_t,
                                         run.ref['events'])
    summary['onset_offset'] = rows
    summary['heel_strikes_s'] = heel
    summary['toe_offs_s'] = toe
    summary['figures'] = _plot(grid, run, subject, out_dir)
    (out_dir / 'report.md').write_text(_markdown(subject, summary))
    (out_dir / 'metrics.json').write_text(json.dumps(summary, indent=2, default=_json) + '\n')
    return summary


def _json(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.bool_):
        return bool(value)
    raise TypeError(type(value))


def _fmt(value, digits=2):
    if value is None:
        return '-'
    if isinstance(value, float):
        return f'{value:.{digits}f}'
    return str(value)


def _markdown(subject, s):
    lines = [f'# Closed-loop run: {subject}', '', f'Recording: `{s["bag"]}`', '',
             '## Tracking and effort', '',
             '| metric | value |', '|---|---|']
    for key in ('rms_hip_deg', 'rms_knee_deg', 'max_hip_deg', 'max_knee_deg',
                'mean_excitation', 'solve_p50_ms', 'solve_p99_ms', 'deadline_misses',
                'controller_steps', 'stimulator_faults', 'max_pulse_width_us'):
        lines.append(f'| {key} | {_fmt(s.get(key))} |')
    lines += ['', '| muscle | time at saturation (fraction) |', '|---|---|']
    for name, value in s['saturation_fraction'].items():
        lines.append(f'| {name} | {_fmt(value, 3)} |')
    lines += ['', '## Feasibility', '', f'Rule: {s["feasibility_rule"]}', '',
              f'Verdict: **{"feasible" if s["feasible"] else "NOT feasible"}** - '
              f'{s["feasibility_reason"]}', '',
              '## Stimulation pattern (onset and offset relative to heel strike)', '',
              f'Heel strikes at {", ".join(f"{h:.2f}" for h in s["heel_strikes_s"])} s; toe offs '
              f'at {", ".join(f"{h:.2f}" for h in s["toe_offs_s"])} s. A burst is excitation > '
              f'{ONSET_THRESHOLD}.', '',
              '| muscle | onset (s) | offset (s) | onset (% cycle) | offset (% cycle) | peak u |',
              '|---|---|---|---|---|---|']
    for row in s['onset_offset']:
        lines.append(f'| {row["muscle"]} | {row["onset_s"]:.2f} | {row["offset_s"]:.2f} | '
                     f'{_fmt(row["onset_pct_cycle"], 0)} | {_fmt(row["offset_pct_cycle"], 0)} | '
                     f'{row["peak_excitation"]:.2f} |')
    lines += ['', '## Figures', '']
    for name in s['figures'].values():
        lines.append(f'![{name}]({name})')
    return '\n'.join(lines) + '\n'


def write_comparison(summaries, out_dir):
    """Write ``comparison.md`` and a figure comparing the subjects' metrics."""
    out_dir = Path(out_dir)
    keys = ('rms_hip_deg', 'rms_knee_deg', 'max_hip_deg', 'max_knee_deg', 'mean_excitation',
            'solve_p99_ms', 'feasible')
    names = list(summaries)
    lines = ['# Comparison of subjects', '', '| metric | ' + ' | '.join(names) + ' |',
             '|---|' + '---|' * len(names)]
    for key in keys:
        lines.append(f'| {key} | ' + ' | '.join(_fmt(summaries[n].get(key)) for n in names)
                     + ' |')
    for muscle in MUSCLE_NAMES:
        lines.append(f'| saturation {muscle} | ' + ' | '.join(
            _fmt(summaries[n]['saturation_fraction'].get(muscle), 3) for n in names) + ' |')
    lines += [''] + [f'- {n}: [report]({n}/report.md)' for n in names]
    (out_dir / 'comparison.md').write_text('\n'.join(lines) + '\n')
    return out_dir / 'comparison.md'


def summary_table(summaries) -> str:
    """Plain-text table of the main metrics per subject (printed at the end of a run)."""
    header = (f'{"subject":<16} {"rms hip":>8} {"rms knee":>9} {"max hip":>8} {"max knee":>9} '
              f'{"mean u":>7} {"solve p99":>10} {"feasible":>9}')
    lines = [header, '-' * len(header)]
    for name, s in summaries.items():
        lines.append(f'{name:<16} {s["rms_hip_deg"]:>7.2f}° {s["rms_knee_deg"]:>8.2f}° '
                     f'{s["max_hip_deg"]:>7.2f}° {s["max_knee_deg"]:>8.2f}° '
                     f'{s["mean_excitation"]:>7.3f} {_fmt(s["solve_p99_ms"]):>8} ms '
                     f'{str(s["feasible"]):>9}')
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Make the report of one recorded run bag."""
    parser = argparse.ArgumentParser(description='Report of a recorded closed-loop run bag.')
    parser.add_argument('bag', help='rosbag2 directory (metadata.yaml + .mcap) of the run')
    parser.add_argument('--subject', default='subject', help='name used in titles and keys')
    parser.add_argument('--out', default=None, help='output directory (default: next to bag)')
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(args.bag).resolve().parent / 'report'
    try:
        summary = make_report(args.bag, out, args.subject)
    except BagError as err:
        print(f'report: error: {err}', file=sys.stderr)
        return 2
    print(summary_table({args.subject: summary}))
    print(f'report: {out / "report.md"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
