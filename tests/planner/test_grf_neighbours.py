"""k-nearest neighbours and the batched Observation."""

import numpy as np
import pytest

from planner.errors import InputError
from planner.neighbours import knn, observe
from planner.types import Observation


def test_knn_on_a_line():
    # x = 0, 1, 2, 3, 10: 0 -> [1, 2]; 2 -> [1, 3] (tie at distance 1, both kept); 10 -> [3, 2].
    pts = np.array([[0.0, 0], [1, 0], [2, 0], [3, 0], [10, 0]])
    idx, valid = knn(pts, 2)
    assert valid.all() and idx.dtype == np.int64
    assert idx[0].tolist() == [1, 2] and sorted(idx[2].tolist()) == [1, 3] and idx[4].tolist() == [3, 2]
    assert not np.any(idx == np.arange(5)[:, None])


def test_knn_pads_when_fewer_than_k_others():
    idx, valid = knn(np.array([[0.0, 0.0], [0.5, 0.0]]), 3)
    assert valid.tolist() == [[True, False, False], [True, False, False]]
    assert idx[:, 0].tolist() == [1, 0] and np.all(idx[:, 1:] == 0)
    idx, valid = knn(np.array([[1.0, 2.0]]), 3)
    assert not valid.any()


def test_knn_with_coincident_points_never_returns_self():
    pts = np.zeros((4, 2))
    idx, valid = knn(pts, 2)
    assert valid.all() and not np.any(idx == np.arange(4)[:, None])
    assert all(len(set(row)) == 2 for row in idx.tolist())


def test_knn_including_self():
    idx, valid = knn(np.array([[0.0, 0], [1, 0], [5, 0]]), 2, exclude_self=False)
    assert idx.tolist() == [[0, 1], [1, 0], [2, 1]] and valid.all()


def test_knn_rejects_bad_points():
    with pytest.raises(InputError, match=r"\(N, 2\)"):
        knn(np.zeros((3, 3)), 2)


def test_observe_rows_and_broadcast():
    p = np.array([[0.0, 0], [1, 0], [0, 2], [5, 5]])
    v = np.arange(8.0).reshape(4, 2)
    u = -np.arange(8.0).reshape(4, 2)
    obs = observe(p, v, u, np.array([0.3, 0.0]), np.array([9.0, 9.0]), 2, rows=[3, 0])
    assert obs.m == 2 and obs.k == 2
    np.testing.assert_array_equal(obs.p, p[[3, 0]])
    np.testing.assert_array_equal(obs.v_d, [[0.3, 0.0]] * 2)
    # Robot 3 at (5, 5): nearest are (0, 2) at √34 and (1, 0) at √41; robot 0: (1, 0) then (0, 2).
    np.testing.assert_array_equal(obs.nbr_p[0], p[[2, 1]])
    np.testing.assert_array_equal(obs.nbr_v[1], v[[1, 2]])
    np.testing.assert_array_equal(obs.nbr_u[1], u[[1, 2]])
    assert obs.nbr_valid.all()


def test_observe_zeroes_padded_neighbours():
    obs = observe(np.array([[0.0, 0.0], [1.0, 1.0]]), np.ones((2, 2)), np.ones((2, 2)), np.zeros(2), np.zeros(2), 3)
    assert obs.nbr_valid.tolist() == [[True, False, False]] * 2
    assert np.all(obs.nbr_p[:, 1:] == 0) and np.all(obs.nbr_v[:, 1:] == 0) and np.all(obs.nbr_u[:, 1:] == 0)


@pytest.mark.parametrize(
    "kwargs, culprit",
    [
        ({"v": np.zeros((3, 2))}, "v must have shape"),
        ({"rows": [7]}, "rows"),
        ({"v_d": np.zeros(3)}, "v_d"),
    ],
)
def test_observe_names_the_culprit(kwargs, culprit):
    args = {
        "p": np.zeros((4, 2)),
        "v": np.zeros((4, 2)),
        "u_last": np.zeros((4, 2)),
        "v_d": np.zeros(2),
        "goal": np.zeros(2),
        "k": 2,
    }
    args.update(kwargs)
    with pytest.raises(InputError, match=culprit):
        observe(**args)


@pytest.mark.parametrize(
    "field, bad, message",
    [
        ("v", np.zeros((2, 2)), r"Observation.v must have shape \(3, 2\), got \(2, 2\)"),
        ("goal", np.zeros((3, 1)), r"Observation.goal must have shape \(3, 2\), got \(3, 1\)"),
        ("nbr_valid", np.ones((3, 2, 1), bool), r"Observation.nbr_valid must have shape \(3, k\)"),
        ("nbr_u", np.zeros((3, 2, 3)), r"Observation.nbr_u must have shape \(3, 2, 2\), got \(3, 2, 3\)"),
        ("nbr_row", np.zeros((3, 1), np.int64), r"Observation.nbr_row must have shape \(3, 2\), got \(3, 1\)"),
    ],
)
def test_observation_names_the_field_of_the_wrong_shape(field, bad, message):
    obs = observe(np.arange(6.0).reshape(3, 2), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(2), np.zeros(2), 2)
    fields = {name: getattr(obs, name) for name in Observation.__dataclass_fields__}
    assert Observation(**fields).m == 3 and obs.nbr_row is not None  # the fields as observe() built them pass
    with pytest.raises(ValueError, match=message):
        Observation(**{**fields, field: bad})
