"""Part 5 of the speed benchmark (scale): ``HKLSPI.fit`` on 10^3 to 10^6 uniform random one-step transitions.

Each point runs in its own subprocess (``python -m benchmarks.speed_scale --scale-point M``), so that its peak
resident memory (``VmHWM``) is its own; ``benchmarks.speed`` calls :func:`part_scale`.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_limits

from benchmarks.speed_common import ONE_THREAD, ROOT, mountain_car_transitions, now, profile_summary, timed

SCALE_VARIANTS = {"default": {}, "one tree": {"selection": None}}


def peak_rss_gib() -> float:
    """This process's peak resident set (``VmHWM``).

    Not ``getrusage(RUSAGE_SELF).ru_maxrss``: Linux carries the parent's peak into a child through fork and exec, so a
    child of a big parent would report the parent's peak.
    """
    status = Path("/proc/self/status").read_text()
    return next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM:")) / 2**20


def scale_point(m: int, max_dictionary_size: int | None, one_tree: bool, profile_path: str | None) -> None:
    """Child process: fit HKLSPI on m uniform random transitions; print one JSON line (time, stages, memory)."""
    import gymnasium as gym

    from sb3_hapi import HKLSPI, replay_buffer_from_arrays  # importing sb3_hapi registers the environments

    env = gym.make("MountainCar-HAPI-v0")
    data = mountain_car_transitions(m, seed=5)
    buffer = replay_buffer_from_arrays(data["obs"], data["actions"], data["rewards"], data["next_obs"], data["terminated"],
                                       env.observation_space, env.action_space)
    del data
    baseline_gib = peak_rss_gib()
    kwargs: dict[str, Any] = dict(SCALE_VARIANTS["one tree" if one_tree else "default"])
    if max_dictionary_size is not None:
        kwargs["max_dictionary_size"] = max_dictionary_size
    model = HKLSPI("HAPIPolicy", env, seed=0, **kwargs)
    profiler = cProfile.Profile() if profile_path else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if profiler is not None:
            profiler.enable()
        seconds, _ = timed(lambda: model.fit(buffer))
        if profiler is not None:
            profiler.disable()
    assert model.tree is not None and model.last_fit is not None
    if profiler is not None and profile_path:
        Path(profile_path).write_text(json.dumps(profile_summary(profiler, 16)))
    stages = dict(model.last_fit.timings)
    stages["buffer -> batch and checks_s"] = seconds - stages.get("total_s", 0.0)
    print(json.dumps({"m": m, "max_dictionary_size": max_dictionary_size, "one_tree": one_tree, "seconds": seconds,
                      "peak_rss_gib": peak_rss_gib(), "baseline_rss_gib": baseline_gib,
                      "dictionary": int(model.tree.nodes[0].q_function.features.n_features), "nodes": len(model.tree),
                      "stages": stages}))


def watch_child(child: subprocess.Popen[str], memory_limit_gib: float, timeout_s: float) -> tuple[float, str]:
    """Poll ``child`` until it exits, killed past ``memory_limit_gib`` resident or ``timeout_s``: (peak GiB, why killed)."""
    peak, start = 0.0, now()
    while child.poll() is None:
        try:
            status = Path(f"/proc/{child.pid}/status").read_text()
            rss = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")) / 2**20
            peak = max(peak, rss)
        except (OSError, StopIteration):
            rss = 0.0
        killed = (f"killed at {rss:.1f} GiB resident (limit {memory_limit_gib:g} GiB)" if rss > memory_limit_gib else
                  f"killed after {timeout_s:.0f} s" if now() - start > timeout_s else "")
        if killed:
            child.kill()
            return peak, killed
        time.sleep(0.05)
    return peak, ""


def run_scale_point(m: int, max_dictionary_size: int | None, memory_limit_gib: float, timeout_s: float,
                    profile: bool = False, one_tree: bool = False) -> dict[str, Any]:
    """One scale point in a subprocess, killed past ``memory_limit_gib`` resident or ``timeout_s``."""
    profile_file = tempfile.NamedTemporaryFile(suffix=".json", delete=False) if profile else None
    command = [sys.executable, "-m", "benchmarks.speed_scale", "--scale-point", str(m),
               "--dictionary", str(max_dictionary_size or 0)] + (["--one-tree"] if one_tree else [])
    if profile_file is not None:
        command += ["--profile-to", profile_file.name]
    start = now()
    child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                             env={**os.environ, **ONE_THREAD})
    peak, killed = watch_child(child, memory_limit_gib, timeout_s)
    stdout, stderr = child.communicate()
    base = {"m": m, "max_dictionary_size": max_dictionary_size, "one_tree": one_tree, "wall_s": now() - start}
    if killed or child.returncode != 0:
        errors = [line.strip() for line in stderr.splitlines() if line.strip()]
        return {**base, "failed": killed or f"exit {child.returncode}: {errors[-1] if errors else ''}", "peak_rss_gib": peak}
    result = {**base, **json.loads(stdout.strip().splitlines()[-1])}
    if profile_file is not None:
        result["profile"] = json.loads(Path(profile_file.name).read_text())
        os.unlink(profile_file.name)
    return result


def describe_point(point: dict[str, Any]) -> str:
    if "failed" in point:
        return point["failed"]
    return (f"{point['seconds']:.1f} s, peak {point['peak_rss_gib']:.2f} GiB, dictionary {point['dictionary']}, "
            f"{point['nodes']} nodes")


def part_scale(quick: bool, memory_limit_gib: float) -> dict[str, Any]:
    """HKLSPI.fit on 10^3..10^6 transitions (defaults, one tree, a capped dictionary): time and peak memory."""
    capped = 50
    if quick:
        sizes, sweep, sweep_m, timeout = [1_000, 10_000], [25, 100], 10_000, 120.0
    else:
        sizes, sweep, sweep_m, timeout = [1_000, 10_000, 100_000, 1_000_000], [25, 50, 100, 200, 400], 100_000, 400.0
    settings = {"default": (None, False), "one tree": (None, True), f"max_dictionary_size={capped}": (capped, False)}
    points: dict[str, list[dict[str, Any]]] = {name: [] for name in [*settings, "sweep"]}
    for m in sizes:
        for name, (cap, one_tree) in settings.items():
            if points[name] and "failed" in points[name][-1]:
                points[name].append({"m": m, "max_dictionary_size": cap, "failed": "not run: a smaller m already failed"})
                continue
            point = run_scale_point(m, cap, memory_limit_gib, timeout, profile=(m == sizes[-1] and name == "default"),
                                    one_tree=one_tree)
            points[name].append(point)
            print(f"  [5] m={m:>9,} {name}: {describe_point(point)}", flush=True)
    for cap in sweep:
        point = run_scale_point(sweep_m, cap, memory_limit_gib, timeout, one_tree=True)
        points["sweep"].append(point)
        print(f"  [5] m={sweep_m:,} one tree, max_dictionary_size={cap}: {describe_point(point)}", flush=True)
    return {"points": points, "capped": capped, "sweep_m": sweep_m, "memory_limit_gib": memory_limit_gib}


def main() -> None:
    """Child process: one scale point (``--scale-point M [--dictionary D] [--one-tree] [--profile-to FILE]``)."""
    parser = argparse.ArgumentParser(description="one scale point of the speed benchmark's part 5 (run by benchmarks.speed)")
    parser.add_argument("--scale-point", type=int, required=True)
    parser.add_argument("--dictionary", type=int, default=0)
    parser.add_argument("--one-tree", action="store_true")
    parser.add_argument("--profile-to", default=None)
    args = parser.parse_args()
    with threadpool_limits(limits=1):
        scale_point(args.scale_point, args.dictionary or None, args.one_tree, args.profile_to)


if __name__ == "__main__":
    main()
