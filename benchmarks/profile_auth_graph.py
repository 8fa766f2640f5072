"""Where the MACs' time goes in the running graph: cProfile of the composed graph with and without the key.

Runs the composed Maze graph (untrained fixed artefacts) once keyed and once keyless in this process,
each after a warm-up run, under cProfile, and prints the functions by the extra time and the extra
calls the keyed run has. The graph's own noise (load, discovery) is in the totals, so read the
per-function rows, not the difference of the totals.

    scripts/ros_env.sh .venv/bin/python benchmarks/profile_auth_graph.py --episodes 60
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def profile_run(keyed: bool, episodes: int) -> tuple[dict, int]:
    """``pstats`` raw stats of one profiled composed-graph run, and its meta-steps."""
    from bench_ros import graph_parameters

    from wtp_meta.bringup import command as bringup
    from wtp_meta.bringup.artefacts import untrained_artefacts
    from wtp_meta.bringup.composed_node import run_composed
    from wtp_sim.interface import auth

    domain = 1 + (os.getpid() + int(keyed)) % 100
    folder = Path(tempfile.mkdtemp(prefix="wtp_profile_auth_"))
    saved = dict(os.environ)
    try:
        os.environ.update(bringup.graph_environment(domain))
        if keyed:
            os.environ[auth.KEY_FILE_ENV] = str(auth.create_key_file(folder))
        else:
            os.environ.pop(auth.KEY_FILE_ENV, None)
        params = graph_parameters("maze", untrained_artefacts(folder, "maze", seed=3), episodes, 0)
        run_composed(params, domain_id=domain)  # warm-up
        profiler = cProfile.Profile()
        run = profiler.runcall(run_composed, params, domain_id=domain)
        if any(run.refused.values()) or not all(e.complete for e in run.episodes):
            raise RuntimeError(f"the graph did not run cleanly: {run.refused}")
        return pstats.Stats(profiler).stats, sum(e.meta_steps for e in run.episodes)  # type: ignore[attr-defined]
    finally:
        os.environ.clear()
        os.environ.update(saved)
        shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=60, help="episodes per profiled run")
    parser.add_argument("--rows", type=int, default=20, help="functions shown per ranking")
    args = parser.parse_args(argv)
    keyed, steps = profile_run(True, args.episodes)
    keyless, steps_keyless = profile_run(False, args.episodes)
    empty = (0, 0, 0.0, 0.0, {})
    rows = []
    for key in set(keyed) | set(keyless):
        a, b = keyed.get(key, empty), keyless.get(key, empty)
        rows.append((a[2] - b[2], a[1] - b[1], a[1], b[1], f"{Path(key[0]).name}:{key[1]} {key[2]}"))
    print(f"meta-steps: keyed {steps}, keyless {steps_keyless} (Maze, {args.episodes} episodes each)\n")
    print("| extra own time per meta-step (us, profiled) | extra calls | keyed calls | keyless calls | function |")
    print("|---|---|---|---|---|")
    for extra_s, extra_calls, calls_a, calls_b, name in sorted(rows, reverse=True)[: args.rows]:
        print(f"| {1e6 * extra_s / steps:.1f} | {extra_calls} | {calls_a} | {calls_b} | `{name}` |")
    auth_rows = [r for r in rows if "auth.py" in r[4] or "hmac" in r[4].lower() or "_hashlib" in r[4]]
    print(
        f"\nauth.py and HMAC functions together: {1e6 * sum(r[0] for r in auth_rows) / steps:.0f} us per meta-step "
        "(profiled: cProfile itself adds about 1-2x to such small calls)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
