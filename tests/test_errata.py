"""Numerical checks of the statements of the paper that docs/errata.md judges (Sec. 3, 4, 5, 7
and Appendix A.1), written from the paper's equations with numpy alone."""

import numpy as np

K_AXIS = np.array([0.0, 0.0, 1.0])


def cross(t):
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q * np.linalg.det(q)


def nearest_rotation(K):
    """Eq. (18): the rotation maximising tr[K^T R]."""
    V, _, Ut = np.linalg.svd(K)
    return V @ np.diag([1, 1, np.linalg.det(V @ Ut)]) @ Ut


def eq4(F, x, y):
    """K_01(x, y) of Eq. (4), term by term as printed."""
    k = K_AXIS
    kFk = k @ F @ k
    Ftk, Fk = np.linalg.norm(F.T @ k), np.linalg.norm(F @ k)
    return (kFk ** 4 * x ** 2 * y ** 2 + 2 * kFk ** 2 * Ftk ** 2 * x ** 2 * y + 2 * kFk ** 2 * Fk ** 2 * x * y ** 2
            + Ftk ** 4 * x ** 2 + Fk ** 4 * y ** 2 + 4 * kFk * (k @ F @ F.T @ F @ k) * x * y
            + 2 * np.linalg.norm(F @ F.T @ k) ** 2 * x + 2 * np.linalg.norm(F.T @ F @ k) ** 2 * y + np.linalg.norm(F @ F.T) ** 2
            - 0.5 * (kFk ** 2 * x * y + Ftk ** 2 * x + Fk ** 2 * y + np.linalg.norm(F) ** 2) ** 2)


def three_cameras(rng):
    """Focal lengths (f0 = 1 units), R1, R2, t1, t2 of Eq. (10) and the normalised F of Eq. (9)."""
    f = rng.uniform(0.6, 1.6, 3)
    R1, R2 = random_rotation(rng), random_rotation(rng)
    t1, t2 = rng.normal(size=3), rng.normal(size=3)
    E = {"01": cross(t1) @ R1, "02": cross(t2) @ R2, "12": cross(R1.T @ (t2 - t1)) @ R1.T @ R2}
    d = lambda g: np.diag([1, 1, g])  # noqa: E731
    F = {"01": d(f[0]) @ E["01"] @ d(f[1]), "02": d(f[0]) @ E["02"] @ d(f[2]), "12": d(f[1]) @ E["12"] @ d(f[2])}
    F = {k: v / np.linalg.norm(v) for k, v in F.items()}
    xyz = 1 / f ** 2 - 1  # Eq. (3) with f0 = 1
    return f, R1, R2, t1, t2, E, F, xyz


def test_eq4_is_quadratic_in_each_variable_but_quartic_jointly():
    # Sec. 3 calls K_01 "the quadratic polynomial in x and y": it is quadratic in x for fixed y
    # (and in y for fixed x) but of total degree 4 (x^2 y^2 survives with coefficient
    # (k, F k)^4 / 2), so along x = y it is a genuine quartic.
    rng = np.random.default_rng(1)
    *_, F, xyz = three_cameras(rng)
    F = F["01"]
    s = np.linspace(-0.5, 1.5, 11)
    along_x = np.polyfit(s, eq4(F, s, 0.3), 3)
    assert abs(along_x[0]) < 1e-9 * np.abs(along_x).max()  # no cubic term in x
    along_diagonal = np.polyfit(s, eq4(F, s, s), 5)
    assert abs(along_diagonal[0]) < 1e-9 * np.abs(along_diagonal).max()  # degree <= 4
    kFk = K_AXIS @ F @ K_AXIS
    assert np.isclose(along_diagonal[1], kFk ** 4 / 2, rtol=1e-6) and abs(along_diagonal[1]) > 1e-6


def test_sec7_step1_K02_and_K12_take_x_z_and_y_z():
    # Sec. 7, focal lengths (1) writes K_02(x, y) and K_12(x, y); Sec. 3 defines K_02(x, z) and
    # K_12(y, z). Only the latter vanish at the truth.
    rng = np.random.default_rng(2)
    for _ in range(20):
        f, *_, F, (x, y, z) = three_cameras(rng)
        if abs(y - z) < 0.1:
            continue
        scale = np.linalg.norm(F["02"] @ F["02"].T) ** 2
        assert abs(eq4(F["02"], x, z)) < 1e-10 * scale and abs(eq4(F["12"], y, z)) < 1e-10 * scale
        assert eq4(F["02"], x, y) > 1e-6 * scale or eq4(F["12"], x, y) > 1e-6 * scale


def test_eq13_is_the_quadratic_form_of_G():
    # Eq. (13) prints "= (t1; t2), G (t1; t2)": the sum is the inner product ((t1; t2), G (t1; t2))
    # with G of Eq. (14) and t12 = R1^T (t2 - t1) of Eq. (11), for any E's and t's.
    rng = np.random.default_rng(3)
    for _ in range(20):
        E01, E02, E12 = rng.normal(size=(3, 3, 3))
        R1 = random_rotation(rng)
        t1, t2 = rng.normal(size=3), rng.normal(size=3)
        t12 = R1.T @ (t2 - t1)
        total = np.linalg.norm(E01.T @ t1) ** 2 + np.linalg.norm(E02.T @ t2) ** 2 + np.linalg.norm(E12.T @ t12) ** 2
        A = R1 @ E12 @ E12.T @ R1.T
        G = np.block([[E01 @ E01.T + A, -A], [-A, E02 @ E02.T + A]])
        v = np.r_[t1, t2]
        assert np.isclose(total, v @ G @ v, rtol=1e-12)


