"""Tests of the gait conversion (GaitAnalysisToolKit raw data -> gait bag), the shipped bag."""

from pathlib import Path

from fes_common import topics
from fes_msgs.msg import GaitReference
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from fes_bags import gait_convert as gc
from fes_bags.bag_io import BagReader, decode_messages
from fes_bags.reference_gait import default_gait_bag

G = 9.81
REPO = Path(__file__).resolve().parents[3]
SHIPPED = REPO / 'bags' / 'reference_gait'


@pytest.fixture(scope='module')
def raw():
    return gc.load_raw(gc.find_source_file())


@pytest.fixture(scope='module')
def gait(raw):
    return gc.compute_gait(raw)


def _segment_direction(px, py, dx, dy):
    """Orientation of the vector proximal -> distal marker (as leg2d.m does)."""
    return np.arctan2(dy - py, dx - px)


def test_angles_match_unfiltered_source_markers(raw, gait):
    # Independent formula (leg2d.m): joint angle = difference of segment orientations, on the
    # raw (unfiltered) markers; filtering at 5 Hz only changes them by a fraction of a degree.
    valid = np.all(np.isfinite(np.column_stack(list(raw.values()))), axis=1)
    hat = _segment_direction(raw['shoulder_x'], raw['shoulder_y'],
                             raw['trochanter_x'], raw['trochanter_y'])
    thigh = _segment_direction(raw['trochanter_x'], raw['trochanter_y'],
                               raw['knee_x'], raw['knee_y'])
    shank = _segment_direction(raw['knee_x'], raw['knee_y'],
                               raw['malleolus_x'], raw['malleolus_y'])
    hip_ref = thigh - hat           # leg2d: sign +1 for the hip
    knee_ref = -(shank - thigh)     # leg2d: sign -1 for the knee
    for ref, got in ((hip_ref, gait['hip_angle_rad']), (knee_ref, gait['knee_angle_rad'])):
        err_deg = np.degrees(ref[valid] - got[valid])
        assert np.sqrt(np.mean(err_deg ** 2)) < 1.0
        assert np.max(np.abs(err_deg)) < 3.0


def test_angle_ranges_and_signs_match_published_description(gait):
    hip_deg = np.degrees(gait['hip_angle_rad'])
    knee_deg = np.degrees(gait['knee_angle_rad'])
    # model.md: hip about -5..22 deg, knee 7..65 deg (flexion positive).
    assert -8 < hip_deg.min() < -2 and 19 < hip_deg.max() < 26
    assert 3 < knee_deg.min() < 10 and 60 < knee_deg.max() < 70
    # Knee flexes in swing: the peak knee flexion happens with the foot off the ground.
    assert not gait['in_stance'][np.argmax(knee_deg)]
    # Trunk nearly upright.
    assert np.max(np.abs(np.degrees(gait['trunk_angle_rad']))) < 10


def test_velocities_are_derivatives_of_angles(gait):
    t = gait['time_s']
    for angle, velocity in (('hip_angle_rad', 'hip_velocity_rad_s'),
                            ('knee_angle_rad', 'knee_velocity_rad_s')):
        integral = gait[angle][0] + np.concatenate(
            ([0.0], np.cumsum(0.5 * (gait[velocity][1:] + gait[velocity][:-1]) * np.diff(t))))
        assert np.max(np.abs(integral - gait[angle])) < np.radians(2.0)


def test_gait_events_cycle_times_and_stance_fraction(gait):
    t = gait['time_s']
    heel_strikes = t[gait['events'] == 1]
    toe_offs = t[gait['events'] == 2]
    # model.md: two full gait cycles of 1.21 s and 1.18 s.
    np.testing.assert_allclose(np.diff(heel_strikes), [1.21, 1.18], atol=0.015)
    assert len(toe_offs) == 2
    for hs, to, next_hs in zip(heel_strikes[:-1], toe_offs, heel_strikes[1:]):
        stance_fraction = (to - hs) / (next_hs - hs)
        assert 0.6 < stance_fraction < 0.7
    # Events sit exactly on stance transitions.
    changes = np.flatnonzero(np.diff(gait['in_stance'].astype(int))) + 1
    np.testing.assert_array_equal(np.flatnonzero(gait['events']), changes)


