"""Run-time controller: failure fallback, stale-state zero, metrics, verdict, box QP."""

import casadi as ca
import numpy as np
import pytest

from fes_controller.boxqp import CompiledBoxQp, solve_box_qp
from fes_controller.controller import (MpcController, STATUS_OK, STATUS_SOLVER_FAILED_REUSED,
                                       STATUS_SOLVER_FAILED_ZERO, STATUS_STALE_STATE)
from fes_controller.metrics import compute_metrics, feasibility_verdict, FEASIBILITY_RULE
from fes_controller.ocp import MpcSettings, SolveResult


class FailingSolver:
    """Wraps a solver; fails (by status or by raising) on the calls listed."""

    def __init__(self, inner, fail_calls, mode='status'):
        self.inner = inner
        self.fail_calls = set(fail_calls)
        self.mode = mode
        self.calls = 0

    def solve(self, data, u_guess, x_guess=None, cold=False, previous_cost=None):
        self.calls += 1
        if self.calls in self.fail_calls:
            if self.mode == 'raise':
                raise RuntimeError('injected solver crash')
            return SolveResult(False, 'injected failure', 1, 0.0,
                               np.full_like(u_guess, np.nan), np.zeros((0, 0)))
        return self.inner.solve(data, u_guess, x_guess, cold, previous_cost)


def _inputs(n, k):
    w = np.zeros((n + 1, 8))
    t = 0.02 * (k + np.arange(n + 1))
    ref = np.column_stack([0.3 * np.sin(2 * np.pi * t / 1.2), 0.6 + 0.3 * np.cos(t * 5)])
    return w, ref


@pytest.mark.parametrize('mode', ['status', 'raise'])
def test_failed_solves_reuse_the_shifted_plan_then_command_zero(standin_model, mode):
    settings = MpcSettings(model='full', horizon_steps=10, max_consecutive_failures=3,
                           compile_c=False)
    ctrl = MpcController(standin_model, settings)
    ctrl.solver = FailingSolver(ctrl.solver, fail_calls={3, 4, 5, 6}, mode=mode)
    x = np.array([0.1, 0.0, 0.5, 0.0])
    steps = []
    for k in range(8):
        w, ref = _inputs(10, k)
        steps.append(ctrl.step(x, w, ref[1:], (0.4, 0.9)))
        if k == 1:
            plan_after_ok = ctrl.plan.copy()
    assert [s.status for s in steps] == [
        STATUS_OK, STATUS_OK, STATUS_SOLVER_FAILED_REUSED, STATUS_SOLVER_FAILED_REUSED,
        STATUS_SOLVER_FAILED_ZERO, STATUS_SOLVER_FAILED_ZERO, STATUS_OK, STATUS_OK]
    assert [s.consecutive_failures for s in steps] == [0, 0, 1, 2, 3, 4, 0, 0]
    # The first failure commands what the last good plan had for now (its shifted row 0).
    np.testing.assert_array_equal(steps[2].excitation, plan_after_ok[0])
    np.testing.assert_array_equal(steps[3].excitation, plan_after_ok[1])
    assert np.all(steps[4].excitation == 0) and np.all(steps[5].excitation == 0)
    assert 'consecutive solver failures' in steps[4].status_text
    assert np.any(steps[6].excitation > 0)
    for s in steps:
        assert np.all((s.excitation >= 0) & (s.excitation <= 1))


def test_commands_enter_the_delay_buffer_in_order(standin_model):
    ctrl = MpcController(standin_model, MpcSettings(horizon_steps=8, compile_c=False))
    assert ctrl.prediction.max_delay == 2
    x = np.array([0.1, 0.0, 0.5, 0.0])
    sent = []
    for k in range(3):
        w, ref = _inputs(8, k)
        sent.append(ctrl.step(x, w, ref[1:], (0.4, 0.9)).excitation)
    np.testing.assert_array_equal(ctrl.past[:, -1], sent[-1])
    np.testing.assert_array_equal(ctrl.past[:, -2], sent[-2])
    stale = ctrl.hold_zero(x, np.zeros(8), np.zeros(8))
    assert stale.status == STATUS_STALE_STATE and np.all(stale.excitation == 0)
    np.testing.assert_array_equal(ctrl.past[:, -2], sent[-1])
    assert ctrl.cold


