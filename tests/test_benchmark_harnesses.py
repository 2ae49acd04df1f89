"""Every benchmark harness in ``benchmarks/`` runs, in a quick mode with tiny budgets, and
writes its JSON: so none of them rots unseen. (What they measure is not checked here: speed is
measured by the benchmarks themselves, never by tests.)"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"

#: harness -> (arguments before --json, the JSON's top-level keys that must be there).
QUICK = {
    "bench_plant.py": (["--sizes", "1", "64", "--min-time", "0.01", "--rounds", "1"], None),
    "bench_env.py": (["--quick", "--no-sb3"], None),
    "bench_nmpc.py": (["--duration", "1", "--ipopt-steps", "3", "--batch", "16", "--repeats",
                       "1"], None),  # fmt: skip
    "bench_shm.py": (["--quick"], None),
    "bench_peers.py": (
        ["--no-peers", "--sizes", "16", "--min-time", "0.2", "--min-chunks", "1"],
        {"rows"},
    ),
    "bench_multi.py": (["--vehicles", "64", "--world", "8", "--min-time", "0.05",
                        "--chunk-time", "0.01"], {"rows"}),  # fmt: skip
    "multi_central.py": (["--vehicles", "2", "--starts", "1", "--seconds", "1"], {"rows"}),
    "multi_expert.py": (["--starts", "1", "--scenarios", "formation4"], {"rows"}),
    "bench_horizon.py": (["--horizons", "18", "--duration", "1", "--repeats", "1"], {"rows"}),
    "bench_ocp_peers.py": (["--horizons", "18", "--states", "2", "--repeats", "1"], {"rows"}),
    "bench_obstacles.py": (["--quick", "--forests", "1", "--pillar-seeds", "1", "--presets",
                            "tuned", "--no-timing"], {"scenarios"}),  # fmt: skip
    "bench_scene_scale.py": (["--sizes", "20", "40", "--repeats", "1", "--duration", "1"],
                             {"rows", "same_inputs"}),  # fmt: skip
    "pillar_starts.py": (["--scenes", "2", "--also", "1", "--guesses", "0", "--window", "3"],
                         {"rows", "unavoidable"}),  # fmt: skip
    "bench_policy.py": (["--calls", "20", "--batch", "64", "--repeats", "1"], None),
    "bench_ray.py": (["--smoke"], None),
    "disturbance_bound.py": (["--quick", "--only", "A0.1free"], {"benchmark"}),
    "learning_ablation.py": (["--smoke", "--timesteps", "64", "--eval-every", "64", "--only",
                              "without VecNormalize"], {"rows"}),  # fmt: skip
    "dagger_success.py": (["RUN", "--starts", "2"], {"runs"}),
    "robust_policy.py": (["RUN", "nmpc-tuned-steady@1", "--quick"], {"policies", "step_times_s"}),
    "dagger_swarm.py": (["SWARMRUN", "--worlds", "1", "--blind"],
                        {"policy", "expert", "policy_neighbours_hidden"}),  # fmt: skip
    "ppo_seeds.py": (["RUN"], {"runs"}),
    "bc_obstacles.py": (["--episodes", "2", "--scenes", "1", "--epochs", "1", "--margins", "0.2",
                         "--noise", "0.1", "--env", '{"obstacles": {"observe": 5}}'],
                        {"rows"}),  # fmt: skip
    "ppo_defaults.py": (["--timesteps", "64", "--starts", "1", "--jobs", "1", "--only", "Hover-v1"],
                        {"rows"}),  # fmt: skip
}


def test_every_harness_has_a_quick_run_here():
    harnesses = {p.name for p in BENCH.glob("*.py") if not p.name.startswith("_")}
    assert harnesses == set(QUICK), harnesses ^ set(QUICK)


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """A tiny saved run (the format of `quadnmpc train`), for the harnesses that read runs."""
    pytest.importorskip("stable_baselines3")
    from quadnmpc.learn.train import train

    out = tmp_path_factory.mktemp("run") / "ppo-figure8-0"
    train("ppo", "figure8", timesteps=64, n_envs=2, out=out, progress=False,
          hyperparameters={"n_steps": 32, "batch_size": 32, "n_epochs": 1})  # fmt: skip
    return out


@pytest.fixture(scope="module")
def swarm_run_folder(tmp_path_factory):
    """A tiny saved parameter-shared DAgger run on the 4-vehicle formation."""
    pytest.importorskip("stable_baselines3")
    from quadnmpc.learn import swarm

    out = tmp_path_factory.mktemp("run") / "dagger-swarm"
    swarm.dagger(iterations=1, worlds=1, epochs=1, validation=0, max_steps=5, out=out,
                 progress=False)  # fmt: skip
    return out


@pytest.mark.parametrize("harness", sorted(QUICK))
def test_the_harness_runs_quickly_and_writes_its_json(harness, tmp_path, request):
    args, keys = QUICK[harness]
    if "bench_ray" in harness or "RUN" in args or harness in ("bench_policy.py",
                                                                "bc_obstacles.py",
                                                                "learning_ablation.py",
                                                                "ppo_defaults.py"):
        pytest.importorskip("stable_baselines3" if "ray" not in harness else "ray")
    if "RUN" in args:
        run = request.getfixturevalue("run_folder")
        args = [str(run) if a == "RUN" else a for a in args]
    if "SWARMRUN" in args:
        pytest.importorskip("stable_baselines3")
        run = request.getfixturevalue("swarm_run_folder")
        args = [str(run) if a == "SWARMRUN" else a for a in args]
    out = tmp_path / "out.json"
    cmd = [sys.executable, str(BENCH / harness), *args, "--json", str(out)]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"{harness}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    data = json.loads(out.read_text())
    assert data, harness
    if keys:
        assert keys <= set(data), (harness, sorted(data))


def test_robust_policy_bounds_the_nmpc_to_a_policys_action_range():
    """``nmpc-tuned[-steady]@S`` in ``robust_policy.py``: the tuned NMPC with its inputs held to
    what the relative action map of scale ``S`` reaches, and without transient weights for
    ``-steady`` (the bar it reports for a policy acting through that map)."""
    import importlib.util

    from quadnmpc.envs._common import make_core

    spec = importlib.util.spec_from_file_location("robust_policy", BENCH / "robust_policy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    lo, hi = make_core(1, action_mode="relative", action_scale=3.0).input_bounds
    bounded = module._nmpc("nmpc-tuned-steady@3").settings
    assert list(bounded["u_min"]) == [lo] * 4 and list(bounded["u_max"]) == [hi] * 4
    assert bounded["transient"] is None
    full = module._nmpc("nmpc-tuned").settings
    assert full["transient"] is not None and list(full["u_max"]) == [100.0] * 4
    assert hi == pytest.approx(2.0 * make_core(1, action_mode="relative",
                                                action_scale=1.0).input_bounds[1])
    with pytest.raises(SystemExit):
        module._nmpc("nmpc-paper@1")


def test_dagger_swarm_flies_a_single_vehicle_run_in_the_formation(run_folder, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "out.json"
    cmd = [sys.executable, str(BENCH / "dagger_swarm.py"), str(run_folder), "--worlds", "2",
           "--vehicles", "3", "--blind", "--json", str(out)]  # fmt: skip
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads(out.read_text())
    # every vehicle runs the single-vehicle policy on its own observation: no neighbour block
    assert data["settings"]["swarm"] == {"vehicles": 3, "layout": "formation", "neighbours": 0}
    assert data["settings"]["init_noise"] == data["settings"]["init_noise"] | {"position": 0.2}
    assert data["policy"]["worlds"] == 2 and "policy_neighbours_hidden" not in data