def test_force_balance_over_full_cycles(gait):
    # Over whole gait cycles one leg carries on average half the body weight (symmetric gait,
    # the hip's vertical velocity is periodic), and the mean hip acceleration is ~0.
    hs = np.flatnonzero(gait['events'] == 1)
    window = slice(hs[0], hs[-1])
    body_weight_n = gc.SUBJECT_MASS_KG * G
    assert abs(np.mean(gait['grf_y_n'][window]) / body_weight_n - 0.5) < 0.03
    assert abs(np.mean(gait['hip_acceleration_y_m_s2'][window])) < 0.05
    assert abs(np.mean(gait['hip_acceleration_x_m_s2'][window])) < 0.05
    # Peak vertical GRF of walking: 1.0-1.2 body weights.
    assert 1.0 < gait['grf_y_n'].max() / body_weight_n < 1.2
    assert np.all(gait['grf_y_n'][~gait['in_stance']] == 0.0)


def test_cop_lies_under_the_foot(raw, gait):
    stance = gait['in_stance'] & np.isfinite(raw['heel_x']) & np.isfinite(raw['metatarsal5_x'])
    cop_world = gait['cop_x_m'] + gc.lowpass(gc.fill_gaps(raw['trochanter_x']), 100.0)
    heel = gc.lowpass(gc.fill_gaps(raw['heel_x']), 100.0)
    toe = gc.lowpass(gc.fill_gaps(raw['metatarsal5_x']), 100.0)
    # Heel to toes: near toe off the CoP lies under the toes, up to ~9 cm ahead of the
    # 5th metatarsal head marker.
    assert np.all(cop_world[stance] > heel[stance] - 0.04)
    assert np.all(cop_world[stance] < toe[stance] + 0.10)
    # It rolls forward along the foot during each stance phase.
    along_foot = (cop_world - heel) / (toe - heel)
    for hs, to in zip(np.flatnonzero(gait['events'] == 1), np.flatnonzero(gait['events'] == 2)):
        assert along_foot[to - 1] - along_foot[hs + 2] > 0.8
    # CoP is on the belt, below the hip by the hip height.
    np.testing.assert_allclose(gait['cop_y_m'][stance], -gc.lowpass(
        gc.fill_gaps(raw['trochanter_y']), 100.0)[stance])


def test_lowpass_is_minus_3db_at_cutoff_with_zero_lag():
    fs = 100.0
    t = np.arange(0, 20, 1 / fs)
    for freq, expected in ((5.0, 1 / np.sqrt(2)), (1.0, 1.0), (15.0, 0.0)):
        x = np.sin(2 * np.pi * freq * t)
        y = gc.lowpass(x, fs)
        mid = slice(500, -500)
        gain = np.std(y[mid]) / np.std(x[mid])
        assert abs(gain - expected) < 0.03
        if freq <= 5.0:
            # zero lag: the filtered signal stays in phase with the input
            assert np.corrcoef(x[mid], y[mid])[0, 1] > 0.999


def test_fill_gaps_interpolates_and_rejects_empty():
    np.testing.assert_allclose(gc.fill_gaps([0.0, np.nan, np.nan, 3.0]), [0, 1, 2, 3])
    with pytest.raises(ValueError, match='no valid sample'):
        gc.fill_gaps([np.nan, np.nan])


