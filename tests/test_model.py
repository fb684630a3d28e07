"""The physical model core (rwbike_plant.model) against the paper's eqs. (11)-(12)."""

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given
from hypothesis import strategies as st

from rwbike_plant import model
from rwbike_plant.model import (
    BikeParameters,
    check_state,
    controllability_rank,
    discretise,
    dynamics,
    eigenvalues,
    integrate,
    linear_model,
    preset,
    rk4_step,
)

PRESETS = sorted(model.PRESETS)

# The paper's printed eq. (12): the non-trivial entries of A and B.
EQ12_A = {(1, 0): 22.4350, (1, 3): 0.1670, (3, 0): -22.4350, (3, 3): -9.0445}
EQ12_B = {1: -0.2918, 3: 15.7983}
PAPER_EIGENVALUES = (4.7077, 0.0, -4.6458, -9.1064)


def test_paper_preset_reproduces_eq12_to_four_decimals():
    A, B = linear_model(preset('paper'))
    for (i, j), printed in EQ12_A.items():
        assert round(A[i, j], 4) == pytest.approx(printed, abs=1e-12), (i, j, A[i, j])
    for i, printed in EQ12_B.items():
        assert round(B[i, 0], 4) == pytest.approx(printed, abs=1e-12), (i, B[i, 0])


def test_paper_preset_eigenvalues():
    A, _ = linear_model(preset('paper'))
    ev = eigenvalues(A)
    assert np.isrealobj(ev)
    np.testing.assert_allclose(ev, PAPER_EIGENVALUES, atol=1e-3)


def test_table1_preset_is_table1_as_printed():
    params = preset('table1')
    assert params.a == pytest.approx(20.1 * 0.25 ** 2 + 3.7 * 0.35 ** 2 + 1.504)
    assert params.b == pytest.approx((20.1 * 0.25 + 3.7 * 0.35) * 9.81)
    assert preset('paper').a == pytest.approx(model.PAPER_PIVOT_INERTIA_KGM2)


@pytest.mark.parametrize('name', PRESETS)
def test_structure_of_eq11(name):
    A, B = linear_model(preset(name))
    assert A.shape == (4, 4) and B.shape == (4, 1)
    zero_a = [(0, 0), (0, 2), (0, 3), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2), (3, 1), (3, 2)]
    for i, j in zero_a:
        assert A[i, j] == 0.0
    assert A[0, 1] == 1.0 and A[2, 3] == 1.0
    assert A[1, 0] == pytest.approx(-A[3, 0])
    assert B[0, 0] == 0.0 and B[2, 0] == 0.0


@pytest.mark.parametrize('name', PRESETS)
def test_controllable_and_open_loop_unstable(name):
    A, B = linear_model(preset(name))
    assert controllability_rank(A, B) == 4
    ev = eigenvalues(A)
    assert ev[0] > 0, 'the upright bike must be unstable'
    assert np.sum(np.abs(ev) < 1e-9) == 1, 'the wheel angle gives one zero eigenvalue'


