"""Thrust acceleration vector (NED) <-> autopilot attitude + normalized thrust setpoint.

DESIGN.md section 3: body z (FRD, pointing down) ``z_b = -u / |u|``; collective thrust
``T = mass |u|``; with the yaw setpoint psi::

    x_c = [cos psi, sin psi, 0],  y_b = (z_b x x_c) / |z_b x x_c|,  x_b = y_b x z_b,
    R = [x_b y_b z_b]   (body FRD -> NED),  q_wxyz = quat(R)

and ``thrust_norm = curve.throttle(T)`` (the explicit thrust model in ``thrust_curve``).

Yaw note: this construction (the default, as DESIGN.md specifies) keeps the body y axis
perpendicular to x_c, so the heading is exact in the Z-X-Y Euler sense. The aerospace ZYX yaw
of q equals psi exactly only for a pure pitch or pure roll; otherwise it differs by an amount
second order in tilt: at most 0.22 deg at 5 deg tilt, 0.88 deg at 10, 3.6 deg at 20 and
11.4 deg at 35 deg (diagonal tilt). ``zyx_yaw_exact=True`` uses PX4's construction instead
(``y_c = [-sin psi, cos psi, 0]``, ``x_b = y_c x z_b`` normalized, ``y_b = z_b x x_b``), which
makes the ZYX yaw exactly psi. Either way the body z axis, i.e. the thrust direction the
translational controller relies on, is exact.

Limits (vertical-component priority, the altitude-first choice):

1. Thrust pointing at or below the horizon (``-u_z <= 0``; the vehicle would have to be
   inverted) gets a tiny upward component instead. With limits 2 and 4 this yields minimum
   thrust tilted at ``tilt_max`` towards the requested horizontal direction (the least
   upward, most horizontal thrust available), or level minimum thrust when the request has
   no horizontal part (e.g. ``u = 0``).
2. Tilt above ``tilt_max``: the horizontal part is scaled down, the vertical kept.
3. ``|u| > T_max / mass``: the horizontal part is reduced first, keeping the vertical; if the
   vertical alone exceeds the limit, the thrust is vertical at ``T_max``.
4. ``T < T_min``: the magnitude is raised to ``T_min`` along the (clamped) direction.

Every adjustment is reported in the returned ``AttitudeSetpoint``; the output is always finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from repc_companion.vehicle import setpoint_native as _native
from repc_companion.vehicle.frames import quat_to_rotation_matrix, rotation_rows_to_quat
from repc_companion.vehicle.quadrotor import VehicleParams
from repc_companion.vehicle.thrust_curve import ThrustCurve

# Smallest upward thrust acceleration used to define a direction (m/s^2).
_MIN_UP_ACC_M_S2 = 1e-6
# Horizontal requests below this are treated as "no horizontal direction" (m/s^2).
_MIN_HORIZONTAL_M_S2 = 1e-12
# Requests are shrunk (direction kept) to this magnitude before any norm is taken (m/s^2).
_MAX_REQUEST_M_S2 = 1e6


@dataclass(slots=True)
class AttitudeSetpoint:
    """An attitude + thrust setpoint and what had to be changed to produce it (a value; not
    frozen: built every cycle on the latency path, where a frozen ``__init__`` costs 2.5x).

    Attributes
    ----------
    q_wxyz : ndarray, shape (4,)
        Attitude, body FRD -> NED, unit, ``w >= 0``.
    thrust_norm : float
        Normalized collective thrust in [0, 1].
    thrust_n : float
        Collective thrust (N) that ``thrust_norm`` produces through the curve.
    u_applied_ned_m_s2 : ndarray, shape (3,)
        The thrust acceleration the setpoint realizes (after the adjustments below).
    tilt_rad : float
        Angle between the body z axis and NED down.
    tilt_clamped : bool
        The requested tilt exceeded ``tilt_max`` (or the request pointed at/below the
        horizon) and the horizontal part was reduced.
    thrust_saturated : bool
        The requested magnitude was outside ``[T_min, T_max]`` (or outside the curve's range).
    inverted_request : bool
        The request had no upward component (``-u_z <= 0``, including ``u ~ 0``).
    invalid_input : bool
        u or yaw was not finite; the setpoint is level at the yaw (0 if not finite) and hover
        thrust.
    """

    q_wxyz: np.ndarray
    thrust_norm: float
    thrust_n: float
    u_applied_ned_m_s2: np.ndarray
    tilt_rad: float
    tilt_clamped: bool
    thrust_saturated: bool
    inverted_request: bool
    invalid_input: bool

    @property
    def saturated(self) -> bool:
        """Any limit or fallback was applied."""
        flags = (self.tilt_clamped, self.thrust_saturated, self.inverted_request)
        return any(flags) or self.invalid_input


def attitude_from_body_z(
    z_b_ned: np.ndarray, yaw_rad: float, zyx_yaw_exact: bool = False
) -> np.ndarray:
    """Rotation matrix (body FRD -> NED) with body z axis ``z_b_ned`` and yaw setpoint.

    Parameters
    ----------
    z_b_ned : ndarray, shape (3,)
        Unit body z axis in NED with tilt < 90 deg (``z_b[2] > 0``).
    yaw_rad : float
    zyx_yaw_exact : bool
        False: DESIGN.md construction (x_c based); True: PX4 construction (y_c based, ZYX
        yaw exactly ``yaw_rad``). See the module docstring.

    Returns
    -------
    ndarray, shape (3, 3)
        ``[x_b y_b z_b]`` as columns.
    """
    z_b = z_b_ned if isinstance(z_b_ned, tuple) else np.asarray(z_b_ned, dtype=float).tolist()
    return np.array(_body_axes(z_b, yaw_rad, zyx_yaw_exact)).T


def _body_axes(z_b, yaw_rad: float, zyx_yaw_exact: bool):
    """(x_b, y_b, z_b) of ``attitude_from_body_z`` as 3-float tuples (the matrix's columns)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    if zyx_yaw_exact:
        x_b = _unit(_cross((-s, c, 0.0), z_b))
        y_b = _cross(z_b, x_b)
    else:
        y_b = _unit(_cross(z_b, (c, s, 0.0)))
        x_b = _cross(y_b, z_b)
    return x_b, y_b, tuple(z_b)


def _norm2(a: float, b: float) -> float:
    """sqrt(a^2 + b^2) of two finite floats below 1e150 (the requests are shrunk to 1e6
    first). Not ``math.hypot``: its algorithm changed between CPython versions, and the
    compiled setpoint (``_setpoint.c``) must equal this bit for bit on every one."""
    return math.sqrt(a * a + b * b)


def _cross(a, b) -> tuple[float, float, float]:
    """3-vector cross product on floats (numpy's is ~20x slower for one pair)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a) -> tuple[float, float, float]:
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    return (a[0] / n, a[1] / n, a[2] / n)


def _limit_thrust_vector(
    u: tuple[float, float, float], params: VehicleParams, a_max: float, a_min: float
) -> tuple[tuple[float, float, float], bool, bool, bool]:
    """Apply limits 1-4 of the module docstring to ``u`` (3 finite floats). Returns
    (u_applied (3 floats), tilt, thrust, inverted). Plain floats: this runs every cycle."""
    big = max(abs(u[0]), abs(u[1]), abs(u[2]))
    if big > _MAX_REQUEST_M_S2:
        # Far beyond any limit: shrink (direction kept) so that norms cannot overflow.
        f = _MAX_REQUEST_M_S2 / big
        u = (u[0] * f, u[1] * f, u[2] * f)
    tan_tilt = math.tan(params.tilt_max_rad)
    up = -u[2]
    h_norm = _norm2(u[0], u[1])
    if h_norm > _MIN_HORIZONTAL_M_S2:
        h_dir = (u[0] / h_norm, u[1] / h_norm)
    else:
        h_dir = (0.0, 0.0)
        h_norm = 0.0
    inverted = up <= 0.0
    tilt_clamped = False
    if up < _MIN_UP_ACC_M_S2:
        up = _MIN_UP_ACC_M_S2
    if h_norm > up * tan_tilt:
        h_norm = up * tan_tilt
        tilt_clamped = True
    thrust_saturated = False
    mag = _norm2(up, h_norm)
    if mag > a_max:
        thrust_saturated = True
        if up >= a_max:
            up, h_norm = a_max, 0.0
        else:
            h_norm = math.sqrt(max(a_max * a_max - up * up, 0.0))
    elif mag < a_min:
        thrust_saturated = True
        scale = a_min / mag
        up *= scale
        h_norm *= scale
    return (h_dir[0] * h_norm, h_dir[1] * h_norm, -up), tilt_clamped, thrust_saturated, inverted


def thrust_vector_to_setpoint(
    u_ned_m_s2: np.ndarray,
    yaw_rad: float,
    params: VehicleParams,
    curve: ThrustCurve | None = None,
    zyx_yaw_exact: bool = False,
) -> AttitudeSetpoint:
    """Map a thrust acceleration vector to an attitude quaternion and normalized thrust.

    Parameters
    ----------
    u_ned_m_s2 : ndarray, shape (3,)
        Desired thrust acceleration (NED, m/s^2); hover is ``[0, 0, -g]``.
    yaw_rad : float
        Yaw setpoint psi (rad, from north towards east).
    params : VehicleParams
        Mass, thrust and tilt limits.
    curve : ThrustCurve, optional
        Thrust model used for the normalization; default ``params.thrust_curve``.
    zyx_yaw_exact : bool
        Yaw construction, see ``attitude_from_body_z`` (default: DESIGN.md's).

    Returns
    -------
    AttitudeSetpoint
        Always finite; flags report every limit applied (see the module docstring).

    The loop's case (``u`` a float64 ndarray of shape (3,), ``params`` a ``VehicleParams``
    and ``curve`` a ``ThrustCurve``) runs the compiled kernel when it is built and selected
    (``setpoint_native``); it returns what ``_thrust_vector_to_setpoint_py``, the reference
    and the fallback for everything else, returns.
    """
    curve = params.thrust_curve if curve is None else curve
    r = _compiled(u_ned_m_s2, yaw_rad, params, curve, zyx_yaw_exact)
    if r is not None:
        return AttitudeSetpoint(np.array(r[0]), r[1], r[2], np.array(r[3]), r[4], r[5],
                                r[6], r[7], r[8])
    return _thrust_vector_to_setpoint_py(u_ned_m_s2, yaw_rad, params, curve, zyx_yaw_exact)


def attitude_thrust_setpoint(
    u_ned_m_s2: np.ndarray,
    yaw_rad: float,
    params: VehicleParams,
    curve: ThrustCurve | None = None,
) -> tuple:
    """``(q_wxyz, thrust_norm, u_realized)`` of :func:`thrust_vector_to_setpoint`: what the
    loop sends, without the rest of the ``AttitudeSetpoint`` (q is a 4-tuple of floats on the
    compiled path, the (4,) array otherwise; the same numbers). ``u_realized`` is the thrust
    acceleration the setpoint realizes, (3,) ndarray, when a limit changed the request (tilt,
    thrust range, no upward component); None when the request is flown as given."""
    curve = params.thrust_curve if curve is None else curve
    r = _compiled(u_ned_m_s2, yaw_rad, params, curve, False)
    if r is not None:      # r[5:8]: tilt_clamped, thrust_saturated, inverted_request
        return r[0], r[1], (np.array(r[3]) if r[5] or r[6] or r[7] else None)
    sp = _thrust_vector_to_setpoint_py(u_ned_m_s2, yaw_rad, params, curve, False)
    limited = sp.tilt_clamped or sp.thrust_saturated or sp.inverted_request
    return sp.q_wxyz, float(sp.thrust_norm), (sp.u_applied_ned_m_s2 if limited else None)


def _compiled(u_ned_m_s2, yaw_rad, params, curve, zyx_yaw_exact):
    """The compiled kernel's result tuple for the loop's case (``u`` a float64 ndarray of
    shape (3,), ``params`` a ``VehicleParams``, ``curve`` a ``ThrustCurve``), or None (the
    Python reference decides)."""
    fast = _native.fast
    if fast is not None and type(u_ned_m_s2) is np.ndarray and u_ned_m_s2.shape == (3,) \
            and u_ned_m_s2.dtype == np.float64 and type(curve) is ThrustCurve \
            and type(params) is VehicleParams:           # the control loop's case, every cycle
        ux, uy, uz = u_ned_m_s2.tolist()
        return fast(ux, uy, uz, yaw_rad, zyx_yaw_exact, _kernel_consts(params, curve))
    return None


# (id(params), id(curve)) -> (params, curve, the kernel's constants). The entry holds both
# objects, so neither id can be reused by another object while its entry exists; bounded
# (cleared when full). Both are frozen dataclasses: the constants cannot go stale.
_CONSTS: dict[tuple[int, int], tuple[VehicleParams, ThrustCurve, tuple[float, ...]]] = {}
_CONSTS_MAX = 8
_LAST: tuple = (None, None, ())  # the entry used last (the loop's: no dict look-up)


def _kernel_consts(params: VehicleParams, curve: ThrustCurve) -> tuple[float, ...]:
    """The per-(params, curve) numbers ``_setpoint.setpoint`` takes, computed by the same
    expressions as ``_thrust_vector_to_setpoint_py`` / ``_limit_thrust_vector`` /
    ``ThrustCurve``: tan(tilt_max), a_max, a_min, mass, gravity, the curve's linear share
    a = 1 - thr_mdl_fac, curve T_max."""
    global _LAST
    hit = _LAST
    if hit[0] is params and hit[1] is curve:
        return hit[2]
    hit = _CONSTS.get((id(params), id(curve)))
    if hit is not None and hit[0] is params and hit[1] is curve:
        _LAST = hit
        return hit[2]
    mass = params.mass_kg
    consts = (float(math.tan(params.tilt_max_rad)), float(params.t_max_n / mass),
              float(params.t_min_n / mass), float(mass), float(params.gravity_m_s2),
              float(curve.linear_share), float(curve.t_max_n))
    if len(_CONSTS) >= _CONSTS_MAX:
        _CONSTS.clear()
    _LAST = _CONSTS[(id(params), id(curve))] = (params, curve, consts)
    return consts


def _thrust_vector_to_setpoint_py(
    u_ned_m_s2: np.ndarray,
    yaw_rad: float,
    params: VehicleParams,
    curve: ThrustCurve | None = None,
    zyx_yaw_exact: bool = False,
) -> AttitudeSetpoint:
    """``thrust_vector_to_setpoint`` in Python: the reference the compiled kernel is tested
    against and the fallback for every input the kernel does not take."""
    curve = params.thrust_curve if curve is None else curve
    mass = params.mass_kg
    if type(u_ned_m_s2) is np.ndarray and u_ned_m_s2.shape == (3,) and \
            u_ned_m_s2.dtype == np.float64:          # the control loop's case, every cycle
        u = tuple(u_ned_m_s2.tolist())
    else:
        u_arr = np.asarray(u_ned_m_s2, dtype=float).reshape(-1)
        if u_arr.shape != (3,):
            raise ValueError(f"u_ned_m_s2 must have shape (3,), got {u_arr.shape}")
        u = tuple(u_arr.tolist())
    isfinite = math.isfinite
    invalid = not (isfinite(u[0]) and isfinite(u[1]) and isfinite(u[2]) and isfinite(yaw_rad))
    if invalid:
        yaw_rad = yaw_rad if math.isfinite(yaw_rad) else 0.0
        u = (0.0, 0.0, -params.gravity_m_s2)
    a_max = params.t_max_n / mass
    a_min = params.t_min_n / mass
    u_app, tilt_clamped, thrust_sat, inverted = _limit_thrust_vector(u, params, a_max, a_min)
    mag = math.sqrt(u_app[0] * u_app[0] + u_app[1] * u_app[1] + u_app[2] * u_app[2])
    z_b = (-u_app[0] / mag, -u_app[1] / mag, -u_app[2] / mag)
    x_b, y_b, _z = _body_axes(z_b, yaw_rad, zyx_yaw_exact)
    # the rotation matrix's rows are (x_b[i], y_b[i], z_b[i]): its columns are the axes
    q = np.array(rotation_rows_to_quat(((x_b[0], y_b[0], z_b[0]), (x_b[1], y_b[1], z_b[1]),
                                        (x_b[2], y_b[2], z_b[2]))))
    thrust_n = mass * mag
    thrust_norm = curve.throttle(thrust_n)
    realized_n = curve.thrust_n(thrust_norm)
    if not math.isclose(realized_n, thrust_n, rel_tol=1e-9, abs_tol=1e-12):
        # The curve passed in cannot produce this thrust (curve differs from params).
        thrust_sat = True
        f = realized_n / thrust_n
        u_app = (u_app[0] * f, u_app[1] * f, u_app[2] * f)
        thrust_n = realized_n
    tilt = math.atan2(_norm2(z_b[0], z_b[1]), z_b[2])
    return AttitudeSetpoint(
        q_wxyz=q,
        thrust_norm=float(thrust_norm),
        thrust_n=float(thrust_n),
        u_applied_ned_m_s2=np.array(u_app),
        tilt_rad=tilt,
        tilt_clamped=tilt_clamped and not invalid,
        thrust_saturated=thrust_sat and not invalid,
        inverted_request=inverted and not invalid,
        invalid_input=invalid,
    )


def setpoint_to_thrust_vector(
    q_wxyz: np.ndarray,
    thrust_norm: float,
    params: VehicleParams,
    curve: ThrustCurve | None = None,
) -> np.ndarray:
    """Thrust acceleration vector (NED, m/s^2) realized by an attitude + normalized thrust.

    Parameters
    ----------
    q_wxyz : ndarray, shape (4,)
        Attitude body FRD -> NED (normalized internally).
    thrust_norm : float
        Normalized thrust; clipped to [0, 1].
    params : VehicleParams
    curve : ThrustCurve, optional
        Default ``params.thrust_curve``.

    Returns
    -------
    ndarray, shape (3,)
        ``-z_b * T(thrust_norm) / mass``.

    Raises
    ------
    ValueError
        If ``q_wxyz`` has a zero or non-finite norm.
    """
    curve = params.thrust_curve if curve is None else curve
    z_b = quat_to_rotation_matrix(q_wxyz)[:, 2]
    return -z_b * curve.thrust_n(thrust_norm) / params.mass_kg
