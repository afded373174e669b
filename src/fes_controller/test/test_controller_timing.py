"""Controller core timing: the first problem prepared ahead; steps that passed unserved."""

import numpy as np

from fes_controller.controller import MpcController, STATUS_OK
from fes_controller.ocp import MpcSettings


def _inputs(n, k):
    w = np.zeros((n + 1, 8))
    t = 0.02 * (k + np.arange(n + 1))
    ref = np.column_stack([0.3 * np.sin(2 * np.pi * t / 1.2), 0.6 + 0.3 * np.cos(t * 5)])
    return w, ref


def _settings():
    return MpcSettings(model='full', horizon_steps=8, compile_c=False)


def test_prepare_commits_nothing_and_matches_a_cold_first_step(standin_model):
    """prepare() runs the cold start's iterations ahead; the first step is then warm."""
    x = np.array([0.1, 0.0, 0.5, 0.0])
    w, ref = _inputs(8, 0)
    cold = MpcController(standin_model, _settings())
    first_cold = cold.step(x, w, ref[1:], (0.4, 0.9))
    ready = MpcController(standin_model, _settings())
    result = ready.prepare(x, w, ref[1:], (0.4, 0.9))
    assert result is not None and result.success and not ready.cold
    # Nothing was sent: no command in the delay buffer, activations still at rest.
    assert np.all(ready.past == 0.0) and np.all(ready.activation_state == 0.0)
    first_ready = ready.step(x, w, ref[1:], (0.4, 0.9))
    assert first_ready.status == STATUS_OK
    # One more warm iteration from the converged cold solution changes little.
    np.testing.assert_allclose(first_ready.excitation, first_cold.excitation, atol=0.02)
    assert first_ready.result.iterations <= MpcSettings().fast_iterations


def test_elapse_holds_the_last_command_for_the_steps_that_passed(standin_model):
    """A late step sees the delay buffer and the plan as if every step had been taken."""
    x = np.array([0.1, 0.0, 0.5, 0.0])
    late = MpcController(standin_model, _settings())
    regular = MpcController(standin_model, _settings())
    w, ref = _inputs(8, 0)
    sent = late.step(x, w, ref[1:], (0.4, 0.9)).excitation
    regular.step(x, w, ref[1:], (0.4, 0.9))
    plan = late.plan.copy()
    late.elapse(2, x, w[0], w[1])
    # The same command held for two more steps, as the stimulator and the plant hold it.
    for _ in range(2):
        regular._advance(x, w[0], w[1], sent)
    np.testing.assert_array_equal(late.past, regular.past)
    np.testing.assert_allclose(late.activation_state, regular.activation_state)
    np.testing.assert_array_equal(late.past[:, -1], sent)
    np.testing.assert_array_equal(late.plan[0], plan[2])  # the plan moved on two steps
    assert not late.cold
    before = late.past.copy()
    late.elapse(0, x, w[0], w[1])
    np.testing.assert_array_equal(late.past, before)