def test_A6_holds_only_for_a_unit_norm_E():
    # (A.6) writes the first term of (A.2) as c^2, i.e. assumes |E| = 1; the E of Eq. (9)
    # (from a unit-norm F) is not of unit norm. The term does not contain R, so the maximiser
    # is unchanged either way.
    rng = np.random.default_rng(4)
    _, R1, _, t1, _, _, F, _ = three_cameras(rng)
    f = 0.7
    E = np.diag([1, 1, f]) @ F["01"] @ np.diag([1, 1, 1.3])  # Eq. (9) with f0 = 1
    assert abs(np.linalg.norm(E) - 1) > 0.05
    K = -cross(t1) @ E  # Eq. (A.4)
    for c in (0.5, 2.0):
        R = random_rotation(rng)
        lhs = np.linalg.norm(c * E - cross(t1) @ R) ** 2
        general = c ** 2 * np.linalg.norm(E) ** 2 - 2 * c * np.trace(K.T @ R) + 2 * t1 @ t1
        printed = c ** 2 - 2 * c * np.trace(K.T @ R) + 2 * t1 @ t1
        assert np.isclose(lhs, general, rtol=1e-12)
        assert not np.isclose(lhs, printed, rtol=1e-3)
        En = E / np.linalg.norm(E)
        Kn = -cross(t1) @ En
        assert np.isclose(np.linalg.norm(c * En - cross(t1) @ R) ** 2, c ** 2 - 2 * c * np.trace(Kn.T @ R) + 2 * t1 @ t1, rtol=1e-12)


def _rotations(K01, K02, K12, c=(1.0, 1.0, 1.0), sweeps=500):
    """Maximiser of c1 tr[K01^T R1] + c2 tr[K02^T R2] + c3 tr[K12^T R1^T R2] by the alternation
    of Sec. 7 (rotations, step 6) with the terms weighted by c."""
    R1 = nearest_rotation(K01)
    for _ in range(sweeps):
        R2 = nearest_rotation(c[1] * K02 + c[2] * R1 @ K12)
        R1_new = nearest_rotation(c[0] * K01 + c[2] * R2 @ K12.T)
        if np.abs(R1_new - R1).max() < 1e-15:
            break
        R1 = R1_new
    return R1, R2


def _angle(A, B):
    """Rotation angle between A and B (accurate near 0, unlike the arc cosine of the trace)."""
    return 2 * np.arcsin(min(1.0, np.linalg.norm(A - B) / np.sqrt(8)))


def test_c1_c3_of_eq15_are_irrelevant_for_one_term_not_for_the_joint_problem():
    # Appendix A.1 shows for one term that c > 0 does not move the minimiser; Sec. 5 concludes
    # that c1, c2, c3 of Eq. (15) are irrelevant. Jointly they weight the three terms: on noisy
    # E's, minimising Eq. (15) over the c's and rotations (coordinate descent: the c-step is
    # c_k = tr[K_k^T R_k] / |E_k|^2) gives other rotations than maximising Eq. (16) with c = 1.
    # On exact data both give the truth.
    rng = np.random.default_rng(5)
    moved = []
    for noisy in (False, True):
        _, R1, R2, t1, t2, E, _, _ = three_cameras(rng)
        t12 = R1.T @ (t2 - t1)
        E = {k: v * rng.uniform(0.2, 5.0) for k, v in E.items()}  # arbitrary scales (Eq. 10 up to scale)
        if noisy:
            E = {k: v + 0.05 * np.linalg.norm(v) * rng.normal(size=(3, 3)) for k, v in E.items()}
        K = [-cross(t1) @ E["01"], -cross(t2) @ E["02"], -cross(t12) @ E["12"]]  # Eq. (17)
        P1, P2 = _rotations(*K)
        c = np.ones(3)
        for _ in range(100):
            Q1, Q2 = _rotations(*K, c=c)
            c_new = np.array([np.trace(K[0].T @ Q1), np.trace(K[1].T @ Q2), np.trace(K[2].T @ Q1.T @ Q2)])
            c_new /= np.array([np.linalg.norm(E[k]) ** 2 for k in ("01", "02", "12")])
            if np.abs(c_new - c).max() < 1e-12 * np.abs(c).max():
                break
            c = c_new
        if not noisy:
            assert max(_angle(P1, R1), _angle(P2, R2), _angle(Q1, R1), _angle(Q2, R2)) < 1e-8
        else:
            moved = [_angle(P1, Q1), _angle(P2, Q2)]
            # And any other fixed weights move the maximiser of Eq. (16) too.
            W1, W2 = _rotations(*K, c=(1.0, 1.0, 4.0))
            moved.append(max(_angle(P1, W1), _angle(P2, W2)))
    assert min(moved) > 1e-3, moved  # radians, at 5 % noise on the E's
