"""repc_companion.vehicle"""

from repc_companion.vehicle.attitude import (
    AttitudeSetpoint,
    attitude_from_body_z,
    attitude_thrust_setpoint,
    setpoint_to_thrust_vector,
    thrust_vector_to_setpoint,
)
from repc_companion.vehicle.base import DynamicsModel
from repc_companion.vehicle.constants import GRAVITY_M_S2
from repc_companion.vehicle.frames import (
    euler_zyx_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_euler_zyx,
    quat_to_rotation_matrix,
    rotation_matrix_to_quat,
)
from repc_companion.vehicle.quadrotor import (
    HEXAROTOR_3_46KG,
    QUADROTOR_0_79KG,
    QuadrotorTranslational,
    QuadrotorTranslationalLag,
    VehicleParams,
)
from repc_companion.vehicle.skid_steer import SKID_STEER_50KG, SkidSteer, SkidSteerParams
from repc_companion.vehicle.thrust_curve import ThrustCurve

__all__ = [
    "GRAVITY_M_S2",
    "HEXAROTOR_3_46KG",
    "QUADROTOR_0_79KG",
    "SKID_STEER_50KG",
    "AttitudeSetpoint",
    "DynamicsModel",
    "QuadrotorTranslational",
    "QuadrotorTranslationalLag",
    "SkidSteer",
    "SkidSteerParams",
    "ThrustCurve",
    "VehicleParams",
    "attitude_from_body_z",
    "attitude_thrust_setpoint",
    "euler_zyx_to_quat",
    "quat_conjugate",
    "quat_multiply",
    "quat_normalize",
    "quat_rotate",
    "quat_to_euler_zyx",
    "quat_to_rotation_matrix",
    "rotation_matrix_to_quat",
    "setpoint_to_thrust_vector",
    "thrust_vector_to_setpoint",
]
