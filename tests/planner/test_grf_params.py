"""GRF parameters: Table I presets, validation naming the field, overrides."""

import dataclasses

import pytest

from planner.errors import InputError
from planner.params import PRESETS, GRFParams, parse_overrides, preset

TABLE_I = {  # Simulation 1, Simulation 2, Real experiment (r_f read as r_a)
    "k_a": (0.8, 0.7, 0.7),
    "k_o": (1, 1, 1),
    "k_l": (4, 4, 4),
    "k_c": (7, 7, 7),
    "k_d": (15, 15, 15),
    "k_v": (2, 2, 2),
    "k_align": (0.2, 0.2, 0.2),
    "k_acc": (10, 10, 10),
    "k_vel": (0.07, 0.07, 0.07),
    "k_ro": (5, 25, 25),
    "k_ri": (10, 10, 10),
    "h": (1 / 3, 1 / 3, 1 / 3),
    "d_beta": (0.2, 0.2, 0.2),
    "n_a": (6, 6, 6),
    "delta_u": (1 / 6, 1 / 6, 1 / 6),
    "t_p": (0.15, 0.15, 0.2),
    "alpha": (0.9, 0.9, 0.9),
    "r_a": (0.3, 0.3, 0.4),
    "r_sen": (0.5, 0.5, 0.5),
}


@pytest.mark.parametrize("column, name", enumerate(["sim1", "sim2", "real"]))
def test_presets_are_table_one(column, name):
    p = preset(name)
    for field, values in TABLE_I.items():
        assert getattr(p, field) == pytest.approx(values[column]), field
    assert (p.u_max, p.v_max, p.k_neighbours) == (0.7, 0.4, 3)
    assert p.t_eval is None and p.horizon == p.t_p and p.ro_lin == float("inf")


@pytest.mark.parametrize("column", ["sim1", "sim2", "real"])
def test_calibrated_differs_only_where_documented(column):
    base, cal = preset(column), preset(f"{column}-cal")
    changed = {f.name for f in dataclasses.fields(GRFParams) if getattr(base, f.name) != getattr(cal, f.name)}
    assert changed == {"t_eval", "k_a", "k_acc", "k_vel", "k_ro", "ro_lin", "d_beta"}
    assert cal.horizon == 0.5 > cal.t_p  # judged at a longer look-ahead; the velocity command keeps t_p
    assert (cal.t_p, cal.r_a, cal.alpha) == (base.t_p, base.r_a, base.alpha)
    assert cal.k_vel == (3.0 if column == "sim1" else 1.0)


def test_unknown_preset_names_the_known_ones():
    with pytest.raises(InputError, match="unknown GRF preset 'nope'.*sim1, sim2, real, sim1-cal, sim2-cal, real-cal"):
        preset("nope")


@pytest.mark.parametrize(
    "field, value",
    [
        ("k_a", -1.0),
        ("k_acc", 0.0),
        ("d_beta", 0.0),
        ("n_a", 0),
        ("n_a", 2.5),
        ("h", 1.0),
        ("alpha", 0.0),
        ("alpha", 1.5),
        ("t_p", float("nan")),
        ("delta_u", 1.0),
        ("max_sweeps", 0),
        ("max_sweeps", 10**9),
        ("t_eval", -0.1),
        ("k_l", True),
        ("r_sen", "0.5"),
        ("v_max", float("inf")),
    ],
)
def test_bad_values_name_the_field(field, value):
    with pytest.raises(InputError, match=f"'{field}'"):
        dataclasses.replace(preset("sim2"), **{field: value})


@pytest.mark.parametrize(("changes", "count"), [({"delta_u": 1e-9}, 4199999995), ({"n_a": 100}, 401)])
def test_too_many_candidates_are_refused_with_their_count(changes, count):
    with pytest.raises(InputError, match=f"n_a = .* give {count} candidate inputs, more than 400"):
        dataclasses.replace(preset("sim2"), **changes)
    assert dataclasses.replace(preset("sim2"), n_a=99).n_a == 99  # 1 + 99·4 = 397 candidates: within it


def test_overrides_parse_and_apply():
    got = parse_overrides(["k_a=0.9", " n_a = 8", "t_eval=0.5", "ro_lin=inf"])
    assert got == {"k_a": 0.9, "n_a": 8, "t_eval": 0.5, "ro_lin": float("inf")}
    p = preset("sim2").with_overrides(got)
    assert (p.k_a, p.n_a, p.horizon) == (0.9, 8, 0.5) and isinstance(p.n_a, int)
    assert preset("sim2").with_overrides({"t_eval": "none", "k_ro": "5"}).horizon == 0.15
    assert preset("sim2").with_overrides({"n_a": 4.0}).n_a == 4


def test_unknown_override_lists_the_known_keys():
    with pytest.raises(InputError, match=r"unknown GRF parameter 'k_x'; known: .*k_a.*t_eval"):
        parse_overrides(["k_x=1"])
    with pytest.raises(InputError, match="unknown GRF parameter 'k_x'"):
        preset("sim1").with_overrides({"k_x": 1.0})


@pytest.mark.parametrize("item, culprit", [("k_a=abc", "'k_a'"), ("n_a=2.5", "'n_a'"), ("k_a", "name=value")])
def test_bad_override_values_name_the_culprit(item, culprit):
    with pytest.raises(InputError, match=culprit):
        preset("sim2").with_overrides(parse_overrides([item]))


def test_params_are_hashable_and_frozen():
    p = preset("real")
    assert hash(p) == hash(dataclasses.replace(p))
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.k_a = 1.0  # type: ignore[misc]
    assert PRESETS["real"] is p
