"""Policy inference benchmark (a harness: it measures and prints, it asserts nothing).

SB3's ``predict`` against the Rust forward pass of the same policy (``TrainedPolicy.to_mlp()``,
``quadnmpc.MlpPolicy``), measured interleaved in one run: one observation per call from Python
(p50 of ``--calls`` calls, best of ``--repeats`` interleaved repeats) and per action in one batched
call over ``--batch`` observations, with the largest difference between the two actions.

The policy is a saved run (``--run DIR``, e.g. a ``quadnmpc imitate dagger`` folder) or, by
default, a fresh figure-8 learner of ``quadnmpc.learn.imitate`` (256-256 tanh MLP, the shape every
imitation run has) behind observation statistics of random observations: the timings do not
depend on the weights.

Run: ``.venv/bin/python benchmarks/bench_policy.py`` (writes benchmarks/results/policy.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from quadnmpc.envs import V1_KWARGS
from quadnmpc.learn.imitate import _Normalizer, new_policy
from quadnmpc.learn.train import TrainedPolicy, load


def policy_under_test(run: str | None) -> tuple[TrainedPolicy, str]:
    if run:
        return load(run), run
    settings = {"task": "figure8", **V1_KWARGS}
    model = new_policy("figure8", settings, seed=0)
    obs = np.random.default_rng(0).normal(0.0, 1.0, (1000, model.observation_space.shape[0]))
    return TrainedPolicy(model, _Normalizer(obs).rms, 10.0, 1e-8, settings, {}), "fresh learner"


def per_call(fn, obs: np.ndarray, calls: int) -> float:
    """p50 of single-observation calls [s]."""
    times = np.empty(calls)
    for k in range(calls):
        o = obs[k % len(obs)]
        start = time.perf_counter()
        fn(o)
        times[k] = time.perf_counter() - start
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", default=None, help="a saved run folder (default: a fresh learner)")
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--json", type=Path, default=Path(__file__).resolve().parent / "results" / "policy.json"
    )
    args = ap.parse_args()
    policy, source = policy_under_test(args.run)
    fast = policy.to_mlp()
    if fast is None:
        raise SystemExit(f"{source}: not an MLP ActorCriticPolicy")
    env = policy.make_env(randomize_init=True)
    obs = np.stack([env.reset(seed=k)[0] for k in range(64)])
    batch = np.repeat(obs, -(-args.batch // len(obs)), axis=0)[: args.batch]
    impls = {"sb3 predict": policy.predict, "MlpPolicy": fast}
    for fn in impls.values():  # warm-up
        fn(obs[0])
        fn(batch)
    single = {k: np.inf for k in impls}
    batched = {k: np.inf for k in impls}
    for r in range(args.repeats):
        order = list(impls) if r % 2 == 0 else list(reversed(impls))
        for name in order:
            single[name] = min(single[name], per_call(impls[name], obs, args.calls))
            start = time.perf_counter()
            impls[name](batch)
            batched[name] = min(batched[name], (time.perf_counter() - start) / len(batch))
    gap = float(np.abs(policy.predict(batch) - fast(batch)).max())
    print(f"policy: {source} (obs {fast.obs_dim}, actions {fast.action_dim})")
    print("| implementation | single call p50 [µs] | batched [µs/action] |")
    print("|---|---|---|")
    for name in impls:
        print(f"| {name} | {single[name] * 1e6:.1f} | {batched[name] * 1e6:.2f} |")
    ratio = single["sb3 predict"] / single["MlpPolicy"]
    print(f"single-call ratio sb3 / MlpPolicy: {ratio:.1f}x; largest action difference {gap:.1e}")
    out = {
        "benchmark": "policy",
        "command": "python benchmarks/bench_policy.py" + (f" --run {args.run}" if args.run else ""),
        "policy": source, "obs_dim": fast.obs_dim, "batch": args.batch, "calls": args.calls,
        "single_call_p50_s": single, "batched_s_per_action": batched,
        "single_call_ratio": ratio, "max_action_difference": gap,
        "load_average_1m_at_end": os.getloadavg()[0],
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version()},
    }  # fmt: skip
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
