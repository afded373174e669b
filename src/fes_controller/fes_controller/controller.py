"""The receding-horizon controller at run time (pure core, no rclpy).

:class:`MpcController` owns what one control step needs besides the optimizer: the commands
it already sent (the prediction's delay buffer), an open-loop estimate of the muscle
activations (the full model's activation states are not measured: the controller integrates
the model's activation dynamics with its own delayed commands), the warm start (shifted
previous plan) and the failure policy (a failed solve reuses the shifted plan; after
``max_consecutive_failures`` failures in a row it commands zero and says so).
"""

from dataclasses import dataclass
import time

import numpy as np

from .ocp import (make_solver, MpcSettings, NU, PredictionModel, ProblemData, shift,
                  SolveResult, StepEvaluator)

# Status codes (equal to fes_msgs/ControllerDiagnostics STATUS_*).
STATUS_OK = 0
STATUS_SOLVER_FAILED_REUSED = 1
STATUS_SOLVER_FAILED_ZERO = 2
STATUS_STALE_STATE = 3
STATUS_NO_REFERENCE = 4
STATUS_DEADLINE_MISSED = 5
STATUS_BAD_STATE = 6
STATUS_BAD_REFERENCE = 7
STATUS_REFERENCE_CONFLICT = 8
STATUS_TIME_JUMP = 9
STATUS_NO_CLOCK = 10


@dataclass
class ControlStep:
    """Outcome of one control step."""

    excitation: np.ndarray
    status: int
    status_text: str
    consecutive_failures: int
    result: SolveResult = None
    hip_error_rad: float = 0.0
    knee_error_rad: float = 0.0
    #: The whole plan (N, 4) in [0, 1] whose row 0 is ``excitation`` (None: zero held, no
    #: solve); sent as ``fes_msgs/ExcitationPlan`` for the plan hold of the bridge and plant.
    plan: np.ndarray = None


