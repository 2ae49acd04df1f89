"""Could any controller miss the pillar from the figure-8-pillars starts where the NMPC hits it?

Run: ``python benchmarks/pillar_starts.py`` (50 episodes, about a few minutes; ``--scenes`` and
``--window``). Prints a table and writes ``benchmarks/results/pillar_starts.json``.

The tuned NMPC flies the safety leaderboard's ``figure8-pillars`` episodes
(``quadnmpc.learn.obstacles.evaluate``'s settings and seeds: random starts at phase 0, redrawn
until 0.3 m clear of every pillar, the env's expert with each episode's scene). For every
episode where it collides (a step whose clearance is below 0, the env's rule), an oracle
solves, from the same start state, the epigraph problem::

    max_{U, t}  t
    s.t.  X(0) = x0,  the env's plant (the seed's model, RK4, 4 substeps per 0.1 s, ZOH on U),
          clearance(p_k) >= t at the env's steps k = 1..K  (each pillar and the ground),
          the env's input box (``BatchEnv.input_bounds``)

over a window of ``K`` steps (default 10: 1 s; every collision of the NMPC is earlier).
Dropping every later step and every point between steps only relaxes the problem, so a
negative optimum means that **no** input sequence keeps the vehicle clear over that window:
the collision cannot be avoided. It is multiple shooting built on
:func:`oracles.casadi_ocp.seed_dynamics`, solved by IPOPT from several initial guesses (the
NMPC's own inputs of that flight — so the optimum is never below what the NMPC achieved —,
hover, and random input sequences); the best inputs are re-flown on ``quadnmpc.Plant`` and
their clearance re-measured by ``Scene.clearance`` (the table's "re-flown" column: the figure
does not rest on the transcription). IPOPT returns a local optimum, below or equal to the
exact one; the several guesses are what stand between the two.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import _repo_path  # noqa: F401  (the repository root, for oracles/)
import casadi as ca
import numpy as np

import quadnmpc as q
from oracles.casadi_ocp import NU, NX, seed_dynamics
from quadnmpc.envs import task_settings
from quadnmpc.learn.data import seeded_core

RESULTS = Path(__file__).resolve().parent / "results"
#: The safety leaderboard's first seed (``quadnmpc.learn.obstacles.evaluate``).
SEED = 30_000_000


def fly_expert(scenes: int, expert: str) -> tuple[list[dict], dict]:
    """The expert's flights: per episode the states, inputs, step clearances and scene."""
    settings = {**task_settings("figure8-pillars"), "randomize_init": True,
                "random_phase": False, "seed_start_probability": 0.0}  # fmt: skip
    core = seeded_core(settings, [SEED + i for i in range(scenes)])
    core.reset()
    cfg = core.config()
    flights = [{"episode": i, "scene": core.scene(i), "states": [], "inputs": [],
                "clearance": []} for i in range(scenes)]  # fmt: skip
    x = np.asarray(core.states())
    for f, xi in zip(flights, x, strict=True):
        f["states"].append(xi.copy())
        f["start_clearance"] = float(f["scene"].clearance(xi[:3]))
    alive = np.ones(scenes, dtype=bool)
    while alive.any():
        a = np.clip(np.array(core.expert_actions(expert)), -1.0, 1.0).astype(np.float32)
        _, _, te, tr = core.step(a)
        u, x = np.asarray(core.inputs()), np.asarray(core.states())
        for i in np.flatnonzero(alive):
            flights[i]["inputs"].append(u[i].copy())
            flights[i]["states"].append(x[i].copy())
            flights[i]["clearance"].append(float(flights[i]["scene"].clearance(x[i, :3])))
        alive &= ~(np.asarray(te) | np.asarray(tr))
    lo, hi = core.input_bounds
    model = {"params": dict(cfg["params"]), "dt": float(cfg["dt"]),
             "substeps": int(cfg["substeps"]), "u_min": float(lo), "u_max": float(hi)}  # fmt: skip
    return flights, model


