"""Tests of systems/feedforward/canonical_form.py (DESIGN §5, Eq. 24–26)."""

from fractions import Fraction

import numpy as np
import pytest
import scipy.linalg

from multirate_arm.systems.feedforward.canonical_form import canonical_form
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.linear_model import analytic_linear_model, linear_model_from_mass_matrix
from multirate_arm.systems.plant.parameters import ArmParameters

from conftest import THREE_JOINT_M, three_joint_params

P3 = three_joint_params()
M3 = THREE_JOINT_M


@pytest.fixture(scope="module", params=["2-joint", "3-joint"])
def case(request):
    if request.param == "2-joint":
        p = ArmParameters()
        m = analytic_linear_model(p)
    else:
        p = P3
        m = linear_model_from_mass_matrix(P3, M3)
    return p, m, canonical_form(m.A, m.B, m.C)


def _exact_S(A, B, N=4):
    """Eq. 24–25 in exact rational arithmetic on the float entries (independent of scaling)."""
    n, m = B.shape
    Am = [[Fraction(x) for x in r] for r in A]
    mv = lambda v: [sum(Am[r][c] * v[c] for c in range(n)) for r in range(n)]
    vm = lambda v: [sum(v[r] * Am[r][c] for r in range(n)) for c in range(n)]
    cols = []
    for i in range(m):
        v = [Fraction(B[r, i]) for r in range(n)]
        for _ in range(N):
            cols.append(v)
            v = mv(v)
    M = [[cols[j][r] for j in range(n)] + [Fraction(int(r == c)) for c in range(n)] for r in range(n)]
    for c in range(n):                           # Gauss–Jordan inverse of H
        p = next(r for r in range(c, n) if M[r][c] != 0)
        M[c], M[p] = M[p], M[c]
        M[c] = [x / M[c][c] for x in M[c]]
        for r in range(n):
            if r != c and M[r][c] != 0:
                f = M[r][c]
                M[r] = [a - f * b for a, b in zip(M[r], M[c])]
    rows = []
    for i in range(m):
        h = M[N * (i + 1) - 1][n:]
        for _ in range(N):
            rows.append(h)
            h = vm(h)
    return np.array([[float(x) for x in r] for r in rows])


def test_S_matches_exact_rational_definition(case):
    _, m, cf = case
    Sx = _exact_S(m.A, m.B)
    # scaled float computation vs exact arithmetic: rows agree to ~1e-15 of their size
    err = np.abs(cf.S - Sx) / np.abs(Sx).max(axis=1, keepdims=True)
    assert err.max() < 1e-12
    assert cf.cond_H > 1e7 and cf.cond_H_scaled < 1e3     # scaling removes the bad conditioning
    n = m.A.shape[0]
    np.testing.assert_allclose(cf.S @ cf.S_inv, np.eye(n), atol=1e-9)   # cond(S) ≈ 1e6


def test_canonical_structure(case):
    _, m, cf = case
    n, nb = m.B.shape
    Az, Bz, S = cf.A_z, cf.B_z, cf.S
    # defining relations without S⁻¹'s amplification: S A = A_z S, S B = B_z (row-relative)
    rowscale = np.abs(S @ m.A).max(axis=1)
    assert np.max(np.abs(S @ m.A - Az @ S).max(axis=1) / rowscale) < 1e-9
    np.testing.assert_allclose(Bz, S @ m.B, rtol=0, atol=1e-12)
    srow = np.abs(S).max(axis=1)
    for i in range(nb):
        for k in range(3):          # chain of integrators z_{4i+k}' = z_{4i+k+1}
            r = 4 * i + k
            assert abs(Az[r, r + 1] - 1) < 1e-12
            others = np.delete(np.arange(n), r + 1)
            # an entry's effect relative to the unit one, in units of the rows of S: rounding
            assert np.max(np.abs(Az[r, others]) * srow[others]) / srow[r + 1] < 1e-9
            assert np.all(np.abs(Bz[r]) < 1e-12)
        np.testing.assert_allclose(Bz[4 * i + 3], np.eye(nb)[i], atol=1e-12)   # identity input
    assert list(cf.flat_indices) == [4 * i for i in range(nb)]
    assert list(cf.last_rows) == [4 * i + 3 for i in range(nb)]


def test_output_map_is_V0_zeta_plus_V1_dzeta(case):
    _, m, cf = case
    rng = np.random.default_rng(3)
    x = rng.normal(size=m.A.shape[0])
    z = cf.S @ x
    zeta, dzeta = z[cf.flat_indices], z[cf.flat_indices + 1]
    # y = C x = V0 ζ + V1 ζ' (the weights on ζ'', ζ''' are rounding)
    np.testing.assert_allclose(cf.V0 @ zeta + cf.V1 @ dzeta, m.C @ x, rtol=1e-9, atol=1e-9 * np.abs(x).max())


def test_zeros_of_V1s_plus_V0_are_transmission_zeros(case):
    p, m, cf = case
    n, nb = m.B.shape
    R = np.block([[m.A, m.B], [m.C, np.zeros((nb, nb))]])
    E = np.zeros_like(R)
    E[:n, :n] = np.eye(n)
    z = scipy.linalg.eig(R, E, right=False)
    tz = np.sort(z[np.isfinite(z)].real)
    got = np.sort(cf.zeros().real)
    np.testing.assert_allclose(got, tz, rtol=1e-8)      # two eigen-solvers, conditioning ~1e-10
    # and they are the spring zeros −k_i/d_n,i (the link is driven through k + d_n s)
    np.testing.assert_allclose(got, np.sort(-p.vector("k") / p.vector("dn")), rtol=1e-8)
    if nb == 2:
        np.testing.assert_allclose(got, [-629.72, -460.12], rtol=1e-5)   # §5 "≈ −630, −460"


def test_no_spring_damping_gives_V1_zero():
    p = ArmParameters(dn=(0.0, 0.0))
    m = analytic_linear_model(p)
    cf = canonical_form(m.A, m.B, m.C)
    # d_n = 0: relative degree 4, y = V0 ζ exactly (the seed's Eq. 43–44 are then exact)
    assert np.abs(cf.V1).max() < 1e-10 * np.abs(cf.V0).max()


def test_errors():
    with pytest.raises(UserInputError, match="multiple"):
        canonical_form(np.zeros((3, 3)), np.ones((3, 2)), np.ones((1, 3)))
    A = np.diag([1.0, 2.0, 3.0, 4.0])
    with pytest.raises(UserInputError, match="controllability indices") as e:
        canonical_form(A, np.array([[1.0], [1.0], [0.0], [0.0]]), np.ones((1, 4)))
    assert "\n" not in str(e.value)
    # output weighing ζ'': y = φ' of a chain of 3 integrators driven at the end
    A = np.diag([1.0, 1.0], 1)
    B = np.array([[0.0], [0.0], [1.0]])
    with pytest.raises(UserInputError, match="weighs"):
        canonical_form(A, B, np.array([[0.0, 0.0, 1.0]]))
