"""One conversion of Python settings into the Rust structs (``rust/py/src/json.rs``): every
constructor that takes settings reads NumPy scalars, names a wrong setting by its path, and
refuses unknown keys naming the known ones."""

import numpy as np
import pytest

import quadnmpc
from quadnmpc import _core

# (constructor taking keyword overrides or a mapping, a nested/plain key, how to read it back)
BUILDERS = {
    "QuadParams": (lambda **kw: quadnmpc.QuadParams(**kw), "mass", lambda o: o.mass),
    "Nmpc": (lambda **kw: quadnmpc.Nmpc("paper", **kw), "horizon", lambda o: o.settings["horizon"]),
    "Pid": (lambda **kw: _core.Pid(**kw), "kp_z", lambda o: o.gains["kp_z"]),
    "BatchEnv": (
        lambda **kw: _core.BatchEnv(kw, 1),
        "max_episode_steps",
        lambda o: o.config()["max_episode_steps"],
    ),
}


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_numpy_scalars_are_read_as_their_values(name):
    build, key, read = BUILDERS[name]
    value = np.int64(7) if key in ("horizon", "max_episode_steps") else np.float32(2.5)
    assert read(build(**{key: value})) == value.item()


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_a_wrong_type_names_the_setting(name):
    build, key, _ = BUILDERS[name]
    with pytest.raises(quadnmpc.InvalidParameterError, match=f"`{key}`"):
        build(**{key: "many"})


@pytest.mark.parametrize(
    "build,key",
    [
        (lambda **kw: quadnmpc.QuadParams(**kw), "mas"),
        (lambda **kw: quadnmpc.Nmpc("paper", **kw), "horizn"),
        (lambda **kw: _core.Pid(**kw), "kp_zz"),
    ],
)
def test_unknown_keys_name_the_known_ones(build, key):
    with pytest.raises(quadnmpc.InvalidParameterError, match=f"unknown .*`{key}`; expected one of"):
        build(**{key: 1.0})


def test_nested_settings_merge_and_name_their_path():
    n = quadnmpc.Nmpc("paper", qp={"max_iter": np.int32(17)})
    assert n.settings["qp"]["max_iter"] == 17
    assert n.settings["qp"]["tol_gap_abs"] == quadnmpc.Nmpc("paper").settings["qp"]["tol_gap_abs"]
    with pytest.raises(quadnmpc.InvalidParameterError, match=r"`qp\.max_iterz`"):
        quadnmpc.Nmpc("paper", qp={"max_iterz": 3})
    with pytest.raises(quadnmpc.InvalidParameterError, match=r"`termination\.max_position_error`"):
        _core.BatchEnv({"termination": {"max_position_error": "far"}}, 1)


def test_infinity_is_a_value_where_it_means_no_limit_and_an_error_where_it_is_not():
    env = _core.BatchEnv({"termination": {"max_position_error": float("inf")}}, 1)
    assert env.config()["termination"]["max_position_error"] == float("inf")
    with pytest.raises(quadnmpc.NonFiniteError, match="dt"):
        quadnmpc.Nmpc("paper", dt=float("nan"))
    with pytest.raises(quadnmpc.InvalidParameterError, match="ixx"):
        quadnmpc.QuadParams(ixx=float("inf"))


def test_any_mapping_is_a_config():
    import types

    cfg = types.MappingProxyType({"task": "spiral", "termination": {"max_tilt": 1.0}})
    env = _core.BatchEnv(cfg, 1)
    assert env.config()["task"] == "spiral" and env.config()["termination"]["max_tilt"] == 1.0


def test_long_doubles_and_self_containing_mappings_are_read_or_refused_not_crashed():
    assert quadnmpc.QuadParams(mass=np.longdouble(0.5)).mass == 0.5
    assert _core.Pid(kp_z=np.longdouble(2.0)).gains["kp_z"] == 2.0
    assert _core.BatchEnv({"dt": np.array(np.longdouble(0.05))}, 1).config()["dt"] == 0.05
    loop: dict = {"task": "figure8"}
    loop["reward"] = loop
    with pytest.raises(quadnmpc.InvalidParameterError, match="nested"):
        _core.BatchEnv(loop, 1)