def oracle(flight: dict, model: dict, window: int, guesses: int, seed: int) -> dict:
    """The largest smallest clearance over ``window`` steps from the flight's start."""
    pars, n, sub = model["params"], window, model["substeps"]
    h = model["dt"] / sub
    xs, us = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    f = ca.Function("f", [xs, us], [seed_dynamics(xs, us, pars)])
    x = xs
    for _ in range(sub):
        k1 = f(x, us)
        k2 = f(x + h / 2 * k1, us)
        k3 = f(x + h / 2 * k2, us)
        k4 = f(x + h * k3, us)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("F", [xs, us], [x])
    scene = flight["scene"].to_dict()
    vr = scene["vehicle_radius"]
    xv, uv, t = ca.SX.sym("X", NX, n + 1), ca.SX.sym("U", NU, n), ca.SX.sym("t")
    x0 = np.asarray(flight["states"][0])
    g, lbg, ubg = [xv[:, 0] - x0], [0.0] * NX, [0.0] * NX
    for k in range(n):
        g.append(xv[:, k + 1] - step(xv[:, k], uv[:, k]))
        lbg += [0.0] * NX
        ubg += [0.0] * NX
        p = xv[0:3, k + 1]
        for o in scene["obstacles"]:
            if o["kind"] != "cylinder" or o.get("height") is not None:
                raise ValueError(f"the oracle has no {o['kind']} clearance")
            d = p[0:2] - ca.DM(list(o["center"]))
            g.append(ca.sqrt(ca.dot(d, d) + 1e-12) - (o["radius"] + vr) - t)
            lbg.append(0.0)
            ubg.append(np.inf)
        if scene["ground"] is not None:
            g.append(p[2] - scene["ground"] - vr - t)
            lbg.append(0.0)
            ubg.append(np.inf)
    w = ca.vertcat(ca.vec(xv), ca.vec(uv), t)
    solver = ca.nlpsol("clear", "ipopt", {"x": w, "f": -t, "g": ca.vertcat(*g)},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes",
                                                       "max_iter": 500, "tol": 1e-8}})  # fmt: skip
    nx_all = NX * (n + 1)
    lbw = np.r_[np.full(nx_all, -np.inf), np.full(NU * n, model["u_min"]), -np.inf]
    ubw = np.r_[np.full(nx_all, np.inf), np.full(NU * n, model["u_max"]), np.inf]
    plant = q.Plant(substeps=sub)

    def rollout(u_seq: np.ndarray) -> tuple[np.ndarray, float]:
        states = [x0]
        for u in u_seq:
            states.append(np.asarray(plant.step(states[-1], u, model["dt"])))
        s = np.asarray(states)
        return s, float(flight["scene"].clearance(s[1:, :3]).min())

    rng = np.random.default_rng(seed)
    hover = pars["mass"] * pars["gravity"] / (4 * pars["thrust_coeff"])
    own = np.asarray(flight["inputs"][:n])
    if len(own) < n:  # the flight ended early: hold its last input
        own = np.r_[own, np.repeat(own[-1:], n - len(own), axis=0)]
    starts = [("nmpc", own), ("hover", np.full((n, NU), hover))]
    for j in range(guesses):
        smooth = np.cumsum(rng.normal(0, 1.5, (n, NU)), axis=0) + hover
        starts.append((f"random{j}", np.clip(smooth, model["u_min"], model["u_max"])))
    best = None
    for name, u_seq in starts:
        s, c = rollout(u_seq)
        w0 = np.r_[s.T.reshape(-1, order="F"), u_seq.T.reshape(-1, order="F"), c]
        sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=np.asarray(lbg), ubg=np.asarray(ubg))
        wopt = np.asarray(sol["x"]).ravel()
        u_opt = np.clip(wopt[nx_all:-1].reshape(n, NU), model["u_min"], model["u_max"])
        _, flown = rollout(u_opt)
        row = {"guess": name, "guess_clearance_m": c, "ipopt_m": float(wopt[-1]),
               "reflown_m": flown, "status": solver.stats()["return_status"]}  # fmt: skip
        if best is None or row["reflown_m"] > best["reflown_m"]:
            best = row
    # over the steps flown: a collision ends the env's episode
    nmpc_window = float(np.min(flight["clearance"][:n]))
    return {"nmpc_window_min_m": nmpc_window, "best": best}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=50)
    ap.add_argument("--expert", default="tuned", choices=["tuned", "paper"])
    ap.add_argument("--window", type=int, default=10, help="steps of 0.1 s the oracle keeps clear")
    ap.add_argument("--guesses", type=int, default=6, help="random initial guesses per start")
    ap.add_argument("--also", type=int, default=3,
                    help="clean flights with the closest starts also solved (a check: the "
                    "oracle must find them avoidable)")  # fmt: skip
    ap.add_argument("--json", type=Path, default=RESULTS / "pillar_starts.json")
    args = ap.parse_args()

    started = time.perf_counter()
    flights, model = fly_expert(args.scenes, args.expert)
    hit = [f for f in flights if min(f["clearance"]) < 0.0]
    clean = sorted((f for f in flights if min(f["clearance"]) >= 0.0),
                   key=lambda f: f["start_clearance"])[: args.also]  # fmt: skip
    rows = []
    for f in hit + clean:
        t0 = time.perf_counter()
        res = oracle(f, model, args.window, args.guesses, seed=f["episode"])
        first = next((k for k, c in enumerate(f["clearance"]) if c < 0.0), None)
        rows.append({
            "episode": f["episode"],
            "collided": first is not None,
            "collision_at_s": None if first is None else (first + 1) * model["dt"],
            "start_clearance_m": f["start_clearance"],
            "start_speed_m_s": float(np.linalg.norm(f["states"][0][6:9])),
            **res,
            "unavoidable": res["best"]["reflown_m"] < 0.0,
            "oracle_s": time.perf_counter() - t0,
        })  # fmt: skip
    print(f"{args.expert} NMPC on {args.scenes} figure8-pillars episodes: {len(hit)} collide; "
          f"oracle window {args.window} steps ({args.window * model['dt']:.1f} s)")  # fmt: skip
    print("| episode | collided (at) | start clearance [m] | start speed [m/s] | NMPC min over "
          "the window, as flown [m] | oracle best [m] (re-flown) | from guess | unavoidable |")
    print("|---:|---|---:|---:|---:|---:|---|---|")
    for r in rows:
        b = r["best"]
        at = f"yes ({r['collision_at_s']:.1f} s)" if r["collided"] else "no"
        print(f"| {r['episode']} | {at} | {r['start_clearance_m']:.3f} | "
              f"{r['start_speed_m_s']:.2f} | {r['nmpc_window_min_m']:.3f} | "
              f"{b['ipopt_m']:.3f} ({b['reflown_m']:.3f}) | {b['guess']} | "
              f"{'yes' if r['unavoidable'] else 'no'} |")  # fmt: skip
    out = {
        "benchmark": "pillar_starts",
        "quadnmpc": q.__version__,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "expert": args.expert,
        "scenes": args.scenes,
        "seed": SEED,
        "window_steps": args.window,
        "model": model,
        "collided": len(hit),
        "unavoidable": sum(r["unavoidable"] for r in rows if r["collided"]),
        "rows": rows,
        "wall_s": time.perf_counter() - started,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
