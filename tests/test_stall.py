"""System tests: the controller stalls (SIGSTOP) in stance; the plan hold bridges short stalls.

The closed loop as ``make demo`` runs it (separate processes: recorder, plant, stimulator bridge
on its mock device, controller, gait player) on the first 1.6 s of the real gait, whose first
stance is 0.18-0.98 s of the trial. The controller is stopped with SIGSTOP at a set instant of
the trial and continued with SIGCONT:

- 150 ms and 300 ms in stance: the bridge plays the plan sent with the last command
  (``plan_hold_max_s``), so the dead-man never trips, a plan row is delivered every step of the
  stall and the loop resumes after it; the leg does not collapse either (RMS within
  COLLAPSE_MARGIN_DEG of an unstalled run: a collapse through mid-stance costs the knee
  30-40 deg; COLLAPSE_ASSERTED_UP_TO_S). The issue's 1 deg criterion is proven
  where it is deterministic, offline with the same plant, controller and plan hold
  (``src/fes_controller/test/test_controller_offline.py``: within 1 deg with the plan, 3-8 deg
  worse without it); across processes unstalled runs alone spread over 4.6-7.2 deg knee RMS on
  this shared 2-core machine, so the difference of one stalled and one unstalled run is a
  benchmark figure (``stall_300ms_rms_knee_deg`` against ``no_stall_rms_knee_deg``, README),
  not a pass/fail test;
- 1 s: after the plan hold and the dead-man (``plan_hold_max_s + deadman_timeout_s`` after the
  last command) the output is zero, the status says why (the dead-man's fault, the end of the
  plan hold), and the loop resumes when the controller returns.
"""

import numpy as np
import pytest
import yaml
from fes_bringup.stall import run_with_stall, STALL_AT_S, SUBJECT
from fes_bringup.system import params_file
from fes_common.testing import private_ros_domain
from fes_msgs.msg import StimulatorStatus
import rclpy
#: A stalled run's RMS hip and knee above the unstalled one's by more than this is a collapse,
#: deg (measured across processes: +0.02 to +7.9 deg knee; a collapse through mid-stance
#: offline: 38-47 deg against 5.6).
COLLAPSE_MARGIN_DEG = 15.0
#: Stalls up to this long must not collapse the leg across processes, s. A 300 ms stall from
#: 0.22 s holds offline (within 1 deg); across processes it ended +2 to +11 deg and once
#: collapsed (+19.5 deg) while the controller took its commands for delivered: after the
#: stall the bridge's rate limits cut its first commands and it chased a flexor it believed
#: active. With what was delivered accounted (fes_controller account_delivered) fifteen runs
#: across processes ended -0.5 to +3.7 deg, median +1.2.
COLLAPSE_ASSERTED_UP_TO_S = 0.3
#: Delivery after the stop is seen this much later than the bridge decides it (its 5 ms tick,
#: the recorder's reception on a loaded machine), s.
DELIVERY_SLACK_S = 0.06


def _bridge_params():
    return yaml.safe_load(params_file(SUBJECT).read_text())['stimulator_bridge'][
        'ros__parameters']


def _run(tmp_path, gait_bag, probe, stall_s=None):
    return run_with_stall(tmp_path, gait_bag, probe, stall_s,
                          STALL_AT_S[stall_s] if stall_s else 0.0)


def _statuses(data, t_from, t_to):
    return [m for ns, m in data.status if t_from <= (ns - data.t0_ns) * 1e-9 <= t_to]


@pytest.fixture(scope='module')
def unstalled(short_gait_bag, tmp_path_factory):
    """RMS hip and knee of the loop without a stall (the reference of the stalled runs)."""
    with private_ros_domain():
        probe = rclpy.create_node('stall_reference_probe')
        try:
            _, summary, _ = _run(tmp_path_factory.mktemp('unstalled'), short_gait_bag, probe)
        finally:
            probe.destroy_node()
    return summary


def _assert_the_controller_resumes(data, t_cont):
    """After SIGCONT the controller's steps come again, with status OK."""
    assert np.sum(data.exc_t > t_cont) >= 10, 'the controller did not resume commanding'
    assert np.any(data.diag['status'][data.diag_t > t_cont + 0.1] == 0), (
        'no diagnostics with status OK after the controller returned')