def test_the_plan_sent_starts_with_the_command_and_elapse_replays_what_was_held(standin_model):
    # ControlStep.plan is what goes out as fes_msgs/ExcitationPlan: row 0 is the command, the
    # rest the solver's plan. After a stall, elapse pushes what the receivers' plan hold played
    # (fes_common.plan: u_0 through the first missed step, then row j over missed step j up to
    # the hold, then the last row played), not u_0 for every missed step.
    settings = MpcSettings(horizon_steps=8, compile_c=False)
    ctrl = MpcController(standin_model, settings)
    x = np.array([0.1, 0.0, 0.5, 0.0])
    for k in range(3):
        w, ref = _inputs(8, k)
        step = ctrl.step(x, w, ref[1:], (0.4, 0.9))
    assert step.plan.shape == (8, 4)
    np.testing.assert_array_equal(step.plan[0], step.excitation)
    assert np.all((step.plan >= 0.0) & (step.plan <= 1.0))
    sent = step.plan.copy()
    sent[2:6] = [[0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8], [0.9, 0.1, 0.2, 0.3],
                 [0.4, 0.5, 0.6, 0.7]]  # distinct rows, to see which one entered the buffer
    past_before = ctrl.past.copy()
    plan_before = ctrl.plan.copy()
    expected = [sent[0], sent[2], sent[3], sent[4], sent[4]]  # over missed steps 1..5
    for n_missed, want in enumerate(expected, start=1):
        ctrl.past[:] = past_before
        ctrl.plan = plan_before.copy()
        ctrl.sent_plan = sent.copy()
        ctrl.elapse(n_missed, x, np.zeros(8), np.zeros(8), hold_steps=4)
        np.testing.assert_array_equal(ctrl.past[:, -1], want)
    # Without a hold the last command stays in force for every missed step.
    ctrl.past[:] = past_before
    ctrl.sent_plan = sent.copy()
    ctrl.elapse(2, x, np.zeros(8), np.zeros(8), hold_steps=0)
    np.testing.assert_array_equal(ctrl.past[:, -1], past_before[:, -1])
    np.testing.assert_array_equal(ctrl.past[:, -2], past_before[:, -1])
    # A zero hold sends no plan.
    assert ctrl.hold_zero(x, np.zeros(8), np.zeros(8)).plan is None


def test_restore_undoes_the_steps_since_a_checkpoint(standin_model):
    # A step whose command is not sent (it came too late, controller_node) is undone: the
    # delay buffer, the activation estimate, the warm start and the failure count are those
    # of the checkpoint, and the same step taken again gives the same command.
    settings = MpcSettings(model='full', horizon_steps=8, compile_c=False)
    ctrl = MpcController(standin_model, settings)
    x = np.array([0.1, 0.0, 0.5, 0.0])
    for k in range(3):
        w, ref = _inputs(8, k)
        ctrl.step(x, w, ref[1:], (0.4, 0.9))
    before = (ctrl.past.copy(), ctrl.activation_state.copy(), ctrl.plan.copy(),
              ctrl.sent_plan.copy(), ctrl.previous_cost, ctrl.cold)
    checkpoint = ctrl.checkpoint()
    w, ref = _inputs(8, 3)
    undone = ctrl.step(x, w, ref[1:], (0.4, 0.9))
    ctrl.elapse(2, x, w[0], w[1], hold_steps=4)     # a later gap accounted for, undone too
    assert not np.array_equal(ctrl.past, before[0])
    ctrl.restore(checkpoint)
    np.testing.assert_array_equal(ctrl.past, before[0])
    np.testing.assert_array_equal(ctrl.activation_state, before[1])
    np.testing.assert_array_equal(ctrl.plan, before[2])
    np.testing.assert_array_equal(ctrl.sent_plan, before[3])
    assert (ctrl.previous_cost, ctrl.cold) == before[4:]
    again = ctrl.step(x, w, ref[1:], (0.4, 0.9))
    np.testing.assert_allclose(again.excitation, undone.excitation, atol=1e-12)
    # The checkpoint's copies are its own: restoring twice gives the same state.
    ctrl.restore(checkpoint)
    np.testing.assert_array_equal(ctrl.past, before[0])


