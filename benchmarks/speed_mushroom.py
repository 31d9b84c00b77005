"""Part 2 of the speed benchmark: our LSPI against mushroom-rl's on the same samples and features.

mushroom-rl runs in its own virtual environment (``benchmarks/.venv-mushroom``, created on first use: it pins numpy
1.24.4 and torch 2.5.1, which never enter the project's environment), in a subprocess; ``benchmarks.speed`` calls
:func:`part_mushroom`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.speed_common import GAMMA, ONE_THREAD, ROOT, median, mountain_car_transitions, timed

MUSHROOM_VENV = ROOT / "benchmarks" / ".venv-mushroom"
MUSHROOM_VERSION = "1.10.2"
MUSHROOM_RUNNER = textwrap.dedent('''
    """Run mushroom-rl's LSPI on samples and features from an .npz; write its weights and fit times."""
    import json, sys, time
    import numpy as np
    import mushroom_rl
    from mushroom_rl.algorithms.value import LSPI
    from mushroom_rl.core import MDPInfo
    from mushroom_rl.policy import EpsGreedy
    from mushroom_rl.utils.parameters import Parameter
    from mushroom_rl.utils.spaces import Box, Discrete

    data = np.load(sys.argv[1])
    features, next_features = data["features"], data["next_features"]
    actions, rewards, absorbing = data["actions"], data["rewards"], data["absorbing"]
    m, k = features.shape
    n_actions, repeats = int(data["n_actions"]), int(data["repeats"])
    # mushroom's dataset format: (state, action, reward, next_state, absorbing, last); the "states" are the features.
    dataset = [(features[i], np.array([actions[i]]), float(rewards[i]), next_features[i], bool(absorbing[i]), False)
               for i in range(m)]
    mdp_info = MDPInfo(Box(-np.inf * np.ones(k), np.inf * np.ones(k)), Discrete(n_actions), float(data["gamma"]), 1000)
    times, iterations = [], []
    for _ in range(repeats):
        agent = LSPI(mdp_info, EpsGreedy(Parameter(0.0)),
                     approximator_params=dict(input_shape=(k,), output_shape=(n_actions,), n_actions=n_actions),
                     epsilon=float(data["epsilon"]))
        calls = [0]
        set_weights = agent.approximator.set_weights
        def counting(w, calls=calls, set_weights=set_weights):
            calls[0] += 1
            set_weights(w)
        agent.approximator.set_weights = counting
        start = time.perf_counter()
        agent.fit(dataset)
        times.append(time.perf_counter() - start)
        iterations.append(calls[0])
    np.save(sys.argv[2], agent.approximator.get_weights().reshape(n_actions, k))
    print(json.dumps({"times": times, "iterations": iterations, "version": mushroom_rl.__version__,
                      "numpy": np.__version__}))
