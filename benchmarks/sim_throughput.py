"""Fast vs stock gym-aloha steps/s (same run, same actions), and seconds to record N demos per env.

    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/sim_throughput.py                    # throughput only
    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/sim_throughput.py --record aloha_transfer_cube \
        --num_episodes 50 --root /tmp/bench_data

The stock env (``gym.make("gym_aloha/...", obs_type="pixels_agent_pos")``) renders top, angle and front_close at
640x480 with shadows every step; the fast env renders only ``top`` at the requested size.
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def _steps_per_s(env, actions, seed=0):
    env.reset(seed=seed)
    t = time.perf_counter()
    for a in actions:
        env.step(a)
    return len(actions) / (time.perf_counter() - t)


def throughput(task: str, stock_steps: int, fast_steps: int) -> dict[str, float]:
    import gymnasium as gym
    import gym_aloha  # noqa: F401

    from lerobot_psg.sim import aloha as A
    from lerobot_psg.sim import scripted as S

    acts, _, _ = S.ee_pass(task, 0, max(stock_steps, fast_steps))
    gid = {"transfer_cube": "gym_aloha/AlohaTransferCube-v0", "insertion": "gym_aloha/AlohaInsertion-v0"}[task]
    res = {}
    stock = gym.make(gid, obs_type="pixels_agent_pos")
    stock.reset(seed=0)
    stock.step(acts[0])  # first render creates the GL context
    res["stock 3x640x480"] = _steps_per_s(stock, acts[:stock_steps])
    stock.close()
    for label, kw in [
        ("fast state-only", dict(obs_type="state")),
        ("fast top 96x96 cheap", dict(cameras=("top",), image_size=96, cheap_shading=True)),
        ("fast top 96x128 cheap", dict(cameras=("top",), image_size=(96, 128), cheap_shading=True)),
        ("fast top 96x96 stock shading", dict(cameras=("top",), image_size=96, cheap_shading=False)),
        ("fast top 480x640 cheap", dict(cameras=("top",), image_size=(480, 640), cheap_shading=True)),
    ]:
        env = A.FastAlohaEnv(task, **kw)
        env.reset(seed=0)
        n = fast_steps if "state" in label or "cheap" in label else max(20, fast_steps // 5)
        res[label] = _steps_per_s(env, acts[:n])
    return res


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--tasks", default="transfer_cube,insertion")
    p.add_argument("--stock_steps", type=int, default=20)
    p.add_argument("--fast_steps", type=int, default=200)
    p.add_argument("--record", default="", help="comma-separated env names to record (e.g. aloha_transfer_cube)")
    p.add_argument("--num_episodes", type=int, default=50)
    p.add_argument("--image_size", type=int, default=96)
    p.add_argument("--num_workers", type=int, default=1)
    p.add_argument("--root", type=Path, default=Path("/tmp/psg_bench_data"))
    p.add_argument("--skip_throughput", action="store_true")
    a = p.parse_args()
    if not a.skip_throughput:
        for task in [t for t in a.tasks.split(",") if t]:
            res = throughput(task, a.stock_steps, a.fast_steps)
            base = res["stock 3x640x480"]
            print(f"== {task}: steps/s (ratio to stock)")
            for k, v in res.items():
                print(f"  {k:32s} {v:8.1f}  x{v / base:6.1f}")
    if a.record:
        from lerobot_psg.sim.features import ENV_SPECS
        from lerobot_psg.sim.record import record_dataset

        for env in [e for e in a.record.split(",") if e]:
            root = a.root / env
            t = time.perf_counter()
            record_dataset(env, a.num_episodes, root, image_size=a.image_size, cameras=ENV_SPECS[env].cameras[:1],
                           num_workers=a.num_workers, overwrite=True)
            dt = time.perf_counter() - t
            print(f"== record {env}: {a.num_episodes} episodes at {a.image_size}px, {a.num_workers} worker(s): "
                  f"{dt:.1f} s ({dt / a.num_episodes:.2f} s/episode)")
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
