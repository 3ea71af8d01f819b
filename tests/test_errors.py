"""Every bad input gets a typed error naming the argument."""

import numpy as np
import pytest

import threeview
from helpers import observe, scenes


@pytest.fixture(scope="module")
def data():
    (scene, rng), = list(scenes(21, 1))
    Fs, m = observe(scene, rng)
    return scene, Fs, m


def call(data, **over):
    scene, Fs, m = data
    args = {"F01": Fs[0], "F02": Fs[1], "F12": Fs[2], "matches01": m[0], "matches02": m[1], "matches12": m[2]}
    kw = {"image_size": scene.image_size}
    for k, v in over.items():
        (args if k in args else kw)[k] = v
    return threeview.decompose(*args.values(), **kw)


@pytest.mark.parametrize(
    "arg, value, match",
    [
        ("F01", np.full((3, 3), np.nan), "NaN"),
        ("F02", np.zeros((3, 3)), "zero"),
        ("F12", np.eye(2), "shape"),
        ("F01", [["a", "b", "c"]] * 3, "numeric"),
        ("F01", np.eye(3) * 1j, "real"),
        ("F02", np.outer([1.0, 2, 3], [1.0, 1, 1]), "rank"),
    ],
)
def test_bad_fundamental_matrices(data, arg, value, match):
    with pytest.raises(threeview.InvalidInputError, match=match) as info:
        call(data, **{arg: value})
    assert info.value.argument == arg
    assert isinstance(info.value, ValueError)


def test_bad_matches(data):
    _, _, m = data
    a, b = m[0]
    with pytest.raises(threeview.InvalidInputError, match="40 points in the first image, 39"):
        call(data, matches01=(a[:40], b[:39]))
    with pytest.raises(threeview.InvalidInputError, match=r"shape \(N, 2\)"):
        call(data, matches02=(np.ones((10, 3)), np.ones((10, 3))))
    bad = a.copy()
    bad[5, 0] = np.inf
    with pytest.raises(threeview.InvalidInputError, match="point 5 is NaN or infinite") as info:
        call(data, matches01=(bad, b))
    assert info.value.argument == "matches01"
    with pytest.raises(threeview.TooFewMatchesError) as info:
        call(data, matches12=(m[2][0][:3], m[2][1][:3]))
    assert info.value.pair == (1, 2) and info.value.got == 3 and info.value.needed == 5


def test_bad_geometry_and_options(data):
    with pytest.raises(threeview.InvalidInputError, match="image_size"):
        call(data, image_size=(0, 10))
    with pytest.raises(threeview.InvalidInputError, match="principal_points"):
        call(data, principal_points=(5000.0, 10.0))
    with pytest.raises(threeview.InvalidInputError, match="f0"):
        call(data, f0=-3)
    with pytest.raises(threeview.InvalidInputError, match="focal_mode"):
        call(data, focal_mode="same")
    with pytest.raises(threeview.InvalidInputError, match="sign_rule"):
        call(data, sign_rule="guess")
    scene, Fs, m = data
    with pytest.raises(threeview.InvalidInputError, match="image_size or principal_points"):
        threeview.decompose(*Fs, *m)


def test_inconsistent_fundamental_matrices_never_return_nan(data):
    scene, _, m = data
    rng = np.random.default_rng(22)
    kinds = set()
    for _ in range(300):
        Fs = []
        for _ in range(3):
            U, _, Vt = np.linalg.svd(rng.normal(size=(3, 3)))
            Fs.append(U @ np.diag([1.0, rng.uniform(0.2, 1), 0]) @ Vt * 1e-6)
        try:
            res = threeview.decompose(*Fs, *m, image_size=scene.image_size)
        except threeview.ImaginaryFocalLengthError as exc:
            assert exc.camera in (0, 1, 2)
            kinds.add("imaginary")
            continue
        except (threeview.DegenerateConfigurationError, threeview.ConvergenceError):
            kinds.add("other")
            continue
        assert np.all(np.isfinite(res.focal_lengths)) and np.all(res.focal_lengths > 0)
        for c in res.cameras:
            assert np.all(np.isfinite(c.R)) and np.all(np.isfinite(c.t))
    assert "imaginary" in kinds