def test_what_was_delivered_replaces_the_last_command_in_the_past(standin_model):
    # The bridge cut the last command to zero (a rate limit at an onset): after
    # account_delivered the delay buffer, and from it the activation estimate, are those of a
    # controller that pushed zero at that step instead (hold_zero: zero from the same state
    # and inputs); a third one that was not told keeps the command and its estimate departs.
    settings = MpcSettings(horizon_steps=8, compile_c=False)
    cut, held, untold = (MpcController(standin_model, settings) for _ in range(3))
    x = np.array([0.1, 0.0, 0.5, 0.0])
    assert not cut.account_delivered(np.zeros(4)), 'nothing was pushed yet'
    for k in range(4):
        w, ref = _inputs(8, k)
        step = cut.step(x, w, ref[1:], (0.4, 0.9))
        untold.step(x, w, ref[1:], (0.4, 0.9))
        if k < 3:
            held.step(x, w, ref[1:], (0.4, 0.9))
        else:
            held.hold_zero(x, w[0], w[1])
    assert np.any(step.excitation > 0.02), 'the test needs a non-zero command to cut'
    # The same command (within the tolerance of whole microseconds) changes nothing, nor does
    # a malformed value.
    assert not cut.account_delivered(step.excitation + 1e-3)
    assert not cut.account_delivered([np.nan, 0.0, 0.0, 0.0])
    assert not cut.account_delivered([0.1, 0.2])
    np.testing.assert_array_equal(cut.past[:, -1], step.excitation)
    assert cut.account_delivered(np.zeros(4))
    np.testing.assert_array_equal(cut.past, held.past)
    np.testing.assert_allclose(cut.activation_state, held.activation_state, atol=1e-15)
    # The corrected push is what the next missed steps hold (elapse: the last command), and
    # the estimate follows what was delivered.
    for ctrl in (cut, held, untold):
        ctrl.elapse(2, x, np.zeros(8), np.zeros(8), hold_steps=0)
    assert np.all(cut.past[:, -3:] == 0.0)
    np.testing.assert_allclose(cut.activation_state, held.activation_state, atol=1e-15)
    assert not np.allclose(untold.activation_state, held.activation_state, atol=1e-6)
    # Values beyond [0, 1] are clipped as any command is.
    assert cut.account_delivered([2.0, -1.0, 0.5, 0.5])
    np.testing.assert_array_equal(cut.past[:, -1], [1.0, 0.0, 0.5, 0.5])


def test_activation_estimate_follows_the_model_step_response(standin_model):
    # With a constant command the open-loop estimate approaches it like the model's 2nd-order
    # critically damped response delayed by the muscle's delay (30 ms: 1.5 steps, the RK4
    # substep grid is 5 ms).
    ctrl = MpcController(standin_model, MpcSettings(horizon_steps=5, compile_c=False))
    w = np.zeros(8)
    x = np.zeros(4)
    for _ in range(60):
        ctrl._advance(x, w, w, np.full(4, 0.4))
    np.testing.assert_allclose(ctrl.activation_state[0::2], 0.4, atol=1e-3)
    om = 2 * np.pi * 2.0
    ctrl.reset()
    for _ in range(5):
        ctrl._advance(x, w, w, np.full(4, 1.0))
    delay = ctrl.prediction.delay_model_s[0]
    np.testing.assert_allclose(delay, standin_model.delay_s[0], atol=1e-12)
    t = 0.02 * 5 - delay
    expected = 1 - np.exp(-om * t) * (1 + om * t)
    np.testing.assert_allclose(ctrl.activation_state[0], expected, rtol=2e-3)


def test_metrics_known_answers():
    t = np.arange(0, 2.0, 0.01)
    hip_des = 0.4 * np.sin(2 * np.pi * t)
    knee_des = 0.5 + 0.5 * np.sin(2 * np.pi * t)
    hip = hip_des - np.radians(2.0)
    knee = knee_des + np.radians(3.0) * np.sign(np.sin(4 * np.pi * t) + 1e-9)
    exc = np.zeros((t.size, 4))
    exc[t < 0.5, 0] = 1.0
    exc[:, 3] = 0.2
    m = compute_metrics(t, hip_des, hip, knee_des, knee, exc, hip_max=0.4, knee_max=1.0)
    assert m['rms_hip_deg'] == pytest.approx(2.0)
    assert m['rms_knee_deg'] == pytest.approx(3.0)
    assert m['max_hip_deg'] == pytest.approx(2.0)
    assert m['saturation_fraction']['hip_flexor'] == pytest.approx(0.25)
    assert m['saturation_fraction']['knee_extensor'] == 0.0
    assert m['mean_excitation'] == pytest.approx((0.25 + 0.2) / 4)
    assert m['cost_hip'] == pytest.approx(0.5 * 2.0 * (np.radians(2.0) / 0.4) ** 2)
    assert m['cost_knee'] == pytest.approx(2.0 * np.radians(3.0) ** 2)
    assert m['cost_excitation'] == pytest.approx(0.5 * (0.5 * 1.0 + 2.0 * 0.04))
    verdict = feasibility_verdict(m)
    # Saturated but tracking within the bounds: feasible (at the limit).
    assert verdict['feasible'] is True and verdict['tracking_within_bounds'] is True
    assert verdict['rule'] == FEASIBILITY_RULE
    # Hip error beyond its bound while a hip muscle saturates: not feasible, naming both.
    far_hip = hip_des - np.radians(8.0)
    bad = feasibility_verdict(compute_metrics(t, hip_des, far_hip, knee_des, knee, exc))
    assert bad['feasible'] is False
    assert 'RMS hip error 8.00 deg > 5 deg' in bad['reason']
    assert 'hip_flexor saturated 25.0 %' in bad['reason']
    # The same hip error with only a knee muscle saturated is not a strength limit of the hip.
    exc_knee = np.zeros_like(exc)
    exc_knee[t < 0.5, 3] = 1.0
    other = feasibility_verdict(compute_metrics(t, hip_des, far_hip, knee_des, knee, exc_knee))
    assert other['feasible'] is True and other['tracking_within_bounds'] is False
    assert 'without saturation' in other['reason']
    exc[:, 0] = 0.0
    good = feasibility_verdict(compute_metrics(t, hip_des, hip, knee_des, knee, exc))
    assert good['feasible'] is True and good['tracking_within_bounds'] is True
    # Exactly 10 % of the time saturated (15 of 150 samples: the weighted sum gives
    # 0.10000000000000002) is not more than 10 %; one sample more is.
    t150 = np.arange(150) * 0.02
    for n_sat, feasible in ((15, True), (16, False)):
        exc_n = np.zeros((150, 4))
        exc_n[:n_sat, 0] = 1.0
        m_n = compute_metrics(t150, t150 * 0 + 0.3, t150 * 0 + 0.1, t150 * 0 + 0.5,
                              t150 * 0 + 0.5, exc_n)
        assert feasibility_verdict(m_n)['feasible'] is feasible, n_sat


