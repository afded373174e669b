"""Topic and service names of the FES suite, in one place.

Every node takes these as defaults; all live under the ``/fes`` namespace except the standard
``/joint_states`` and ``/clock``.
"""

NAMESPACE = '/fes'

# Gait reference with preview window (fes_msgs/GaitReference), published by the player.
GAIT_REFERENCE = '/fes/gait_reference'
# Leg state (fes_msgs/LegState), published by the plant.
LEG_STATE = '/fes/leg_state'
# Standard joint states (sensor_msgs/JointState), published by the plant.
JOINT_STATES = '/joint_states'
# Muscle excitations (fes_msgs/MuscleExcitation), published by the controller.
EXCITATION = '/fes/excitation'
# The controller's whole plan at every step (fes_msgs/ExcitationPlan), sent with each excitation.
EXCITATION_PLAN = '/fes/excitation_plan'
# Controller diagnostics (fes_msgs/ControllerDiagnostics).
CONTROLLER_DIAGNOSTICS = '/fes/controller/diagnostics'
# Stimulation actually delivered (fes_msgs/StimulationCommand), published by the bridge.
STIMULATION_DELIVERED = '/fes/stimulation/delivered'
# The same message again when the bridge's limits changed what was commanded (rate limits,
# ceilings); the controller takes it as what its command became.
STIMULATION_LIMITED = '/fes/stimulation/limited'
# Stimulator status (fes_msgs/StimulatorStatus).
STIMULATOR_STATUS = '/fes/stimulator/status'
# Every frame on the stimulator wire (fes_msgs/StimulatorFrame).
STIMULATOR_FRAMES = '/fes/stimulator/frames'
# Emergency stop topic (std_msgs/Bool, True = stop) and services (std_srvs/Trigger).
EMERGENCY_STOP = '/fes/emergency_stop'
EMERGENCY_STOP_SERVICE = '/fes/stimulator/emergency_stop'
RESET_SERVICE = '/fes/stimulator/reset'
# Plant status (fes_msgs/PlantStatus, latched): rejected inputs, resets, a missing /clock.
PLANT_STATUS = '/fes/plant/status'
# Plant reset service (fes_msgs/ResetLeg).
PLANT_RESET_SERVICE = '/fes/plant/reset'
CLOCK = '/clock'
