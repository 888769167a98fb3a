"""What psg_jepa needs to solve ALOHA transfer cube: one lever per run, on the same demos and the same env seeds.

A run trains a psg_jepa policy with a frozen encoder (or none) on the first `--episodes` demos, on inputs encoded
once (`lerobot_psg.policy.frozen_cache`: the windows, padding, loss and presets of lerobot-train), saves it as an
ordinary LeRobot checkpoint and evaluates it on `aloha_fast` over env seeds `--eval_seed` onwards:

- `--eval=inprocess` (default): LeRobot's own loop in this process (preprocessor -> select_action ->
  postprocessor on FastAlohaEnv, one env, seed eval_seed + i for episode i), without lerobot-eval's video writing;
- `--eval=lerobot-eval`: the real `lerobot-eval` (`--seed=eval_seed`, batch 1: the same seeds).

The levers are flags: `--state_only --env_state` (no camera; joints + true cube pose: the ceiling of everything
after the encoder), `--encoder` (a psg_world_model checkpoint; none: random init of `--size`), `--readout`
(cls | patches), `--estimate_env_state` (the cube pose estimated from the cameras, trained on the recorded one,
fed to the head), `--bottleneck` (the head then reads only the robot state and the estimate), `--cams`, `--steps`,
`--chunk`, `--exec` (actions per query), `--te` (ACT temporal ensembling),
`--episodes`. Each finished run appends one line to `--results` (JSON lines); `--checkpoint` evaluates a saved one.

    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/policy_levers.py --state_only --env_state --steps 10000 \\
        --exec 1 --te 0.01
    python benchmarks/policy_levers.py --encoder outputs/wm_psg --readout patches --steps 10000 --exec 1 --te 0.01
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from aloha_eval import lerobot_eval_aloha_fast

REPO_ID = "local/aloha_transfer_cube"


def build(a, meta):
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig

    cams = [] if a.state_only else [f"observation.images.{c}" for c in a.cams.split(",")]
    torch.manual_seed(a.seed)
    cfg = PSGJEPAConfig(encoder_path=a.encoder, model_size=a.size, camera_keys=cams, use_env_state=a.env_state,
                        freeze_encoder=True, chunk_size=a.chunk, n_action_steps=a.exec,
                        temporal_ensemble_coeff=a.te, visual_readout=a.readout, readout_queries=a.queries,
                        thumbnail_size=a.thumbnail,
                        estimate_env_state=a.estimate_env_state, head_reads_visual=not a.bottleneck,
                        optimizer_lr=a.lr, device=a.device)
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    return policy, pre, post


def cached_inputs(a, policy, pre, table):
    """The frozen encoder's outputs are cached on disk per encoder, readout kind, cameras and demos."""
    from lerobot_psg.policy.frozen_cache import CachedInputs, encode_frames, normalized_columns

    visual = None
    if policy.config.cameras:
        name = (a.encoder or f"random_{a.size}_{a.seed}").strip("/").replace("/", "_")
        readout = f"{a.readout}{a.thumbnail}" if a.readout == "cls_pixels" else a.readout
        path = a.cache_dir / f"{name}_{readout}_{a.cams}_{a.episodes}_{Path(a.root).name}.pt"
        if path.is_file():
            visual = torch.load(path)
        else:
            visual = encode_frames(policy, table, REPO_ID, visual_dtype=torch.float16)
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.save(visual, path)
    return CachedInputs(visual=visual, **normalized_columns(policy.config, pre, table))


