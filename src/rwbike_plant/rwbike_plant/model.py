"""Physical model of the stationary bicycle robot with a reaction wheel.

The equations are those of Kanjanawanishkul (Kybernetika 51(1), 2015): the nonlinear model
of eq. (6) with the DC motor of eq. (10), and its linearisation eq. (11). This module has no
ROS dependency; the plant node and the strategies both use it.

State ``x = [tilt, tilt_rate, wheel_angle, wheel_speed]`` (rad, rad/s, rad, rad/s); the
wheel angle is measured relative to the frame, as in the paper's Lagrangian eq. (3). The
input is the motor voltage ``V`` (volts).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

#: Number of states and inputs of the model.
N_STATES = 4
N_INPUTS = 1
#: State names, in the paper's order.
STATE_NAMES = ('tilt', 'tilt_rate', 'wheel_angle', 'wheel_speed')

# Parameters that are physical quantities and must be strictly positive.
_POSITIVE = (
    'bike_mass_kg', 'wheel_mass_kg', 'bike_com_height_m', 'wheel_com_height_m',
    'bike_inertia_kgm2', 'wheel_inertia_kgm2', 'motor_resistance_ohm',
    'torque_constant_nm_per_a', 'back_emf_constant_vs_per_rad', 'gear_ratio', 'gravity_m_s2',
)


@dataclass(frozen=True)
class BikeParameters:
    """Physical parameters of the bike, the wheel and the motor (the paper's Table 1).

    Attributes
    ----------
    bike_mass_kg : float
        m1, mass of the bicycle.
    wheel_mass_kg : float
        m2, mass of the reaction wheel.
    bike_com_height_m : float
        L1, height of the bicycle's centre of mass above the ground contact line (upright).
    wheel_com_height_m : float
        L2, height of the reaction wheel's centre of mass (upright).
    bike_inertia_kgm2 : float
        I1, the bicycle's moment of inertia about its centre of mass.
    wheel_inertia_kgm2 : float
        I2, the reaction wheel's moment of inertia about its axle.
    motor_resistance_ohm : float
        R_m, armature resistance.
    torque_constant_nm_per_a : float
        K_t, motor torque constant.
    back_emf_constant_vs_per_rad : float
        K_e, motor back-EMF constant.
    gear_ratio : float
        N_g, gear ratio between motor and wheel.
    gravity_m_s2 : float
        g.
    pivot_inertia_kgm2 : float or None
        When set, the value used for ``a = m1 L1² + m2 L2² + I1`` (the frame's inertia about
        the ground line without the wheel's own I2) instead of computing it from the masses.
        The ``paper`` preset sets it to reproduce the paper's printed eq. (12).
    """

    bike_mass_kg: float = 20.1
    wheel_mass_kg: float = 3.7
    bike_com_height_m: float = 0.25
    wheel_com_height_m: float = 0.35
    bike_inertia_kgm2: float = 1.504
    wheel_inertia_kgm2: float = 0.052
    motor_resistance_ohm: float = 0.71
    torque_constant_nm_per_a: float = 0.0229
    back_emf_constant_vs_per_rad: float = 0.0229
    gear_ratio: float = 25.0
    gravity_m_s2: float = 9.81
    pivot_inertia_kgm2: float | None = None

    def __post_init__(self):
        for name in _POSITIVE:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
        a = self.pivot_inertia_kgm2
        if a is not None and (not isinstance(a, (int, float)) or not math.isfinite(a) or a <= 0):
            raise ValueError(f'pivot_inertia_kgm2 must be None or a finite number > 0, got {a!r}')

    # Lumped constants of eq. (8) and eq. (10).
    @property
    def a(self) -> float:
        """``a = m1 L1² + m2 L2² + I1`` (kg m²), or ``pivot_inertia_kgm2`` when set."""
        if self.pivot_inertia_kgm2 is not None:
            return float(self.pivot_inertia_kgm2)
        return (self.bike_mass_kg * self.bike_com_height_m ** 2
                + self.wheel_mass_kg * self.wheel_com_height_m ** 2 + self.bike_inertia_kgm2)

    @property
    def b(self) -> float:
        """``b = (m1 L1 + m2 L2) g`` (N m), the gravity torque per unit ``sin(tilt)``."""
        return (self.bike_mass_kg * self.bike_com_height_m
                + self.wheel_mass_kg * self.wheel_com_height_m) * self.gravity_m_s2

    @property
    def torque_per_volt(self) -> float:
        """``N_g K_t / R_m`` (N m / V): wheel torque per volt at standstill, eq. (10)."""
        return self.gear_ratio * self.torque_constant_nm_per_a / self.motor_resistance_ohm

    @property
    def damping_nm_s(self) -> float:
        """``N_g² K_t K_e / R_m`` (N m s / rad): back-EMF torque per unit wheel speed."""
        return (self.gear_ratio ** 2 * self.torque_constant_nm_per_a
                * self.back_emf_constant_vs_per_rad / self.motor_resistance_ohm)

    def replace(self, **changes) -> BikeParameters:
        """Return a copy with some fields changed (validated like the constructor)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f'unknown model parameter(s) {sorted(unknown)}; allowed: '
                             f'{[f.name for f in dataclasses.fields(self)]}')
        return dataclasses.replace(self, **changes)


#: The paper's printed eq. (12) is consistent with a = 2.7635 kg m² rather than Table 1's
#: 3.2135 kg m² (see DESIGN.md and docs/reproduction.md): this preset reproduces eq. (12).
PAPER_PIVOT_INERTIA_KGM2 = 2.7635

PRESETS: dict[str, BikeParameters] = {
    'paper': BikeParameters(pivot_inertia_kgm2=PAPER_PIVOT_INERTIA_KGM2),
    'table1': BikeParameters(),
}


def preset(name: str) -> BikeParameters:
    """Return the parameters of a named preset.

    Parameters
    ----------
    name : str
        ``'paper'`` (reproduces eq. (12) to its printed 4 decimals) or ``'table1'`` (the
        paper's Table 1 as printed).

    Raises
    ------
    ValueError
        If the name is not a known preset.
    """
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f'unknown preset {name!r}; allowed: {sorted(PRESETS)}') from None


