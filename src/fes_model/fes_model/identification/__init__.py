"""Identification of a subject's model parameters from recorded tests (issue 8).

Pure cores (no rclpy), one per test kind, each a bag's arrays in and a :class:`FitResult` out:

- :func:`identify_pendulum` (pendulum test: passive moments of eq. 6 and damping),
- :func:`identify_isometric` (isometric tests: maximum torque and eq. 5 torque-angle shape),
- :func:`identify_activation` (stimulation ramps and steps: eq. 4 pole and delay, recruitment
  threshold and saturation),
- :func:`identify_isokinetic` (isokinetic sweeps: torque-velocity slope ``b1`` and eccentric
  bound ``max_factor``).

:func:`apply_results` turns fits into a validated :class:`fes_model.profile.SubjectProfile`;
:func:`save_profile` writes it as YAML in the schema of ``config/subjects/``. The command
``identify`` (:mod:`fes_model.identification.cli`) does bag -> profile + report + figure.
"""

from fes_model.identification.fitting import (FitResult, IdentificationError,
                                              NotIdentifiableWarning, ParameterEstimate,
                                              ParameterSpec, fit_least_squares)
from fes_model.identification.pendulum import PendulumSettings, identify_pendulum
from fes_model.identification.recording import Recording, StimulationRecord

__all__ = ['FitResult', 'IdentificationError', 'NotIdentifiableWarning', 'ParameterEstimate',
           'ParameterSpec', 'PendulumSettings', 'Recording', 'StimulationRecord',
           'fit_least_squares', 'identify_pendulum']