def test_metrics_reject_bad_input_with_a_named_field():
    t = np.arange(5) * 0.1
    with pytest.raises(ValueError, match='knee'):
        compute_metrics(t, t, t, t, t[:3], np.zeros((5, 4)))
    with pytest.raises(ValueError, match='excitation'):
        compute_metrics(t, t, t, t, t, np.zeros((5, 3)))
    with pytest.raises(ValueError, match='NaN'):
        compute_metrics(t, t, t * np.nan, t, t, np.zeros((5, 4)))


def _random_box_qp(rng, n):
    """A strictly convex box QP (H, g, lb, ub) with bounds around zero."""
    m = rng.normal(size=(n + 5, n))
    return (m.T @ m + 1e-2 * np.eye(n), rng.normal(size=n) * 5, -rng.uniform(0, 1, n),
            rng.uniform(0, 1, n))


def test_box_qp_matches_daqp_on_random_problems():
    rng = np.random.default_rng(11)
    n = 40
    qp = ca.conic('q', 'daqp', {'h': ca.Sparsity.dense(n, n), 'a': ca.Sparsity(0, n)})
    solved = 0
    for trial in range(30):
        hess, grad, lb, ub = _random_box_qp(rng, n)
        x, ok, it, _ = solve_box_qp(hess, grad, lb, ub, max_iter=100)
        ref = np.asarray(qp(h=hess, g=grad, lbx=lb, ubx=ub)['x']).ravel()
        if ok:
            solved += 1
            np.testing.assert_allclose(x, ref, atol=1e-6)
        assert np.all(x >= lb) and np.all(x <= ub)
    assert solved >= 27
    # Warm-started with the solution's own active set it ends in one iteration.
    active = np.where(ref <= lb + 1e-12, 1, np.where(ref >= ub - 1e-12, 2, 0))
    _, ok, it, _ = solve_box_qp(hess, grad, lb, ub, active)
    assert ok and it == 1


def test_compiled_box_qp_equals_the_reference():
    rng = np.random.default_rng(12)
    n = 40
    compiled = CompiledBoxQp(n)
    for trial in range(30):
        hess, grad, lb, ub = _random_box_qp(rng, n)
        guess = None if trial % 2 else rng.integers(0, 3, n)
        want = solve_box_qp(hess, grad, lb, ub, guess, max_iter=100)
        got = compiled.solve(hess, grad, lb, ub, guess, max_iter=100)
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-10)
        assert got[1:3] == want[1:3]
        np.testing.assert_array_equal(got[3], want[3])
    # Given its own buffers (no copies) it solves the same problem.
    compiled.hess[:], compiled.grad[:], compiled.lb[:], compiled.ub[:] = hess, grad, lb, ub
    again = compiled.solve(compiled.hess, compiled.grad, compiled.lb, compiled.ub, guess,
                           max_iter=100)
    np.testing.assert_array_equal(again[0], got[0])
    # A Hessian that is not positive definite on the free set: both say so.
    bad = -np.eye(n)
    assert not solve_box_qp(bad, grad, lb, ub)[1]
    assert not compiled.solve(bad, grad, lb, ub)[1]