def check_state(x, name: str = 'state') -> np.ndarray:
    """Return ``x`` as a float array of shape (4,), or raise ValueError naming the problem."""
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.shape != (N_STATES,):
        raise ValueError(f'{name} must have {N_STATES} entries {STATE_NAMES}, got shape '
                         f'{np.shape(x)}')
    if not np.all(np.isfinite(arr)):
        bad = [f'{n}={v}' for n, v in zip(STATE_NAMES, arr) if not math.isfinite(v)]
        raise ValueError(f'{name} must be finite, got {", ".join(bad)}')
    return arr


def check_positive(value, name: str) -> float:
    """Return ``value`` as float if it is finite and > 0, else raise ValueError naming it."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number > 0, got {value!r}') from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
    return v


def wheel_torque(params: BikeParameters, voltage: float, wheel_speed: float) -> float:
    """Motor torque on the wheel, eq. (10): ``T_r = N_g K_t (V - K_e N_g φ̇) / R_m`` (N m)."""
    return params.torque_per_volt * voltage - params.damping_nm_s * wheel_speed


def dynamics(params: BikeParameters, x: np.ndarray, voltage: float,
             disturbance_torque: float = 0.0) -> np.ndarray:
    """Nonlinear model, eqs. (6) and (10): the state derivative ``ẋ = f(x, V)``.

    Parameters
    ----------
    params : BikeParameters
    x : array_like, shape (4,)
        State [tilt, tilt_rate, wheel_angle, wheel_speed].
    voltage : float
        Motor voltage (V), applied as given (saturation is the caller's business).
    disturbance_torque : float, optional
        External torque about the ground line (N m), positive in the tilt direction.

    Returns
    -------
    numpy.ndarray, shape (4,)
    """
    tilt, tilt_rate, _, wheel_speed = x
    torque = wheel_torque(params, voltage, wheel_speed)
    # Subtracting the two lines of eq. (6): a θ̈ = b sin θ − T_r (+ any external torque).
    tilt_acc = (params.b * math.sin(tilt) - torque + disturbance_torque) / params.a
    wheel_acc = torque / params.wheel_inertia_kgm2 - tilt_acc
    return np.array([tilt_rate, tilt_acc, wheel_speed, wheel_acc])


def linear_model(params: BikeParameters) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time linear model, eq. (11): ``ẋ = A x + B V``.

    Returns
    -------
    A : numpy.ndarray, shape (4, 4)
    B : numpy.ndarray, shape (4, 1)
    """
    a, b, i2 = params.a, params.b, params.wheel_inertia_kgm2
    k_v, k_w = params.torque_per_volt, params.damping_nm_s
    gain = (a + i2) / (a * i2)
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [b / a, 0.0, 0.0, k_w / a],
        [0.0, 0.0, 0.0, 1.0],
        [-b / a, 0.0, 0.0, -gain * k_w],
    ])
    B = np.array([[0.0], [-k_v / a], [0.0], [gain * k_v]])
    return A, B