def _in_stance(data, t):
    return bool(np.interp(t, data.ref_t, data.ref['in_stance'].astype(float)) > 0.5)


@pytest.mark.parametrize('stall_s', [0.15, 0.3])
def test_a_short_stall_in_stance_is_bridged_by_the_plan(stall_s, unstalled, short_gait_bag,
                                                        ros_node, tmp_path):
    data, summary, (t_stop, t_cont) = _run(tmp_path, short_gait_bag, ros_node, stall_s)
    assert _in_stance(data, t_stop) and _in_stance(data, t_cont), (
        f'the stall ({t_stop:.3f}-{t_cont:.3f} s) missed the stance: the test timed it wrong')
    assert t_cont - t_stop >= stall_s
    during = _statuses(data, t_stop, t_cont + 0.5)
    assert during, 'no stimulator status recorded around the stall'
    tripped = [m.fault_reason for m in during if m.fault == StimulatorStatus.FAULT_DEADMAN_TIMEOUT]
    assert not tripped, f'the dead-man stopped the output during a {stall_s} s stall: {tripped}'
    assert max(m.plan_steps_played for m in during) > 0, 'the bridge never played the plan'
    # Rows of the plan were delivered while the controller was stopped (the first one two
    # steps after the last command, then one per step).
    stalled = np.sum((data.stim_t > t_stop) & (data.stim_t < t_cont))
    assert stalled >= stall_s / 0.02 - 3, f'{stalled} updates delivered in a {stall_s} s stall'
    _assert_the_controller_resumes(data, t_cont)
    for joint in ('hip', 'knee'):
        key = f'rms_{joint}_deg'
        print(f'{key}: {summary[key]:.2f} deg after a {stall_s} s stall, '
              f'{unstalled[key]:.2f} deg without')
        if stall_s <= COLLAPSE_ASSERTED_UP_TO_S:
            assert summary[key] - unstalled[key] <= COLLAPSE_MARGIN_DEG, (
                f'{key} {summary[key]:.2f} after a {stall_s} s stall, {unstalled[key]:.2f} '
                'without: the leg collapsed')


def test_a_long_stall_stops_the_output_says_why_and_the_loop_resumes(
        short_gait_bag, ros_node, tmp_path):
    params = _bridge_params()
    budget = params['plan_hold_max_s'] + params['deadman_timeout_s']
    data, _, (t_stop, t_cont) = _run(tmp_path, short_gait_bag, ros_node, 1.0)
    last_command = data.exc_t[data.exc_t < t_stop]
    assert len(last_command), 'no excitation before the stall'
    t_last = float(last_command[-1])
    # Zero from plan_hold_max_s + deadman_timeout_s after the last command until it returns:
    # the stop was delivered by then and nothing but zero after it.
    before = data.stim_t < t_cont
    assert np.any(before) and np.all(data.pulse_width_us[before][-1] == 0.0), (
        'the output was not zero when the controller returned')
    stop_t = float(data.stim_t[before][-1])
    assert stop_t - t_last <= budget + DELIVERY_SLACK_S, (
        f'stopped {stop_t - t_last:.3f} s after the last command, beyond plan_hold_max_s + '
        f'deadman_timeout_s = {budget:.2f} s')
    late = before & (data.stim_t > t_last + budget + DELIVERY_SLACK_S)
    assert np.all(data.pulse_width_us[late] == 0.0), 'stimulation after the stop'
    why = _statuses(data, t_last, t_cont)
    reasons = [m.fault_reason for m in why if m.fault == StimulatorStatus.FAULT_DEADMAN_TIMEOUT]
    assert reasons and 'dead-man' in reasons[0], [m.fault_reason for m in why]
    assert any('plan hold ended' in m.plan_hold_reason for m in why), [
        m.plan_hold_reason for m in why]
    # The loop resumes: the controller's steps come again and the bridge delivers them.
    _assert_the_controller_resumes(data, t_cont)
    resumed = (data.stim_t > t_cont) & (data.pulse_width_us.sum(axis=1) > 0.0)
    assert np.any(resumed), 'stimulation did not resume after the controller returned'
