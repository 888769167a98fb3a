"""`lerobot-eval` of a saved policy checkpoint on aloha_fast, as the benchmarks run it (one home for the command)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lerobot_psg.stage_runner import run_logged

BIN = Path(sys.executable).parent


def checkpoint_cameras(checkpoint: Path) -> str:
    """The cameras a saved policy reads (its config's observation.images.* inputs), as aloha_fast's --env.cameras."""
    features = json.loads((Path(checkpoint) / "config.json").read_text())["input_features"]
    return ",".join(k.removeprefix("observation.images.") for k in features if k.startswith("observation.images."))


def lerobot_eval_aloha_fast(checkpoint: Path, out: Path, image_hw: tuple[int, int], n_episodes: int, seed: int,
                            cameras: str | None = None, batch_size: int = 1, device: str = "cpu",
                            task: str = "AlohaTransferCube-v0", extra: list[str] = ()) -> dict:
    """Run lerobot-eval (log beside `out`) and return success rate, mean max reward and per-episode max rewards.
    `cameras` None: the ones the checkpoint was trained on."""
    h, w = image_hw
    cameras = cameras if cameras is not None else checkpoint_cameras(checkpoint) or "top"
    cmd = [BIN / "lerobot-eval", f"--policy.path={checkpoint}", "--env.type=aloha_fast", f"--env.task={task}",
           f"--env.observation_height={h}", f"--env.observation_width={w}", f"--env.cameras={cameras}",
           # lerobot-eval films the first 10 episodes; at the observation size that costs little
           f"--env.visualization_height={h}", f"--env.visualization_width={w}",
           f"--eval.n_episodes={n_episodes}", f"--eval.batch_size={batch_size}", f"--policy.device={device}",
           f"--seed={seed}", f"--output_dir={out}", *extra]
    run_logged(cmd, out.parent / f"{out.name}.log")
    info = json.loads((out / "eval_info.json").read_text())
    (per_task,) = info["per_task"]
    return {"success_rate": info["overall"]["pc_success"] / 100, "avg_max_reward": info["overall"]["avg_max_reward"],
            "max_rewards": per_task["metrics"]["max_rewards"]}
