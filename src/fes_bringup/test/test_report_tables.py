"""Known answers of the report's stimulation-pattern table and summary helpers."""

import numpy as np
import pytest
from fes_bringup.report import (_cycle_pct, gait_cycles, onset_offset_table,
                                solve_percentiles_ms, summary_table)


def test_gait_cycles_from_event_flags():
    """Heel strikes (flag 1) and toe offs (flag 2) come out at their sample times."""
    t = np.arange(0.0, 2.5, 0.01)
    events = np.zeros(t.size, dtype=int)
    events[[10, 130, 230]] = 1
    events[[85, 205]] = 2
    heel, toe = gait_cycles(t, events)
    assert heel == pytest.approx([0.10, 1.30, 2.30])
    assert toe == pytest.approx([0.85, 2.05])


def test_cycle_percentage():
    """0 % at heel strike, 50 % half way to the next one, None before the first."""
    heel = [1.0, 2.0, 3.0]
    assert _cycle_pct(1.0, heel) == pytest.approx(0.0)
    assert _cycle_pct(1.5, heel) == pytest.approx(50.0)
    assert _cycle_pct(3.25, heel) == pytest.approx(25.0)
    assert _cycle_pct(0.5, heel) is None


def test_onset_offset_table_known_bursts():
    """A knee-extensor burst from 1.2 s to 1.5 s in a 1 s cycle starting at 1.0 s: 20 % - 50 %."""
    t = np.arange(0.0, 3.0, 0.01)
    excitation = np.zeros((t.size, 4))
    burst = (t >= 1.2 - 1e-9) & (t < 1.5 - 1e-9)
    excitation[burst, 3] = np.linspace(0.1, 0.6, burst.sum())
    events = np.zeros(t.size, dtype=int)
    events[[100, 200]] = 1
    rows, heel, toe = onset_offset_table(t, excitation, t, events)
    assert heel == pytest.approx([1.0, 2.0]) and toe == []
    assert len(rows) == 1
    row = rows[0]
    assert row['muscle'] == 'knee_extensor'
    assert row['onset_s'] == pytest.approx(1.2) and row['offset_s'] == pytest.approx(1.5)
    assert row['onset_pct_cycle'] == pytest.approx(20.0)
    assert row['offset_pct_cycle'] == pytest.approx(50.0)
    assert row['peak_excitation'] == pytest.approx(0.6)


def test_summary_table_lists_every_subject():
    """The printed table has a row per subject with its numbers."""
    entry = {'rms_hip_deg': 1.5, 'rms_knee_deg': 2.5, 'max_hip_deg': 3.0, 'max_knee_deg': 4.0,
             'mean_excitation': 0.05, 'solve_p99_ms': 2.1, 'feasible': True}
    text = summary_table({'able_bodied': entry, 'paraplegic_t10': dict(entry, feasible=False)})
    assert 'able_bodied' in text and 'paraplegic_t10' in text
    assert '1.50' in text and 'False' in text


def test_solve_percentiles_are_of_the_steps_that_solved():
    """Steps holding zero (solve time 0) do not count: 60 of them beside 40 solves of 1-4 ms."""
    solves = np.linspace(1.0, 4.0, 40)
    count, p50, p99 = solve_percentiles_ms(np.concatenate([np.zeros(60), solves]))
    assert count == 40
    assert p50 == pytest.approx(2.5)
    assert p99 == pytest.approx(np.percentile(solves, 99))
    assert solve_percentiles_ms(np.zeros(5)) == (0, None, None)
    assert solve_percentiles_ms([]) == (0, None, None)