''')


def ensure_mushroom(install: bool) -> tuple[Path | None, str]:
    """The mushroom venv's python, creating the venv (``python3 -m venv``) and installing mushroom-rl on first use."""
    python = MUSHROOM_VENV / "bin" / "python"
    probe = [str(python), "-c", "import mushroom_rl, numpy; print(mushroom_rl.__version__, numpy.__version__)"]
    if python.exists():
        result = subprocess.run(probe, capture_output=True, text=True)
        if result.returncode == 0 and result.stdout.split()[0] == MUSHROOM_VERSION:
            return python, result.stdout.strip()
    if not install:
        return None, f"{MUSHROOM_VENV} has no mushroom-rl {MUSHROOM_VERSION} (run without --quick, or pass --install-mushroom)"
    print(f"  [2] creating {MUSHROOM_VENV.relative_to(ROOT)} and installing mushroom-rl=={MUSHROOM_VERSION} "
          "(its pinned numpy 1.24.4, torch 2.5.1, ...; minutes)", flush=True)
    base = getattr(sys, "_base_executable", None) or "python3"
    subprocess.run([base, "-m", "venv", str(MUSHROOM_VENV)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", f"mushroom-rl=={MUSHROOM_VERSION}"], check=True)
    result = subprocess.run(probe, capture_output=True, text=True, check=True)
    return python, result.stdout.strip()


def dense_lspi(features: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_features: np.ndarray,
               n_actions: int, gamma: float, max_iterations: int = 100) -> tuple[np.ndarray, int]:
    """Textbook LSPI (Lagoudakis and Parr), dense state-action features, from zero weights, no ridge.

    The correct reference: next-state features must already be zero on terminal samples.
    """
    m, k = features.shape
    phi = np.zeros((m, n_actions * k))
    for a in range(n_actions):
        phi[actions == a, a * k : (a + 1) * k] = features[actions == a]
    weights = np.zeros(n_actions * k)
    policy = None
    for iteration in range(1, max_iterations + 1):
        next_actions = np.argmax(next_features @ weights.reshape(n_actions, k).T, axis=1)
        if policy is not None and np.array_equal(next_actions, policy):
            return weights.reshape(n_actions, k), iteration - 1
        policy = next_actions
        phi_next = np.zeros((m, n_actions * k))
        for a in range(n_actions):
            phi_next[next_actions == a, a * k : (a + 1) * k] = next_features[next_actions == a]
        weights = np.linalg.solve(phi.T @ (phi - gamma * phi_next), phi.T @ rewards)
    return weights.reshape(n_actions, k), max_iterations


def part_mushroom(quick: bool, install: bool) -> dict[str, Any]:
    """Our LSPI against mushroom-rl 1.10.2's on identical samples and features."""
    from sb3_hapi.core.features import KernelFeatures

    python, versions = ensure_mushroom(install)
    if python is None:
        return {"skipped": versions}
    m = 5_000 if quick else 30_000
    data = mountain_car_transitions(m, seed=11)
    # 100 Gaussian features: a 10 x 10 grid over the state box, widths = the grid spacing.
    grid_p, grid_v = np.meshgrid(np.linspace(-1.5, 0.5, 10), np.linspace(-0.07, 0.07, 10), indexing="ij")
    fmap = KernelFeatures(np.stack([grid_p.ravel(), grid_v.ravel()], axis=1), np.array([2.0 / 9.0, 0.14 / 9.0]))
    data["features"], data["next_features"] = fmap(data["obs"]), fmap(data["next_obs"])
    result: dict[str, Any] = {"m": m, "k": fmap.n_features, "mushroom_versions": versions.split()[0],
                              "mushroom_numpy": versions.split()[-1], "variants": {}}
    for variant in ("no terminal samples", "with terminal samples"):
        absorbing = data["terminated"] if variant == "with terminal samples" else np.zeros(m, dtype=bool)
        row = mushroom_variant(python, data, absorbing, repeats=1 if quick else 3)
        result["variants"][variant] = row
        if "ours_s" in row:
            print(f"  [2] {variant}: mushroom {row['mushroom_s']:.2f} s, ours {row['ours_s']:.3f} s, "
                  f"ratio {row['ratio']:.0f}; "
                  f"ours vs reference {row['ours_vs_reference']:.1e}, mushroom vs reference "
                  f"{row['mushroom_vs_reference']:.1e}", flush=True)
    return result


def run_mushroom(python: Path, data: dict[str, np.ndarray], absorbing: np.ndarray, repeats: int) -> dict[str, Any]:
    """mushroom-rl's LSPI in its venv on ``data``'s features: its report (times, iterations) and ``weights``."""
    with tempfile.TemporaryDirectory() as tmp:
        npz, runner, weights_out = Path(tmp) / "lspi.npz", Path(tmp) / "run_lspi.py", Path(tmp) / "weights.npy"
        np.savez(npz, features=data["features"], next_features=data["next_features"], actions=data["actions"],
                 rewards=data["rewards"], absorbing=absorbing.astype(np.float64), gamma=GAMMA, n_actions=2,
                 repeats=repeats, epsilon=1e-9)  # mushroom stops on |w - w_old| < epsilon: tiny, to run to a fixed policy
        runner.write_text(MUSHROOM_RUNNER)
        try:
            completed = subprocess.run([str(python), str(runner), str(npz), str(weights_out)], capture_output=True,
                                       text=True, env={**os.environ, **ONE_THREAD}, timeout=600, check=True)
        except subprocess.TimeoutExpired:
            return {"mushroom": "timed out after 600 s (its unbounded while loop)"}
        report = json.loads(completed.stdout.strip().splitlines()[-1])
        return {**report, "weights": np.load(weights_out)}


def mushroom_variant(python: Path, data: dict[str, np.ndarray], absorbing: np.ndarray, repeats: int) -> dict[str, Any]:
    """Ours, mushroom's and the dense reference's weights and times on one variant (terminal samples or not)."""
    from sb3_hapi.core.lstdq import LSTDQSystem
    from sb3_hapi.core.policy_iteration import policy_iteration

    features, n_actions, k = data["features"], 2, data["features"].shape[1]
    ours_next = data["next_features"].copy()
    ours_next[absorbing] = 0.0  # ours: next features zero at terminal samples; mushroom gets the raw ones
    reference, ref_iterations = dense_lspi(features, data["actions"], data["rewards"], ours_next, n_actions, GAMMA)

    def ours() -> tuple[np.ndarray, Any]:
        system = LSTDQSystem(features, data["actions"], data["rewards"], ours_next, n_actions, GAMMA, absorbing=absorbing)
        # Same problem as mushroom's: zero initial weights, no ridge, run until the greedy policy repeats.
        return policy_iteration(system, np.zeros((n_actions, k)), max_iterations=100, tol=0.0, ridge=0.0)

    ours_times = [timed(ours)[0] for _ in range(repeats)]
    report = run_mushroom(python, data, absorbing, repeats)
    if "mushroom" in report:
        return report
    ours_times += [timed(ours)[0] for _ in range(repeats)]  # after as well as before: load drifts hit both
    weights, info = ours()
    mushroom_weights, scale = report["weights"], float(np.linalg.norm(reference))
    return {
        "terminal_samples": int(absorbing.sum()),
        "ours_s": median(ours_times), "mushroom_s": median(report["times"]),
        "ratio": median(report["times"]) / median(ours_times),
        "ours_iterations": info.iterations, "ours_stop": info.stop_reason,
        "mushroom_iterations": int(np.median(report["iterations"])), "reference_iterations": ref_iterations,
        "ours_vs_reference": float(np.linalg.norm(weights - reference)) / scale,
        "mushroom_vs_reference": float(np.linalg.norm(mushroom_weights - reference)) / scale,
        "ours_vs_mushroom": float(np.linalg.norm(weights - mushroom_weights)) / float(np.linalg.norm(mushroom_weights)),
    }