@torch.no_grad()
def evaluate_inprocess(policy, pre, post, cams: list[str], image_hw, n_episodes: int, first_seed: int,
                       observation_hook=None):
    """lerobot-eval's loop for one env: LeRobot's observation conversion, the policy's processors, its queue.
    `observation_hook(batch, seed, t)`, if given, may change the converted observation before the policy sees it
    (benchmarks/pose_precision.py shifts the cube pose with it)."""
    from lerobot.envs.utils import preprocess_observation

    from lerobot_psg.sim.aloha import FastAlohaEnv

    env = FastAlohaEnv("transfer_cube", cameras=tuple(c.split(".")[-1] for c in cams), image_size=image_hw,
                       include_env_state=True)
    rewards = []
    for seed in range(first_seed, first_seed + n_episodes):
        obs, _ = env.reset(seed=seed)
        policy.reset()
        best = 0.0
        for t in range(400):  # aloha_fast's episode_length
            batch = preprocess_observation({k: (np.ascontiguousarray(v) if isinstance(v, np.ndarray) else
                                                {c: np.ascontiguousarray(i) for c, i in v.items()})
                                            for k, v in obs.items()})
            if observation_hook is not None:
                batch = observation_hook(batch, seed, t)
            action = post(policy.select_action(pre(batch)))[0].numpy()
            obs, reward, terminated, _, _ = env.step(action)
            best = max(best, reward)
            if terminated:
                break
        rewards.append(best)
    rewards = np.asarray(rewards)
    return {"success_rate": float(np.mean(rewards == 4)), "avg_max_reward": float(rewards.mean()),
            "max_rewards": rewards.tolist()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", default="data/tc200", help="a lerobot-psg-record dataset of aloha_transfer_cube")
    p.add_argument("--episodes", type=int, default=50, help="train on the first N demos")
    p.add_argument("--encoder", default=None)
    p.add_argument("--size", default="cpu", help="model_size of a random-init encoder (no --encoder)")
    p.add_argument("--readout", default="cls", choices=["cls", "patches", "cls_pixels"])
    p.add_argument("--thumbnail", type=int, default=32, help="with --readout cls_pixels: the thumbnail's side")
    p.add_argument("--queries", type=int, default=16)
    p.add_argument("--cams", default="top")
    p.add_argument("--state_only", action="store_true")
    p.add_argument("--env_state", action="store_true", help="feed observation.environment_state (true cube pose)")
    p.add_argument("--estimate_env_state", action="store_true",
                   help="estimate the cube pose from the cameras (trained on the recorded one) and feed it to the head")
    p.add_argument("--bottleneck", action="store_true",
                   help="with --estimate_env_state: the head reads only the robot state and the estimate")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--bs", type=int, default=64)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--chunk", type=int, default=16)
    p.add_argument("--exec", type=int, default=16, help="actions executed per query (n_action_steps)")
    p.add_argument("--te", type=float, default=None, help="temporal ensembling coefficient (needs --exec 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n_eval", type=int, default=20)
    p.add_argument("--eval_seed", type=int, default=1000)
    p.add_argument("--eval", default="inprocess", choices=["inprocess", "lerobot-eval"])
    p.add_argument("--checkpoint", type=Path, default=None, help="evaluate this saved policy instead of training")
    p.add_argument("--save", type=Path, default=None, help="where to save the trained policy")
    p.add_argument("--cache_dir", type=Path, default=Path("outputs/levers_cache"))
    p.add_argument("--results", type=Path, default=Path("outputs/policy_levers.jsonl"))
    p.add_argument("--device", default="cpu")
    a = p.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))

    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_psg.evaluation.dataset import DatasetArgs, load_frame_table
    from lerobot_psg.policy.frozen_cache import train_head
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    meta = LeRobotDatasetMetadata(REPO_ID, root=a.root)
    row = {"args": {k: str(v) for k, v in vars(a).items()}}
    if a.checkpoint is not None:
        policy = PSGJEPAPolicy.from_pretrained(a.checkpoint)
        pre, post = make_pre_post_processors(policy.config, pretrained_path=str(a.checkpoint))
        ckpt = a.checkpoint
    else:
        table = load_frame_table(DatasetArgs(repo_id=REPO_ID, root=a.root, episodes=list(range(a.episodes))))
        policy, pre, post = build(a, meta)
        cache = cached_inputs(a, policy, pre, table)
        t0 = time.time()
        row["train_l1"] = train_head(policy, cache, a.steps, a.bs, a.seed)
        row["train_seconds"] = round(time.time() - t0, 1)
        ckpt = a.save or Path("outputs/levers") / f"run_{int(time.time())}"
        for part in (policy, pre, post):
            part.save_pretrained(ckpt)
    row["checkpoint"] = str(ckpt)
    cams = policy.config.cameras
    image_hw = tuple(meta.features[cams[0]]["shape"][:2]) if cams else (72, 96)
    t0 = time.time()
    if a.eval == "inprocess":
        res = evaluate_inprocess(policy, pre, post, cams, image_hw, a.n_eval, a.eval_seed)
    else:
        res = lerobot_eval_aloha_fast(Path(ckpt), Path(f"{ckpt}_eval"), image_hw, a.n_eval, a.eval_seed,
                                      cameras=",".join(c.split(".")[-1] for c in cams) or "top", device=a.device,
                                      extra=["--env.include_env_state=true"] if policy.config.uses_env_state else [])
    row.update(res, eval_seconds=round(time.time() - t0, 1),
               trainable_params=sum(q.numel() for q in policy.parameters() if q.requires_grad))
    a.results.parent.mkdir(parents=True, exist_ok=True)
    with open(a.results, "a") as f:
        f.write(json.dumps(row) + "\n")
    print(f"RESULT success {res['success_rate']:.2f} mean max reward {res['avg_max_reward']:.2f} "
          f"{res['max_rewards']} ({json.dumps(row['args'])})", flush=True)


if __name__ == "__main__":
    main()
