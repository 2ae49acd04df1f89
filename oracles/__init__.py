"""Independent oracles the tests and benchmarks check quadnmpc against; not part of the shipped
package (``pip install quadnmpc`` does not install them).

- :mod:`oracles.numpy_model` — a NumPy transcription of the seed's equations (dynamics,
  references, RK4/Euler), written from the paper, not from the Rust code.
- :mod:`oracles.numpy_env` — the environment in pure NumPy on that model (a Gymnasium env).
- :mod:`oracles.casadi_ocp` — the seed's OCP in CasADi, solved by IPOPT (the ``test`` extra).

The tests import them with the repository root on ``sys.path`` (pytest's ``pythonpath`` in
``pyproject.toml``); a benchmark puts it there itself.
"""