class MpcController:
    """Receding-horizon controller of eq. 8 around a ``fes_model.dynamics.LegModel``.

    Parameters
    ----------
    leg_model : LegModel
        The controller's model of the subject (may differ from the plant's).
    settings : MpcSettings
        Horizon, step, weights, model kind, solver and failure policy.
    solver : object, optional
        Replaces the solver built from ``settings`` (anything with
        ``solve(data, u_guess, x_guess, cold, previous_cost) -> SolveResult``; used to inject
        failures).
    """

    def __init__(self, leg_model, settings=None, solver=None):
        self.settings = (settings or MpcSettings()).validate()
        self.leg_model = leg_model
        s = self.settings
        self.prediction = PredictionModel.from_leg_model(
            leg_model, s.model, s.step_s, s.substeps, s.command_latency_s)
        # The activation estimate always uses the full model's activation dynamics.
        self._full = (self.prediction if s.model == 'full' else
                      PredictionModel.from_leg_model(leg_model, 'full', s.step_s, s.substeps,
                                                     s.command_latency_s))
        self.solver = solver if solver is not None else make_solver(self.prediction,
                                                                    self.settings)
        # One step of the full model on bound buffers (the activation estimate, _advance).
        self._full_step = StepEvaluator(self._full, s.compile_c)
        # The commands acting over the next step as indices into [past (row-major), command]:
        # index m >= 0 is the command sent now, m < 0 a command already sent.
        max_delay = self._full.max_delay
        self._pool = np.zeros(NU * max_delay + NU)
        self._pick = [np.where(index >= 0, NU * max_delay + np.arange(NU),
                               np.arange(NU) * max_delay + max_delay + np.minimum(index, -1))
                      for index in self._full.command_index(0)]
        self.reset()

    @property
    def horizon_steps(self):
        """Number of steps N of the horizon."""
        return int(self.settings.horizon_steps)

    def reset(self, activation=None):
        """Forget the past: no commands sent, activations at rest (or given), cold start."""
        n = self.horizon_steps
        self.past = np.zeros((NU, self.prediction.max_delay))
        self.plan = np.zeros((n, NU))
        # The plan sent with the last command (unshifted: row 0 is that command), or None.
        self.sent_plan = None
        self.x_plan = None
        self.activation_state = np.zeros(2 * NU)
        if activation is not None:
            self.activation_state[0::2] = np.clip(np.asarray(activation, float), 0.0, 1.0)
        self.consecutive_failures = 0
        self.cold = True
        # Eq. 8 cost of the plan the warm start is shifted from (None: no such plan).
        self.previous_cost = None
        # What the last push to the past started from (activation estimate, past, mechanical
        # state, gait inputs) and the command pushed: account_delivered redoes that push.
        self._last_push = None

    def model_state(self, x_mech):
        """Return the prediction's initial state: measured mechanics (+ estimated activations)."""
        x_mech = np.asarray(x_mech, dtype=float).reshape(-1)
        if self.settings.model == 'full':
            return np.concatenate([x_mech, self.activation_state])
        return x_mech.copy()

    def _advance(self, x_mech, w0, w1, command):
        """Integrate the activation estimate over one step and push ``command`` to the past."""
        self._last_push = (self.activation_state.copy(), self.past.copy(),
                           np.array(x_mech, dtype=float), np.array(w0, dtype=float),
                           np.array(w1, dtype=float), np.array(command, dtype=float))
        ev = self._full_step
        pool = self._pool
        pool[:-NU] = self.past.ravel()
        pool[-NU:] = command
        ev.e_prev[:] = pool[self._pick[0]]
        ev.e_cur[:] = pool[self._pick[1]]
        ev.x[:4] = np.asarray(x_mech, float).reshape(-1)
        ev.x[4:] = self.activation_state
        ev.w0[:] = w0
        ev.w1[:] = w1
        x_next = ev()
        if np.isfinite(x_next[4:]).all():
            self.activation_state = x_next[4:].copy()
        self.past[:, :-1] = self.past[:, 1:]
        self.past[:, -1] = command

    def step(self, x_mech, w, reference, angle_max_rad, reference_now=None):
        """Compute the excitation to command now.

        Parameters
        ----------
        x_mech : array_like (4,)
            Measured thigh angle, thigh velocity, knee angle, knee velocity (rad, rad/s).
        w : array_like (N + 1, 8)
            Gait inputs at t_0..t_N (``fes_model.gait.W_NAMES`` order).
        reference : array_like (N, 2)
            Desired hip and knee angles at t_1..t_N, rad.
        angle_max_rad : tuple of float
            Eq. 8 normalisers (hip, knee), rad.
        reference_now : tuple of float, optional
            Desired hip and knee angles at t_0, rad, for the reported errors (default: the
            first reference sample).

        Returns
        -------
        ControlStep
            The command (4, in [0, 1]) and the status; never raises for a solver failure.
        """
        s = self.settings
        w = np.asarray(w, dtype=float)
        data = ProblemData(x0=self.model_state(x_mech), past_excitation=self.past.copy(),
                           w=w, reference=np.asarray(reference, dtype=float),
                           angle_max_rad=tuple(float(v) for v in angle_max_rad))
        self.last_problem = data
        start = time.perf_counter()
        result = None
        try:
            result = self.solver.solve(data, self.plan, self.x_plan, cold=self.cold,
                                       previous_cost=self.previous_cost)
            ok = bool(result.success) and np.isfinite(result.excitation).all()
            text = result.return_status
        except Exception as exc:  # noqa: B902 - a failing solve is a status, never a crash
            ok = False
            text = f'solver raised {type(exc).__name__}: {exc}'
        if result is None:
            result = SolveResult(False, text, 0, time.perf_counter() - start,
                                 self.plan.copy(), np.zeros((0, 0)))
        if ok:
            self.cold = False
            self.consecutive_failures = 0
            plan = np.minimum(np.maximum(result.excitation, 0.0), 1.0)
            command = plan[0].copy()
            status = STATUS_OK
            self.x_plan = shift(result.states) if result.states.size else None
            self.previous_cost = result.cost_total
        else:
            self.consecutive_failures += 1
            if self.consecutive_failures >= s.max_consecutive_failures:
                plan = np.zeros_like(self.plan)
                self.cold = True
                self.previous_cost = None
                command = np.zeros(NU)
                status = STATUS_SOLVER_FAILED_ZERO
                text = (f'{self.consecutive_failures} consecutive solver failures: commanding '
                        f'zero excitation ({text})')
            else:
                plan = self.plan
                self.previous_cost = None
                command = np.clip(plan[0], 0.0, 1.0)
                status = STATUS_SOLVER_FAILED_REUSED
                text = f'solver failed, reusing the shifted previous plan ({text})'
        hip_ref0, knee_ref0 = (reference_now if reference_now is not None
                               else np.asarray(reference, float)[0])
        x_arr = np.asarray(x_mech, dtype=float)
        hip_now = x_arr[0] + w[0, 0]
        self._advance(x_arr, w[0], w[1], command)
        sent = np.array(plan, dtype=float)
        sent[0] = command
        self.sent_plan = sent
        self.plan = shift(plan)
        return ControlStep(excitation=command, status=status, status_text=text,
                           consecutive_failures=self.consecutive_failures, result=result,
                           hip_error_rad=hip_ref0 - hip_now, knee_error_rad=knee_ref0 - x_arr[2],
                           plan=sent)

    def prepare(self, x_mech, w, reference, angle_max_rad):
        """Solve the first problem ahead of time, committing nothing.

        Before a trial starts (the leg held at its initial state, the gait's first window
        known) the cold start's extra iterations can run while nothing moves; the plan is kept
        as the warm start of the first :meth:`step`, which then costs one fast iteration.
        Nothing is sent: the delay buffer and the activation estimate stay as they are.
        Arguments as for :meth:`step`.

        Returns
        -------
        SolveResult or None
            The solve's result, None when it failed (the controller then stays cold).
        """
        data = ProblemData(x0=self.model_state(x_mech), past_excitation=self.past.copy(),
                           w=np.asarray(w, dtype=float),
                           reference=np.asarray(reference, dtype=float),
                           angle_max_rad=tuple(float(v) for v in angle_max_rad))
        try:
            result = self.solver.solve(data, self.plan, self.x_plan, cold=True)
        except Exception:  # noqa: B902 - a failed preparation only leaves the start cold
            return None
        if not (result.success and np.all(np.isfinite(result.excitation))):
            return None
        self.plan = np.clip(result.excitation, 0.0, 1.0)
        self.x_plan = result.states if result.states.size else None
        self.cold = False
        self.previous_cost = result.cost_total
        return result

    def account_delivered(self, excitation, tolerance=5e-3):
        """Take what the last command became on its way to the muscles as the command sent.

        Between the controller and the muscles the stimulator bridge limits how fast a
        channel may rise (its rate limits, in pulse width and current per update) and
        quantises the pulses; what the muscles received (the delivered stimulation through
        the recruitment curves, :func:`fes_model.recruitment.stimulation_to_excitation`)
        can then be less than the command. The delay buffer and the activation estimate are
        what the predictions start from, so they must hold what was delivered: the last push
        to the past is redone with ``excitation``. After a stall the resumed controller's
        first commands jump and meet the rate limits; predicting from the commands instead
        of what was delivered made the loop chase a flexor it believed active (the stall
        benchmark, README).

        Parameters
        ----------
        excitation : array_like (4,)
            Excitation delivered in response to the last command (after every limit).
        tolerance : float
            A difference up to this on every muscle changes nothing (the pulses are whole
            microseconds: 1 us is 0.003 of excitation on the shipped recruitment curves).

        Returns
        -------
        bool
            Whether the estimate changed (False: nothing pushed yet, the same command, or a
            malformed value, which is ignored).
        """
        delivered = np.asarray(excitation, dtype=float).reshape(-1)
        if (self._last_push is None or delivered.shape != (NU,)
                or not np.all(np.isfinite(delivered))):
            return False
        delivered = np.clip(delivered, 0.0, 1.0)
        activation, past, x_mech, w0, w1, command = self._last_push
        if np.max(np.abs(delivered - command)) <= tolerance:
            return False
        self.activation_state = activation.copy()
        self.past = past.copy()
        self._advance(x_mech, w0, w1, delivered)
        return True

    def checkpoint(self):
        """Return what the next steps change, for :meth:`restore`.

        The delay buffer and the activation estimate are copied (a push changes them in
        place); the plans are kept by reference (a step replaces them, never changes them).
        """
        return (self.past.copy(), self.activation_state.copy(), self.plan, self.sent_plan,
                self.x_plan, self.consecutive_failures, self.cold, self.previous_cost,
                self._last_push)

    def restore(self, checkpoint):
        """Return to ``checkpoint``: the steps since it did not happen.

        For a step whose command is not sent (it came too late to be, see
        ``fes_controller.controller_node``): the receivers go on playing the plan sent before
        it, and the delay buffer, the activation estimate and the warm start must say that,
        not that its command acted.
        """
        (past, activation, self.plan, self.sent_plan, self.x_plan, self.consecutive_failures,
         self.cold, self.previous_cost, self._last_push) = checkpoint
        self.past = past.copy()
        self.activation_state = activation.copy()

    def elapse(self, n_steps, x_mech, w0, w1, hold_steps=0):
        """Account for ``n_steps`` control steps that passed without a new command.

        What stayed in force is pushed to the delay buffer once per step, the activation
        estimate advances, and the plan and its states shift, so the next :meth:`step` starts
        from a warm start that matches the time that really passed. Without this a step that
        comes late (a loaded machine) would treat 40 or 60 ms as 20 ms, and the real-time
        iteration's single Gauss-Newton step would start from a plan that no longer fits the
        state. What stayed in force is what the receivers' plan hold
        (:class:`fes_common.plan.PlanHold`) played: the last command through the first missed
        step, then row j of the plan sent with it over missed step j up to ``hold_steps``, then
        the last row played (held until the receivers' dead-man or stale policy ends it).

        Parameters
        ----------
        n_steps : int
            Whole control steps that passed (0: nothing to do).
        x_mech : array_like (4,)
            Mechanical state (for the activation estimate's integration).
        w0, w1 : array_like (8,)
            Gait inputs at the start and end of a step.
        hold_steps : int
            Steps of the plan the receivers play (``plan_hold_max_s / step_s``; 0: none, the
            last command is held throughout).
        """
        command = self.past[:, -1].copy()
        sent = self.sent_plan
        for j in range(1, max(0, int(n_steps)) + 1):
            if sent is not None and 2 <= j <= int(hold_steps) and j < len(sent):
                command = sent[j]
            self._advance(np.asarray(x_mech, float), np.asarray(w0, float),
                          np.asarray(w1, float), command)
            self.plan = shift(self.plan)
            if self.x_plan is not None:
                self.x_plan = shift(self.x_plan)

    def hold_zero(self, x_mech, w0, w1, status=STATUS_STALE_STATE, text='stale leg state'):
        """Command zero without solving (stale state, no reference); keeps the past consistent.

        Parameters
        ----------
        x_mech : array_like (4,)
            Last known mechanical state (for the activation estimate).
        w0, w1 : array_like (8,)
            Gait inputs at the start and end of the step.
        status : int
            STATUS_* to report.
        text : str
            Reason, for the diagnostics.
        """
        command = np.zeros(NU)
        self._advance(np.asarray(x_mech, float), np.asarray(w0, float), np.asarray(w1, float),
                      command)
        self.plan = shift(np.zeros_like(self.plan))
        self.sent_plan = None
        self.x_plan = None
        self.cold = True
        self.previous_cost = None
        return ControlStep(excitation=command, status=status, status_text=text,
                           consecutive_failures=self.consecutive_failures)
