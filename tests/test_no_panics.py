"""Garbage in, typed (or ordinary Python) exceptions out: nothing may panic across the FFI.

pyo3 turns a Rust panic into ``pyo3_runtime.PanicException``, a ``BaseException`` that is not an
``Exception``; every call below must raise an ``Exception`` or succeed.
"""

import itertools

import numpy as np
import pytest

import quadnmpc as q

BAD = [
    None,
    "abc",
    3,
    -1,
    2**80,
    float("nan"),
    [],
    [[1, 2], [3]],
    np.zeros(0),
    np.zeros((0, 12)),
    np.zeros((2, 0)),
    np.array(1.0),
    np.zeros((3, 3, 3)),
    np.zeros(12, dtype=np.complex128),
    np.zeros(12, dtype=object),
    np.array(["a"] * 12),
    np.zeros(12, dtype=np.float32),
    np.full(12, np.inf),
]

PLANT = q.Plant()
REF = q.Reference.figure8()
DIST = q.Disturbance.seed_step()

CALLS = {
    "dynamics.state": lambda v: q.dynamics(v, np.zeros(4)),
    "dynamics.u": lambda v: q.dynamics(np.zeros(12), v),
    "dynamics.force": lambda v: q.dynamics(np.zeros(12), np.zeros(4), force=v),
    "jacobians": lambda v: q.dynamics_jacobians(v, v),
    "step_jacobians": lambda v: q.step_jacobians(np.zeros(12), np.zeros(4), v),
    "plant.step.state": lambda v: PLANT.step(v, np.zeros(4), 0.1),
    "plant.step.u": lambda v: PLANT.step(np.zeros((2, 12)), v, 0.1),
    "plant.step.force": lambda v: PLANT.step(np.zeros((2, 12)), np.zeros((2, 4)), 0.1, v),
    "plant.step_inplace": lambda v: PLANT.step_inplace(v, np.zeros(4), 0.1),
    "plant.step_inplace.u": lambda v: PLANT.step_inplace(np.zeros((2, 12)), v, 0.1),
    "plant.new": lambda v: q.Plant(substeps=v),
    "params": lambda v: q.QuadParams(mass=v),
    "ref.position": lambda v: REF.position(v),
    "ref.state": lambda v: REF.state(v),
    "ref.hover": lambda v: q.Reference.hover(position=v),
    "ref.samples": lambda v: q.Reference.from_samples(v, v),
    "ref.by_name": lambda v: q.Reference.by_name(v),
    "dist.wrench_at": lambda v: DIST.wrench_at(v),
    "dist.constant": lambda v: q.Disturbance.constant(v),
    "dist.piecewise": lambda v: q.Disturbance.piecewise([(1.0, v)]),
    "dist.seed_step": lambda v: q.Disturbance.seed_step(axis=v),
    "pid.gain": lambda v: q.Pid(kp_xy=v),
    "pid.control": lambda v: q.Pid().control(0.0, v, REF),
    "simulate.task": lambda v: q.simulate(q.Pid(), v, duration=0.2),
    "simulate.x0": lambda v: q.simulate(q.Pid(), "hover", duration=0.2, initial_state=v),
    "simulate.duration": lambda v: q.simulate(q.Pid(), "hover", duration=v),
    "simulate.policy_output": lambda v: q.simulate(lambda t, x, r: v, "hover", duration=0.2),
    "bench": lambda v: q._core._bench_step_batch(v, 1),
}


@pytest.mark.filterwarnings("ignore::numpy.exceptions.ComplexWarning")
@pytest.mark.parametrize("name,value", list(itertools.product(CALLS, range(len(BAD)))))
def test_no_panic(name, value):
    try:
        CALLS[name](BAD[value])
    except Exception:
        pass