def _message_fields(bag):
    """Every message of a gait bag: (topic, log time, stamp) and its float fields."""
    keys, values = [], []
    for raw, msg in decode_messages(bag):
        s = msg.sample[0]
        keys.append((raw.topic, raw.log_time_ns, msg.header.stamp.sec, msg.header.stamp.nanosec,
                     s.events, s.in_stance, len(msg.sample)))
        values.append([getattr(s, name) for name in (
            'hip_angle_rad', 'knee_angle_rad', 'trunk_angle_rad', 'hip_acceleration_x_m_s2',
            'hip_acceleration_y_m_s2', 'grf_x_n', 'grf_y_n', 'cop_x_m', 'cop_y_m')])
    return keys, np.array(values)


def test_conversion_reproduces_shipped_bag(tmp_path):
    """The conversion gives the shipped bag: byte for byte on one machine, to 1e-13 across CPUs.

    numpy's arctan2 takes a SIMD path on some CPUs and not on others and the last bit of a
    joint angle can differ (the shipped bag, made on an Intel Xeon, against an AMD EPYC: 17-35
    of 301 angles and velocities by 1-2 ulp), so across machines the messages are compared
    field by field: the same messages, times and events exactly, the values to 1e-13.
    """
    assert SHIPPED.is_dir()
    out = tmp_path / 'reference_gait'
    assert gc.main(['--out', str(out)]) == 0
    assert (out / 'metadata.yaml').read_bytes() == (SHIPPED / 'metadata.yaml').read_bytes()
    made_keys, made_values = _message_fields(out)
    shipped_keys, shipped_values = _message_fields(SHIPPED)
    assert made_keys == shipped_keys
    np.testing.assert_allclose(made_values, shipped_values, rtol=1e-13, atol=1e-15)
    # and a second run in another place gives the same bytes again (one machine)
    out2 = tmp_path / 'again' / 'reference_gait'
    assert gc.main(['--out', str(out2)]) == 0
    assert (out2 / 'reference_gait_0.mcap').read_bytes() == (
        out / 'reference_gait_0.mcap').read_bytes()


def test_convert_refuses_to_overwrite_and_bad_raw_file(tmp_path, capsys):
    out = tmp_path / 'g'
    assert gc.main(['--out', str(out)]) == 0
    assert gc.main(['--out', str(out)]) == 1
    assert '--force' in capsys.readouterr().err
    assert gc.main(['--out', str(out), '--force']) == 0
    bad = tmp_path / 'raw.txt'
    bad.write_text('1 2 3\n4 5 6\n')
    assert gc.main(['--raw', str(bad), '--out', str(tmp_path / 'h')]) == 1
    assert '16 columns' in capsys.readouterr().err


def test_bag_cdr_equals_rclpy_serialization():
    reader = BagReader(SHIPPED)
    raws = list(reader.messages())
    assert len(raws) == 301
    decoded = {r.log_time_ns: m for r, m in decode_messages(SHIPPED)}
    for raw in raws[::50]:
        msg = deserialize_message(raw.data, GaitReference)
        # rclpy's CDR has the same length; only padding bytes may differ (Fast DDS leaves them
        # uninitialised), so compare decoded values both ways.
        again = serialize_message(msg)
        assert len(again) == len(raw.data)
        assert deserialize_message(again, GaitReference) == msg
        other = decoded[raw.log_time_ns]
        assert len(msg.sample) == 1 and msg.sample[0].time_from_stamp_s == 0.0
        for name in ('hip_angle_rad', 'knee_angle_rad', 'grf_y_n', 'cop_x_m', 'events'):
            assert getattr(msg.sample[0], name) == getattr(other.sample[0], name)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == raw.log_time_ns


def test_default_gait_bag_is_the_installed_copy_of_the_shipped_bag():
    bag = default_gait_bag()
    assert bag.name == 'reference_gait'
    # installed by setup.py to share/fes_bags/bags (a symlink into bags/ with --symlink-install)
    assert 'share/fes_bags/bags' in str(bag)
    assert topics.GAIT_REFERENCE in BagReader(bag).topics
    for name in ('metadata.yaml', 'reference_gait_0.mcap'):
        assert (bag / name).read_bytes() == (SHIPPED / name).read_bytes()
