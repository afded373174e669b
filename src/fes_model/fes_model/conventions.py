"""Every sign convention of the leg model, in one place.

Frames and angles
-----------------
- World frame: x forward (walking direction), y up, sagittal plane (REP 103 planar). Gravity
  acts along -y. Positions of the centre of pressure are relative to the hip joint, world axes.
- Thigh angle ``thigh_angle`` (the paper's phi_H in eq. 1): absolute angle of the thigh from the
  downward vertical, forward (thigh swinging ahead of the hip) positive.
- Trunk angle ``trunk_angle``: absolute angle of the trunk from the upward vertical, forward lean
  positive.
- Hip angle ``hip_angle`` (joint angle, what hip muscles and hip passive torques see): thigh
  relative to trunk, flexion positive: ``hip_angle = thigh_angle + trunk_angle``. A forward
  leaning trunk closes the angle between trunk and thigh, i.e. flexes the hip.
- Knee angle ``knee_angle`` (the paper's phi_K): knee flexion positive (shank behind the thigh
  line). Absolute shank angle from the downward vertical: ``shank_angle = thigh_angle -
  knee_angle``.

Torques
-------
- Joint torques are positive in the flexion direction of each joint, for both hip and knee
  (the paper's eq. 2 writes the knee with the opposite sign because its M_K is extension
  positive; here ``tau_knee = tau_knee_flexor - tau_knee_extensor + tau_knee_passive``).
- Passive torques (eq. 6) are the moments the passive tissues exert on the joint, flexion
  positive (Riener and Edrich 1999 report them this way). The paper's tau_p is the opposite
  (``M_H = tau_f - tau_e - tau_p``), so our ``tau_passive = -tau_p(paper)``. Damping opposes the
  joint velocity: ``-K * joint_velocity``.
- Muscle torques (eq. 3) are positive magnitudes; a flexor adds, an extensor subtracts.
- Torque-velocity (the paper's G = 1 + b1 * velocity): the velocity is the muscle's shortening
  velocity, positive in the direction the muscle acts: ``+joint_velocity`` for a flexor,
  ``-joint_velocity`` for an extensor. With b1 < 0 (Anderson et al. 2007) a shortening muscle
  produces less torque and a lengthening one more, bounded to ``[0, max_factor]``.
- Torque-angle (eq. 5) polynomials take the joint angle (hip angle or knee angle) in rad with
  the flexion-positive convention above. Checked: the maxima of the Anderson et al. 2007
  curves land at the tabulated angles with this convention (hip extension 53 deg, hip flexion
  -12 deg, knee extension 65 deg, knee flexion 30 deg); see the test
  ``test_model_muscles.py::test_torque_angle_maxima_at_tabulated_angles``.

Equation of motion (derived here by Lagrange, checked by an energy test)
----------------------------------------------------------------------
Generalised coordinates q = (thigh_angle th, knee_angle k), shank angle s = th - k. With
T = 1/2 (m_T d_T^2 + J_T) th'^2 + 1/2 m_S |v_S|^2 + 1/2 J_S s'^2 and
V = -g [(m_T d_T + m_S L_T) cos th + m_S d_S cos s], the mass matrix is
[[M11, -M12], [-M12, M22]] with M11, M12, M22 exactly as printed in the paper, and::

     M11 th'' - M12 k'' + h (k'^2 - 2 th' k') + g1 = tau_H + Q_H
    -M12 th'' + M22 k'' + h th'^2              - g2 = tau_K + Q_K

with h = m_S L_T d_S sin k, g1 = g [m_T d_T sin th + m_S (L_T sin th + d_S sin s)],
g2 = m_S g d_S sin s. This is the form of docs/model.md (the paper's eq. 1 as printed mixes two
knee conventions). The generalised forces of the joint torques are exactly (tau_H, tau_K)
because the virtual work is tau_H d(hip_angle) + tau_K d(knee_angle) and, with the trunk
prescribed, d(hip_angle) = d(thigh_angle).

Moving base: the hip is accelerated by (a_x, a_y) (world frame). In the hip's translating frame
every mass feels the added gravity -m a, so ``g sin(phi)`` becomes
``(g + a_y) sin(phi) + a_x cos(phi)`` for each segment angle phi.

Ground reaction force F = (F_x, F_y) acting at a point P of the shank-foot (centre of pressure,
relative to the hip): its generalised forces are J^T F for the point fixed on the shank, i.e.
Q_H = P x F (moment about the hip) and Q_K = -(P - P_knee) x F (minus the moment about the knee),
with P_knee = L_T (sin th, -cos th) and a x b = a_x b_y - a_y b_x.

Muscle index order (= fes_msgs/MuscleExcitation)
----------------------------------------------
0 hip flexor, 1 hip extensor, 2 knee flexor, 3 knee extensor.
"""

import math

HIP_FLEXOR = 0
HIP_EXTENSOR = 1
KNEE_FLEXOR = 2
KNEE_EXTENSOR = 3
NUM_MUSCLES = 4

MUSCLE_NAMES = ('hip_flexor', 'hip_extensor', 'knee_flexor', 'knee_extensor')
# Joint each muscle spans (0 = hip, 1 = knee) and its direction (+1 flexor, -1 extensor).
MUSCLE_JOINT = (0, 0, 1, 1)
MUSCLE_SIGN = (1.0, -1.0, 1.0, -1.0)

JOINT_NAMES = ('hip', 'knee')
HIP = 0
KNEE = 1

# Mechanical state x_mech order.
X_THIGH_ANGLE = 0
X_THIGH_VELOCITY = 1
X_KNEE_ANGLE = 2
X_KNEE_VELOCITY = 3
X_MECH_NAMES = ('thigh_angle_rad', 'thigh_velocity_rad_s', 'knee_angle_rad',
                'knee_velocity_rad_s')

STANDARD_GRAVITY_M_S2 = 9.80665


def hip_angle_from_thigh(thigh_angle_rad, trunk_angle_rad):
    """Hip joint angle (flexion positive) from the absolute thigh and trunk angles, rad."""
    return thigh_angle_rad + trunk_angle_rad


def thigh_angle_from_hip(hip_angle_rad, trunk_angle_rad):
    """Absolute thigh angle from the hip joint angle and the trunk angle, rad."""
    return hip_angle_rad - trunk_angle_rad


def shank_angle(thigh_angle_rad, knee_angle_rad):
    """Absolute shank angle from the downward vertical, forward positive, rad."""
    return thigh_angle_rad - knee_angle_rad


def deg(angle_rad):
    """Convert rad to deg (for messages and logs)."""
    return angle_rad * 180.0 / math.pi
