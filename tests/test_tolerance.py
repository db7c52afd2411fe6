"""The comparison helper itself (tests/tolerance.py): each unit catches what it claims to."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tolerance import confirm_equal, confirm_tree_equal, rotation_angle_between


def test_sigma_units() -> None:
    # 1e-4 sigma off passes at eps 1e-3, 2e-3 sigma off fails and names the element
    assert confirm_equal([1.0, 2.0], [1.0 + 1e-5, 2.0], eps=1e-3, sigma=[0.1, 0.1]) == pytest.approx(1e-4)
    with pytest.raises(AssertionError, match=r"element 1: got 2\.0002"):
        confirm_equal([1.0, 2.0002], [1.0, 2.0], eps=1e-3, sigma=[0.1, 0.1], what="x")
    # a held parameter (sigma None) must match to eps relative
    confirm_equal([0.5, 1.0], [0.5, 1.0 + 1e-9], eps=1e-3, sigma=[0.1, None])
    with pytest.raises(AssertionError):
        confirm_equal([0.5, 1.01], [0.5, 1.0], eps=1e-3, sigma=[0.1, None])


def test_relative_and_worstcase() -> None:
    want = np.ones(100)
    got = want.copy()
    got[7] *= 1 + 1e-6
    assert confirm_equal(got, want, eps=2e-6, relative=True) == pytest.approx(1e-6)
    with pytest.raises(AssertionError):
        confirm_equal(got, want, eps=5e-7, relative=True)
    # the RMS of the errors is 1e-7: passes with worstcase=False
    confirm_equal(got, want, eps=2e-7, relative=True, worstcase=False)


def test_nan_places_and_shapes() -> None:
    confirm_equal([np.nan, 1.0], [np.nan, 1.0], eps=0.0, relative=True)
    with pytest.raises(AssertionError, match="nan in different places"):
        confirm_equal([1.0, 1.0], [np.nan, 1.0], eps=1.0)
    with pytest.raises(AssertionError, match="3 values, expected 2"):
        confirm_equal([1.0, 1.0, 1.0], [1.0, 1.0], eps=1.0)


def test_tree_exact_except_floats() -> None:
    want = {"n": 3, "name": "cam00", "flag": True, "v": [1.0, None, 2.5]}
    confirm_tree_equal({"n": 3, "name": "cam00", "flag": True, "v": [1.0 + 1e-13, None, 2.5]}, want, eps=1e-12)
    for bad in ({"n": 4, "name": "cam00", "flag": True, "v": [1.0, None, 2.5]},          # a count
                {"n": 3, "name": "cam01", "flag": True, "v": [1.0, None, 2.5]},          # a name
                {"n": 3, "name": "cam00", "flag": 1, "v": [1.0, None, 2.5]},             # a type
                {"n": 3, "name": "cam00", "flag": True, "v": [1.0, 0.0, 2.5]},           # null
                {"n": 3, "name": "cam00", "flag": True, "v": [1.0 + 1e-10, None, 2.5]},  # a float
                {"n": 3, "name": "cam00", "flag": True, "v": [1.0, None]}):              # a length
        with pytest.raises(AssertionError):
            confirm_tree_equal(bad, want, eps=1e-12)


def test_rotation_angle_between() -> None:
    from pixart_cli.geometry import rotvec_to_matrix

    R = rotvec_to_matrix(np.array([0.3, -1.0, 2.0]))
    d = np.array([1e-7, -2e-7, 3e-7])
    got = rotation_angle_between(R @ rotvec_to_matrix(d), R)
    assert np.allclose(got, d, atol=1e-12)
    assert np.allclose(rotation_angle_between(R, R), 0.0, atol=1e-15)
