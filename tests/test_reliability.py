"""Degenerate configurations are reported unreliable (or rejected with a typed error), generic
scenes reliable; option and argument gaps are typed errors."""

import importlib.util
import pathlib
import re

import numpy as np
import pytest

import threeview
from helpers import observe, scenes

_spec = importlib.util.spec_from_file_location("reliability_table", pathlib.Path(__file__).parents[1] / "bench" / "reliability_table.py")
table = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(table)


def run(build, rng):
    Fs, m = build(rng)
    return threeview.decompose(*Fs, *m, image_size=table.SIZE)


@pytest.mark.parametrize(
    "build, reason",
    [
        (table.pure_rotation, "no parallax"),
        (table.pure_translation, "poorly determined|pure translation"),
        (table.simultaneous_fixation_exact, "poorly determined"),
        (table.collinear, "collinear"),
    ],
)
def test_degenerate_configurations_are_unreliable(build, reason):
    rng = np.random.default_rng(80)
    flagged = 0
    for _ in range(40):
        try:
            res = run(build, rng)
        except (threeview.ImaginaryFocalLengthError, threeview.DegenerateConfigurationError, threeview.ConvergenceError):
            continue
        assert not res.reliable and res.warnings, res
        assert any(re.search(reason, w) for w in res.warnings), res.warnings
        flagged += 1
    assert flagged >= 4


def test_generic_scenes_are_reliable():
    rng = np.random.default_rng(81)
    results = []
    for _ in range(60):
        try:
            results.append(run(table.generic, rng))
        except threeview.ImaginaryFocalLengthError:
            pass  # noisy 8-point F of a generic scene can admit no real focal length
    assert len(results) >= 55
    assert sum(r.reliable for r in results) >= 0.95 * len(results)
    for r in results:
        assert r.reliable == (not r.warnings) and len(r.pairs) == 3 and r.focal.converged


def test_isosceles_fixating_pair_is_flagged_but_three_views_determine_it():
    rng = np.random.default_rng(82)
    for _ in range(10):
        s = table.isosceles_scene(rng)
        res = threeview.decompose(*[s.fundamental(i, j) for i, j in table.PAIRS], *[s.matches(i, j) for i, j in table.PAIRS], image_size=table.SIZE)
        p = res.pairs[0]
        assert p.fixating and p.isosceles_asymmetry < 1e-6
        assert res.reliable
        _, _, focals = s.relative_truth()
        assert np.allclose(res.focal_lengths, focals, rtol=1e-6)
        with pytest.raises(threeview.DegenerateConfigurationError):
            threeview.two_view(s.fundamental(0, 1), *s.matches(0, 1), image_size=table.SIZE)


def test_option_gaps_are_typed_errors():
    (scene, rng), = list(scenes(83, 1))
    Fs, m = observe(scene, rng)
    for kw, arg in [({"max_iterations": -1}, "max_iterations"), ({"max_iterations": 2.5}, "max_iterations"),
                    ({"focal_mode": 3}, "focal_mode"), ({"sign_rule": None}, "sign_rule")]:
        with pytest.raises(threeview.InvalidInputError) as info:
            threeview.decompose(*Fs, *m, image_size=scene.image_size, **kw)
        assert info.value.argument == arg
    with pytest.raises(threeview.InvalidInputError) as info:
        threeview.two_view(Fs[0], *m[0], image_size=scene.image_size, cameras=(-1, 2))
    assert info.value.argument == "cameras"
    with pytest.raises(threeview.InvalidInputError) as info:
        threeview.two_view(Fs[0], m[0][0], m[0][1][:-1], image_size=scene.image_size)
    assert info.value.argument == "points_j"
    with pytest.raises(threeview.InvalidInputError) as info:
        threeview.find_fundamental(m[0][0], m[0][1], max_iterations=-5)
    assert info.value.argument == "max_iterations"


def test_the_table_script_finds_no_crash():
    with pytest.raises(SystemExit) as info:
        table.main(3)
    assert info.value.code == 0