DISCRETISATIONS = ('euler', 'zoh')


def discretise(A: np.ndarray, B: np.ndarray, dt: float,
               method: str = 'euler') -> tuple[np.ndarray, np.ndarray]:
    """Discretise ``ẋ = A x + B u`` with sampling time ``dt``.

    Parameters
    ----------
    A, B : numpy.ndarray
        Continuous-time matrices.
    dt : float
        Sampling time δ (s), > 0.
    method : {'euler', 'zoh'}
        ``'euler'``: the paper's eq. (18), ``A_d = I + δ A``, ``B_d = δ B``.
        ``'zoh'``: exact zero-order hold, from the matrix exponential.

    Returns
    -------
    Ad, Bd : numpy.ndarray
    """
    dt = check_positive(dt, 'dt')
    n, m = B.shape
    if method == 'euler':
        return np.eye(n) + dt * A, dt * B
    if method == 'zoh':
        block = np.zeros((n + m, n + m))
        block[:n, :n] = A
        block[:n, n:] = B
        expm = scipy.linalg.expm(block * dt)
        return expm[:n, :n], expm[:n, n:]
    raise ValueError(f'unknown discretisation {method!r}; allowed: {list(DISCRETISATIONS)}')


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``[B, AB, A²B, A³B]``, the paper's CO."""
    blocks = [B]
    for _ in range(A.shape[0] - 1):
        blocks.append(A @ blocks[-1])
    return np.hstack(blocks)


def controllability_rank(A: np.ndarray, B: np.ndarray) -> int:
    """Rank of the controllability matrix (4 means controllable)."""
    return int(np.linalg.matrix_rank(controllability_matrix(A, B)))


def eigenvalues(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``A``, sorted by decreasing real part (real when they are real)."""
    ev = np.linalg.eigvals(A)
    ev = ev[np.argsort(-ev.real)]
    return ev.real if np.allclose(ev.imag, 0.0) else ev


def rk4_step(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float) -> np.ndarray:
    """One classical Runge-Kutta step of ``ẋ = f(x)`` with step ``h`` (s)."""
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def integrate(params: BikeParameters, x: np.ndarray, voltage: float, duration: float,
              step: float = 0.001, disturbance_torque: float = 0.0) -> np.ndarray:
    """Integrate the nonlinear model over ``duration`` with the voltage held (zero-order hold).

    Parameters
    ----------
    params : BikeParameters
    x : array_like, shape (4,)
        Initial state.
    voltage : float
        Motor voltage held over the interval (V).
    duration : float
        Length of the interval (s), > 0.
    step : float, optional
        RK4 step (s); the interval is split into ``ceil(duration / step)`` equal steps.
    disturbance_torque : float, optional
        External torque held over the interval (N m).

    Returns
    -------
    numpy.ndarray, shape (4,)
        The state at the end of the interval.
    """
    duration = check_positive(duration, 'duration')
    step = check_positive(step, 'step')
    n = max(1, int(math.ceil(duration / step - 1e-9)))
    h = duration / n
    # :func:`rk4_step` of :func:`dynamics` on plain floats, the operations in the same order
    # (so the same bits), without building a numpy array per stage: the plant's hot path.
    a, b, inertia = params.a, params.b, params.wheel_inertia_kgm2
    per_volt, damping = params.torque_per_volt, params.damping_nm_s
    drive = per_volt * voltage
    sin = math.sin

    def f(tilt, tilt_rate, wheel_speed):
        torque = drive - damping * wheel_speed
        tilt_acc = (b * sin(tilt) - torque + disturbance_torque) / a
        return tilt_rate, tilt_acc, wheel_speed, torque / inertia - tilt_acc

    x0, x1, x2, x3 = (float(v) for v in np.asarray(x, dtype=float))
    half, sixth = 0.5 * h, h / 6.0
    for _ in range(n):
        k10, k11, k12, k13 = f(x0, x1, x3)
        k20, k21, k22, k23 = f(x0 + half * k10, x1 + half * k11, x3 + half * k13)
        k30, k31, k32, k33 = f(x0 + half * k20, x1 + half * k21, x3 + half * k23)
        k40, k41, k42, k43 = f(x0 + h * k30, x1 + h * k31, x3 + h * k33)
        x0 = x0 + sixth * (k10 + 2.0 * k20 + 2.0 * k30 + k40)
        x1 = x1 + sixth * (k11 + 2.0 * k21 + 2.0 * k31 + k41)
        x2 = x2 + sixth * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
        x3 = x3 + sixth * (k13 + 2.0 * k23 + 2.0 * k33 + k43)
    return np.array([x0, x1, x2, x3])