@pytest.mark.parametrize('name', PRESETS)
def test_linear_model_is_the_jacobian_of_the_nonlinear_model(name):
    params = preset(name)
    A, B = linear_model(params)
    eps = 1e-6
    x0 = np.zeros(4)
    jac_x = np.column_stack([
        (dynamics(params, x0 + eps * e, 0.0) - dynamics(params, x0 - eps * e, 0.0)) / (2 * eps)
        for e in np.eye(4)])
    jac_u = (dynamics(params, x0, eps) - dynamics(params, x0, -eps)) / (2 * eps)
    np.testing.assert_allclose(jac_x, A, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(jac_u, B[:, 0], rtol=1e-7, atol=1e-8)


def test_nonlinear_model_differs_from_linear_away_from_upright():
    params = preset('paper')
    A, B = linear_model(params)
    x = np.array([0.5, 0.0, 0.0, 0.0])
    assert dynamics(params, x, 0.0)[1] == pytest.approx(params.b * math.sin(0.5) / params.a)
    assert (A @ x)[1] > dynamics(params, x, 0.0)[1]


def _fine_linear_step(A, B, x, u, dt, n=2000):
    h = dt / n
    for _ in range(n):
        x = rk4_step(lambda s: A @ s + B[:, 0] * u, x, h)
    return x


@pytest.mark.parametrize('name', PRESETS)
def test_zoh_matches_expm_and_fine_integration(name):
    A, B = linear_model(preset(name))
    dt = 0.01
    Ad, Bd = discretise(A, B, dt, 'zoh')
    np.testing.assert_allclose(Ad, scipy.linalg.expm(A * dt), rtol=1e-12, atol=1e-14)
    x, u = np.array([0.02, -0.1, 0.5, 3.0]), 2.5
    exact = _fine_linear_step(A, B, x, u, dt)
    np.testing.assert_allclose(Ad @ x + Bd[:, 0] * u, exact, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize('name', PRESETS)
def test_euler_is_eq18_and_less_accurate_than_zoh(name):
    A, B = linear_model(preset(name))
    dt = 0.01
    Ad, Bd = discretise(A, B, dt, 'euler')
    np.testing.assert_array_equal(Ad, np.eye(4) + dt * A)
    np.testing.assert_array_equal(Bd, dt * B)
    x, u = np.array([0.02, -0.1, 0.5, 3.0]), 2.5
    exact = _fine_linear_step(A, B, x, u, dt)
    Az, Bz = discretise(A, B, dt, 'zoh')
    err_euler = np.linalg.norm(Ad @ x + Bd[:, 0] * u - exact)
    err_zoh = np.linalg.norm(Az @ x + Bz[:, 0] * u - exact)
    assert err_euler > 1e4 * err_zoh
    # Euler's local error is O(δ²): bounded by δ²/2 ‖A‖ ‖Ax + Bu‖ (times a small factor).
    bound = 0.5 * dt ** 2 * np.linalg.norm(A, 2) * np.linalg.norm(A @ x + B[:, 0] * u)
    assert err_euler < 2 * bound


def test_rk4_is_fourth_order_on_the_nonlinear_model():
    params = preset('paper')
    x0 = np.array([0.05, 0.2, 0.0, -5.0])
    reference = integrate(params, x0, 3.0, 0.5, step=1e-4)
    errors = [np.linalg.norm(integrate(params, x0, 3.0, 0.5, step=h) - reference)
              for h in (0.02, 0.01, 0.005)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    for ratio in ratios:
        assert 12.0 < ratio < 20.0, ratios   # 2⁴ = 16 for a 4th-order method
    assert errors[-1] < 1e-7 * np.linalg.norm(reference)


def test_rk4_step_exact_for_cubic_polynomial_growth():
    # ẋ = 3t² written autonomously as [x, t]: RK4 integrates polynomials of degree ≤ 3 exactly.
    def f(s):
        return np.array([3.0 * s[1] ** 2, 1.0])
    s = np.array([0.0, 0.0])
    for _ in range(10):
        s = rk4_step(f, s, 0.1)
    assert s[0] == pytest.approx(1.0, abs=1e-12)


def test_integrate_holds_voltage_and_splits_duration():
    params = preset('paper')
    x0 = np.zeros(4)
    x = integrate(params, x0, 1.0, 0.0105, step=0.001)  # 11 equal steps of ~0.955 ms
    x_manual = x0
    h = 0.0105 / 11
    for _ in range(11):
        x_manual = rk4_step(lambda s: dynamics(params, s, 1.0), x_manual, h)
    np.testing.assert_allclose(x, x_manual, rtol=1e-14)
    assert x[3] > 0 and x[1] < 0  # a positive voltage spins the wheel up and tips the frame


def _finite(scale: float):
    return st.floats(-scale, scale, allow_nan=False, allow_infinity=False)


@given(state=st.tuples(_finite(1.5), _finite(20.0), _finite(1e4), _finite(500.0)),
       voltage=_finite(24.0), duration=st.floats(1e-6, 0.05), disturbance=_finite(1.0),
       name=st.sampled_from(PRESETS))
def test_integrate_is_rk4_of_the_dynamics_to_the_last_bit(state, voltage, duration,
                                                          disturbance, name):
    """The plant's float-only integrator is :func:`rk4_step` of :func:`dynamics`, exactly."""
    params = preset(name)
    n = max(1, math.ceil(duration / 0.001 - 1e-9))
    expected = np.array(state, dtype=float)
    for _ in range(n):
        expected = rk4_step(lambda s: dynamics(params, s, voltage, disturbance), expected,
                            duration / n)
    got = integrate(params, state, voltage, duration, step=0.001,
                    disturbance_torque=disturbance)
    assert np.array_equal(got, expected), (got, expected)


@pytest.mark.parametrize('bad, match', [
    ([0.0, math.nan, 0.0, 0.0], 'tilt_rate=nan'),
    ([math.inf, 0.0, 0.0, 0.0], 'tilt=inf'),
    ([0.0, 0.0, 0.0], 'must have 4 entries'),
])
def test_check_state_names_the_bad_entry(bad, match):
    with pytest.raises(ValueError, match=match):
        check_state(bad)


def test_bad_parameters_and_presets_are_refused():
    with pytest.raises(ValueError, match="unknown preset 'moon'"):
        preset('moon')
    with pytest.raises(ValueError, match='wheel_inertia_kgm2 must be a finite number > 0'):
        BikeParameters(wheel_inertia_kgm2=-1.0)
    with pytest.raises(ValueError, match='unknown model parameter'):
        preset('paper').replace(mass=3.0)
    with pytest.raises(ValueError, match="unknown discretisation 'tustin'"):
        discretise(*linear_model(preset('paper')), 0.01, 'tustin')
    with pytest.raises(ValueError, match='duration must be a finite number > 0'):
        integrate(preset('paper'), np.zeros(4), 0.0, 0.0)
