import numpy as np
import pytest

from groot_common.transforms import (apply_transform, invert_transform, make_transform, matrix_to_quaternion,
                                         quaternion_to_matrix, rotation_about_axis)


@pytest.mark.parametrize("angle", [0.0, 0.3, np.pi / 2, np.pi - 1e-9, np.pi])
def test_quaternion_round_trip_including_half_turns(angle):
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, -2, 0.5]):
        r = rotation_about_axis(axis, angle)
        assert np.allclose(quaternion_to_matrix(matrix_to_quaternion(r)), r, atol=1e-9)


def test_inverse_undoes_the_transform():
    t = make_transform([0.1, 0.2, 0.3], matrix_to_quaternion(rotation_about_axis([1, 1, 0], 0.7)))
    p = np.random.default_rng(0).standard_normal((10, 3))
    assert np.allclose(apply_transform(invert_transform(t), apply_transform(t, p)), p)


def test_non_finite_input_is_refused():
    with pytest.raises(ValueError, match="translation: expected 3 finite values"):
        make_transform([0, np.nan, 0], [0, 0, 0, 1])
