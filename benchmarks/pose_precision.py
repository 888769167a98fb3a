"""How precisely must psg_jepa know the ALOHA cube, and how precisely does a frozen encoder place it?

Measurements (docs/history.md section 10) on the demos of a lerobot-psg-record dataset and env seeds from 1000:

- `bias`: a policy on the true cube pose (`lerobot-train --policy.type=psg_jepa --policy.camera_keys=[]
  --policy.env_state=input ...` on demos recorded with `--env_state`), evaluated on
  aloha_fast with the cube's (x, y) shifted by a fixed offset per episode (a random direction per env seed, the
  same for every offset size) before the policy reads it. The success kept at each offset is the precision an
  estimate of the cube pose must reach.
- `estimate`: a policy trained with `--policy.env_state=estimate+visual`, evaluated in LeRobot's loop, with the RMS
  error of its own cube (x, y) estimate against the env's true pose, on every step and before the grasp, and once
  the cube has moved (lifted, handed over) of its (x, y), height and orientation.
- `codec`: the same episodes of a recorded dataset rendered again live (the recording's seeds) and decoded from its
  video, through an `estimate_env_state` policy: the estimate's error on each. The demos are stored as lossy video
  while the env renders pristine frames, so a gap here is a train / eval mismatch of the frames themselves.
- `heldout`: an `estimate_env_state` policy's estimate on the stored frames of demos it never trained on (a lossless
  recording's frames are exactly the env's renders): what the estimator generalizes to, without the closed loop.
- `reset`: the estimate on the first frame of env seeds alone (the arm at home): what the policy knows of the cube
  before the arm moves. `--renderer` takes those frames from aloha_fast with the stock shading or from LeRobot's
  stock gym_aloha env instead, and reports how far each renderer's frames are from aloha_fast's.
- `probe`: an MLP from a frozen encoder's latent (one camera, the current frame) to the cube's (x, y), fit on the
  frames of some demos and tested on others; RMS error in cm over every test frame and over the test frames before
  the grasp (the cube's (x, y) is still within 5 mm of where it started: the reach, the grasp and the lift, before
  the hand-over carries it sideways; its height is left out, since the cube settles onto the table at reset).

    python benchmarks/pose_precision.py bias --checkpoint outputs/x/state_10k --offsets_cm 0,1,2 --n_eval 10
    python benchmarks/pose_precision.py probe --encoders psg=outputs/wm_psg,pixels:16 --root data/tc200
    python benchmarks/pose_precision.py plot --out docs/img/pose_precision.png   # both, from --results
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_psg.sim.features import ENV_STATE_KEY as ENV_STATE
from policy_vs_act import REPO_ID  # (the recorded demos' repo id: one home)


@torch.no_grad()
def evaluate_inprocess(policy, pre, post, cams: list[str], image_hw, n_episodes: int, first_seed: int,
                       observation_hook=None):
    """lerobot-eval's loop for one env: LeRobot's observation conversion, the policy's processors, its queue, on
    aloha_fast with env seeds first_seed + i. `observation_hook(batch, seed, t)`, if given, may change the converted
    observation before the policy sees it (`bias` shifts the cube pose with it, which lerobot-eval cannot)."""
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


def episodes(spec: str) -> list[int]:
    """'0-39' or '0,5,7' -> episode indices."""
    if "-" in spec:
        first, last = (int(x) for x in spec.split("-"))
        return list(range(first, last + 1))
    return [int(x) for x in spec.split(",")]


def shifted_cube(offset_m: float):
    """An observation hook: the cube's (x, y) moved by `offset_m` in a direction drawn once per env seed."""
    def hook(batch, seed, t):
        angle = np.random.default_rng(seed).uniform(0, 2 * np.pi)
        shift = torch.tensor([np.cos(angle), np.sin(angle)], dtype=batch[ENV_STATE].dtype) * offset_m
        batch = dict(batch)
        batch[ENV_STATE] = batch[ENV_STATE].clone()
        batch[ENV_STATE][:, :2] += shift
        return batch
    return hook


def load_policy(checkpoint: str, needs: str, fix: str):
    """(checkpoint dir, policy, preprocessor, postprocessor); exits with `fix` unless the config's `needs` holds."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    ckpt = Path(checkpoint)
    ckpt = ckpt / "pretrained_model" if (ckpt / "pretrained_model").is_dir() else ckpt
    policy = PSGJEPAPolicy.from_pretrained(ckpt)
    if not getattr(policy.config, needs):
        sys.exit(f"{ckpt}: {fix}")
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    return ckpt, policy, pre, post


def run_bias(a) -> list[dict]:
    ckpt, policy, pre, post = load_policy(a.checkpoint, "uses_env_state", f"it does not read {ENV_STATE}: train "
                                          "one on the true cube pose first (lerobot-train --policy.type=psg_jepa "
                                          "--policy.camera_keys=[] --policy.env_state=input, on demos recorded "
                                          "with lerobot-psg-record --env_state)")
    rows = []
    for cm in (float(x) for x in a.offsets_cm.split(",")):
        t0 = time.time()
        res = evaluate_inprocess(policy, pre, post, policy.config.cameras, (72, 96), a.n_eval, a.eval_seed,
                                 observation_hook=shifted_cube(cm / 100))
        rows.append({"measurement": "bias", "checkpoint": str(ckpt), "offset_cm": cm, "n_eval": a.n_eval,
                     "eval_seed": a.eval_seed, **res, "eval_seconds": round(time.time() - t0, 1)})
        print(f"offset {cm:.1f} cm: success {res['success_rate']:.2f}, mean max reward {res['avg_max_reward']:.2f}",
              flush=True)
    return rows


def env_state_stats(pre) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean, std) of the whole env state (the cube's x, y, z, qw, qx, qy, qz) in the policy's normalizer: its
    estimate is in those units."""
    normalizer = next(step for step in pre.steps if hasattr(step, "stats") and ENV_STATE in (step.stats or {}))
    return tuple(torch.as_tensor(normalizer.stats[ENV_STATE][k], dtype=torch.float32) for k in ("mean", "std"))


def load_estimate_policy(checkpoint: str):
    """`load_policy` for an estimate_env_state policy, plus the (mean, std) its env state estimate is scaled by."""
    ckpt, policy, pre, post = load_policy(checkpoint, "estimates_env_state", f"it does not estimate {ENV_STATE}: "
                                          "train one with --policy.env_state=estimate+visual (or estimate)")
    return (ckpt, policy, pre, post, *env_state_stats(pre))


def before_grasp(xy: torch.Tensor) -> torch.Tensor:
    """(T, 2) cube (x, y) of one episode -> (T,) True while it is within 5 mm of where it started."""
    return (xy - xy[0]).norm(dim=1) < 0.005


def stored_frames(root: str, eps: list[int] | None, camera: str):
    """A recorded dataset's frames of `camera` as floats in [0, 1] (N, C, H, W), the cube's (x, y) (N, 2) and each
    frame's episode (N,), in dataset order."""
    from lerobot_psg.evaluation.dataset import DatasetArgs, iterate_images, load_frame_table

    table = dataclasses.replace(load_frame_table(DatasetArgs(repo_id=REPO_ID, root=root, episodes=eps)),
                                camera_key=camera)
    frames = torch.cat(list(iterate_images(table, REPO_ID, batch_size=256)))
    frames = frames.float() / 255 if frames.dtype == torch.uint8 else frames.float()
    return frames, torch.as_tensor(table.column(ENV_STATE)[:, :2], dtype=torch.float32), np.asarray(table.episode)


def rms(err: torch.Tensor) -> float:
    return round(float(err.pow(2).mean().sqrt()), 2)


def quaternion_angle_deg(q_est: torch.Tensor, q_true: torch.Tensor) -> torch.Tensor:
    """(N, 4) and (N, 4) quaternions -> (N,) the rotation between them in degrees (the estimate normalized first;
    q and -q are the same rotation)."""
    dot = (torch.nn.functional.normalize(q_est, dim=1) * torch.nn.functional.normalize(q_true, dim=1)).sum(1).abs()
    return torch.rad2deg(2 * torch.acos(dot.clamp(max=1.0)))


def run_estimate(a) -> list[dict]:
    """The estimate the head reads, against the true cube pose, in the eval loop itself: the (x, y) on every step and
    before the grasp, and once the cube has moved (lifted, handed over) also its height and orientation."""
    ckpt, policy, pre, post, mean, std = load_estimate_policy(a.checkpoint)
    estimates, poses, still_flags, start = [], [], [], {}  # per step; and each episode's first (x, y)
    policy.model.env_state_estimator.register_forward_hook(lambda m, i, out: estimates.append(out.detach()[0]))

    def record(batch, seed, t):  # called before the policy reads the step, so the lists stay paired
        true = batch[ENV_STATE][0].float()
        start.setdefault(seed, true[:2])
        poses.append(true)
        still_flags.append(bool((true[:2] - start[seed]).norm() <= 0.005))
        return batch

    t0 = time.time()
    res = evaluate_inprocess(policy, pre, post, policy.config.cameras, (72, 96), a.n_eval, a.eval_seed,
                             observation_hook=record)
    true = torch.stack(poses)
    est = torch.stack(estimates).float() * std + mean  # (steps, 7): x, y, z, qw, qx, qy, qz
    err = (est[:, :2] - true[:, :2]).norm(dim=1) * 100
    still = torch.as_tensor(still_flags)
    moved = ~still
    row = {"measurement": "estimate", "checkpoint": str(ckpt), "n_eval": a.n_eval, "eval_seed": a.eval_seed, **res,
           "rms_cm_all": rms(err), "rms_cm_pre_grasp": rms(err[still]), "steps_moved": int(moved.sum()),
           "rms_cm_moved": rms(err[moved]),
           "rms_cm_z_moved": rms((est[moved, 2] - true[moved, 2]) * 100),
           "rms_deg_rotation_moved": rms(quaternion_angle_deg(est[moved, 3:7], true[moved, 3:7])),
           "eval_seconds": round(time.time() - t0, 1)}
    print(f"success {res['success_rate']:.2f}; the head's cube (x, y) estimate is off by {row['rms_cm_all']} cm RMS "
          f"({row['rms_cm_pre_grasp']} cm before the grasp); once the cube has moved ({row['steps_moved']} steps): "
          f"(x, y) {row['rms_cm_moved']} cm, height {row['rms_cm_z_moved']} cm, orientation "
          f"{row['rms_deg_rotation_moved']} degrees RMS", flush=True)
    return [row]


@torch.no_grad()
def estimate_xy(policy, frames: torch.Tensor, gap: int, mean, std) -> torch.Tensor:
    """An estimate policy's cube (x, y) in metres for one episode's (T, C, H, W) frames in [0, 1], each paired with
    the frame `gap` steps earlier (clamped at the start), as the policy pairs them."""
    t = torch.arange(len(frames))
    pair = torch.stack([frames[(t - gap).clamp_min(0)], frames[t]], dim=1)
    return policy.estimate_env_state({policy.config.cameras[0]: pair})[:, :2] * std[:2] + mean[:2]


def run_heldout(a) -> list[dict]:
    """The estimate on a dataset's stored frames (demos the policy never trained on), per episode and overall: what
    the estimator generalizes to, without the closed loop's drift. On a lossless recording the frames are exactly
    what the env renders."""
    ckpt, policy, _, _, mean, std = load_estimate_policy(a.checkpoint)
    frames, xy, ep = stored_frames(a.root, episodes(a.episodes) if a.episodes else None, policy.config.cameras[0])
    all_err, pre_err = [], []
    for e in np.unique(ep):
        idx = np.flatnonzero(ep == e)
        err = (estimate_xy(policy, frames[idx], policy.config.frame_gap, mean, std) - xy[idx]).norm(dim=1) * 100
        all_err.append(err)
        pre_err.append(err[before_grasp(xy[idx])])
    row = {"measurement": "heldout", "checkpoint": str(ckpt), "root": a.root, "episodes": a.episodes,
           "rms_cm_all": rms(torch.cat(all_err)), "rms_cm_pre_grasp": rms(torch.cat(pre_err)),
           "per_episode_pre_grasp": [rms(x) for x in pre_err]}
    print(f"the estimate on {len(pre_err)} stored episodes of {a.root}: {row['rms_cm_pre_grasp']} cm RMS before the "
          f"grasp, {row['rms_cm_all']} cm over all frames", flush=True)
    return [row]


RENDERERS = ("fast", "fast_full", "fast_full_480", "stock", "stock_at_train_size")


def first_frames(renderer: str, camera: str, seeds: list[int], train_hw: tuple[int, int]):
    """Each env seed's first frame from one renderer, as (C, H, W) in [0, 1], with the cube's true (x, y):
    `fast` is aloha_fast as the demos record it (cheap shading, rendered at the training size), `fast_full` the same
    with the stock shading (shadows, multisampling), `fast_full_480` that renderer at the stock env's 480x640
    area-resized to the training size, `stock` LeRobot's gym_aloha env (480x640, shadows) as `lerobot-eval
    --env.type=aloha` feeds it, and `stock_at_train_size` that frame area-resized to the training size."""
    import gymnasium as gym
    import torch.nn.functional as F

    from lerobot_psg.sim.aloha import FastAlohaEnv, object_pose

    if renderer.startswith("stock"):
        import gym_aloha  # noqa: F401 - registers the env

        env = gym.make("gym_aloha/AlohaTransferCube-v0", obs_type="pixels_agent_pos")
    else:
        env = FastAlohaEnv("transfer_cube", cameras=(camera,),
                           image_size=(480, 640) if renderer == "fast_full_480" else train_hw,
                           cheap_shading=renderer == "fast")
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        frame = torch.as_tensor(obs["pixels"][camera].copy()).permute(2, 0, 1).float() / 255
        if renderer in ("stock_at_train_size", "fast_full_480"):
            frame = F.interpolate(frame[None], size=train_hw, mode="area")[0]
        yield frame, torch.as_tensor(object_pose("transfer_cube", seed)[:2], dtype=torch.float32)
    env.close()


def run_reset(a) -> list[dict]:
    """The estimate on each env seed's first frame (the arm at home, the cube where it spawned), alone: what the
    policy knows of the cube before the arm moves, when nothing but the cube itself can say where it is. With
    `--renderer`, the same seeds from another renderer, and how far its frames are from `--reference`'s."""
    ckpt, policy, _, _, mean, std = load_estimate_policy(a.checkpoint)
    camera = policy.config.cameras[0].split(".")[-1]
    train_hw = tuple(policy.config.input_features[policy.config.cameras[0]].shape[1:])
    rows = []
    for name, seeds in (("seeds", a.seeds), ("eval_seeds", a.eval_seeds)):
        seeds = episodes(seeds)
        errs, pixel_diff = [], []
        reference = first_frames(a.reference, camera, seeds, train_hw) if a.renderer != a.reference else None
        for frame, true in first_frames(a.renderer, camera, seeds, train_hw):
            errs.append(float((estimate_xy(policy, frame[None], policy.config.frame_gap, mean, std)[0] - true).norm())
                        * 100)
            if reference is not None:  # the mean absolute pixel gap to the reference's frame, at the training size
                ref, _ = next(reference)
                small, ref = (torch.nn.functional.interpolate(f[None], size=train_hw, mode="area")[0]
                              for f in (frame, ref))
                pixel_diff.append(float((small - ref).abs().mean()) * 255)
        rows.append({"measurement": "reset", "checkpoint": str(ckpt), "seeds": a.seeds if name == "seeds"
                     else a.eval_seeds, "which": name, "renderer": a.renderer, "rms_cm": rms(torch.tensor(errs)),
                     "per_seed_cm": [round(e, 2) for e in errs],
                     **({"reference": a.reference, "mean_abs_pixel_gap": round(float(np.mean(pixel_diff)), 2)}
                        if pixel_diff else {})})
        gap = f"; frames {rows[-1]['mean_abs_pixel_gap']}/255 from {a.reference}'s" if pixel_diff else ""
        print(f"[{a.renderer}] the estimate on the first frame of env seeds {rows[-1]['seeds']}: {rows[-1]['rms_cm']}"
              f" cm RMS{gap}", flush=True)
    return rows


def run_codec(a) -> list[dict]:
    from lerobot_psg.recording_meta import read_recording_meta
    from lerobot_psg.sim.record import generate_episode

    ckpt, policy, _, _, mean, std = load_estimate_policy(a.checkpoint)
    recording = read_recording_meta(a.root)
    if not recording.get("seeds"):
        sys.exit(f"{a.root} has no lerobot-psg-record metadata (meta/psg_recording.json): its episodes cannot be "
                 "rendered again")
    camera = policy.config.cameras[0]
    if len(policy.config.cameras) != 1:
        sys.exit("codec compares one camera: use a policy trained on one")
    eps = episodes(a.episodes)
    decoded, xy, ep = stored_frames(a.root, eps, camera)

    rows = []
    for e in eps:
        idx = np.flatnonzero(ep == e)
        live = generate_episode(recording["env"], recording["seeds"][e], (camera.split(".")[-1],),
                                tuple(recording["image_hw"]), recording["cheap_shading"],
                                recording["episode_length"], recording["randomize"])["frames"][camera]
        live = torch.as_tensor(np.asarray(live)).permute(0, 3, 1, 2).float() / 255
        n = min(len(live), len(idx))
        true = xy[idx[:n]]
        still = before_grasp(true)
        err = {name: ((estimate_xy(policy, frames, policy.config.frame_gap, mean, std) - true).norm(dim=1) * 100)[still]
               for name, frames in
               (("live", live[:n]), ("decoded", decoded[idx[:n]]))}
        row = {"measurement": "codec", "checkpoint": str(ckpt), "root": a.root, "episode": int(e),
               "mean_abs_pixel_difference": round(float((live[:n] - decoded[idx[:n]]).abs().mean()), 4),
               **{f"rms_cm_pre_grasp_{k}": rms(v) for k, v in err.items()}}
        rows.append(row)
        print(f"episode {e}: |live - decoded| {row['mean_abs_pixel_difference']} per pixel; the estimate before the "
              f"grasp is off by {row['rms_cm_pre_grasp_live']} cm on live frames, "
              f"{row['rms_cm_pre_grasp_decoded']} cm on the decoded video", flush=True)
    return rows


def run_probe(a) -> list[dict]:
    from lerobot_psg.evaluation.dataset import DatasetArgs, load_frame_table
    from lerobot_psg.evaluation.encoders import build_encoder
    from lerobot_psg.policy.encoded_dataset import encode_table
    from lerobot_psg.policy.readout import make_readout

    train_eps, test_eps = episodes(a.train_episodes), episodes(a.test_episodes)
    table = load_frame_table(DatasetArgs(repo_id=REPO_ID, root=a.root, episodes=sorted({*train_eps, *test_eps})))
    ep = np.asarray(table.episode)
    xy = torch.as_tensor(table.column(ENV_STATE)[:, :2], dtype=torch.float32)
    first = {e: np.flatnonzero(ep == e)[0] for e in np.unique(ep)}
    still = ((xy - xy[[first[e] for e in ep]]).norm(dim=1) < 0.005).numpy()
    train, test = np.isin(ep, train_eps), np.isin(ep, test_eps)
    mean, std = xy[train].mean(0), xy[train].std(0)
    target = (xy - mean) / std
    rows = []
    for item in a.encoders.split(","):
        encoder = build_encoder(item, seed=a.seed)  # lerobot-psg-probe's specs: checkpoints, random:, pixels:
        name, path = encoder.label, encoder.spec
        latents = encode_table(encoder.module, make_readout("cls"), table, [a.camera], REPO_ID)[:, 0].float()
        torch.manual_seed(a.seed)
        d = latents.shape[1]
        mlp = torch.nn.Sequential(torch.nn.LayerNorm(d), torch.nn.Linear(d, 256), torch.nn.GELU(),
                                  torch.nn.Linear(256, 256), torch.nn.GELU(), torch.nn.Linear(256, 2))
        opt = torch.optim.AdamW(mlp.parameters(), lr=1e-3, weight_decay=1e-4)
        rng, idx = np.random.default_rng(a.seed), np.flatnonzero(train)
        for _ in range(a.steps):
            b = torch.as_tensor(rng.choice(idx, 256))
            loss = ((mlp(latents[b]) - target[b]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            err_cm = ((mlp(latents) - target) * std).norm(dim=1) * 100
        row = {"measurement": "probe", "encoder": name, "path": path, "camera": a.camera, "root": a.root,
               "train_episodes": a.train_episodes, "test_episodes": a.test_episodes,
               "rms_cm_train": rms(err_cm[train]), "rms_cm_test": rms(err_cm[test]),
               "rms_cm_test_pre_grasp": rms(err_cm[test & still])}
        rows.append(row)
        print(f"{name}: RMS cube (x, y) error, test {row['rms_cm_test']} cm, before the grasp "
              f"{row['rms_cm_test_pre_grasp']} cm (train {row['rms_cm_train']} cm)", flush=True)
    return rows


def run_plot(a) -> list[dict]:
    """Success against the offset fed to the head, beside each encoder's probe error before the grasp."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in a.results.read_text().splitlines() if line.strip()]
    bias = {r["offset_cm"]: r for r in rows if r["measurement"] == "bias"}  # the last run of each offset
    probes = {r["encoder"]: r for r in rows if r["measurement"] == "probe"}
    if not bias or not probes:
        sys.exit(f"{a.results} needs both bias and probe rows: run those measurements first")
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8), gridspec_kw={"width_ratios": [1, 1.4]})
    offsets = sorted(bias)
    left.plot(offsets, [100 * bias[o]["success_rate"] for o in offsets], "o-", color="tab:blue")
    left.set(xlabel="cube (x, y) error fed to the true-state head (cm)", ylabel="success (%)", ylim=(0, 100),
             title=f"how precisely the head must know the cube ({bias[offsets[0]]['n_eval']} episodes)")
    left.axhline(80, color="grey", ls=":", lw=1)
    names = sorted(probes, key=lambda n: probes[n]["rms_cm_test_pre_grasp"])
    errs = [probes[n]["rms_cm_test_pre_grasp"] for n in names]
    right.barh(names, errs, color=["tab:green" if n.startswith("pixels") else "tab:orange" for n in names])
    right.axvline(1.0, color="grey", ls=":", lw=1)
    right.set(xlabel="RMS cube (x, y) error before the grasp, held-out demos (cm)",
              title="how precisely frozen features place it")
    right.invert_yaxis()
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")
    return []


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="measurement", required=True)
    b = sub.add_parser("bias", help="success of a true-state policy when its cube pose is off by a fixed offset")
    b.add_argument("--checkpoint", required=True)
    b.add_argument("--offsets_cm", default="0,1,2")
    b.add_argument("--n_eval", type=int, default=20)
    b.add_argument("--eval_seed", type=int, default=1000)
    e = sub.add_parser("estimate", help="success and the closed-loop error of an estimate_env_state policy")
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--n_eval", type=int, default=10)
    e.add_argument("--eval_seed", type=int, default=1000)
    c = sub.add_parser("codec", help="an estimate policy on live-rendered vs video-decoded frames of the same demos")
    c.add_argument("--checkpoint", required=True)
    c.add_argument("--root", default="data/tc200")
    c.add_argument("--episodes", default="160-163")
    h = sub.add_parser("heldout", help="an estimate policy's error on a dataset's stored frames, no rendering")
    h.add_argument("--checkpoint", required=True)
    h.add_argument("--root", required=True)
    h.add_argument("--episodes", default=None, help="e.g. 160-199 (default: all)")
    r = sub.add_parser("reset", help="an estimate policy's error on the first frame of env seeds (arm at home)")
    r.add_argument("--checkpoint", required=True)
    r.add_argument("--seeds", default="0-19", help="e.g. the policy's own demo seeds")
    r.add_argument("--eval_seeds", default="1000-1019")
    r.add_argument("--renderer", choices=RENDERERS, default="fast",
                   help="where the first frames come from (see first_frames); the stock ones are 480x640")
    r.add_argument("--reference", choices=RENDERERS, default="fast",
                   help="the renderer whose frames the pixel gap is measured against, at the training size")
    q = sub.add_parser("probe", help="RMS error of an MLP from frozen latents to the cube's (x, y)")
    q.add_argument("--encoders", required=True,
                   help="name=spec,... with lerobot-psg-probe's specs: a checkpoint, random:<size>, pixels:<side>")
    q.add_argument("--root", default="data/tc200")
    q.add_argument("--camera", default="observation.images.top")
    q.add_argument("--train_episodes", default="0-39")
    q.add_argument("--test_episodes", default="40-49")
    q.add_argument("--steps", type=int, default=3000)
    q.add_argument("--seed", type=int, default=0)
    g = sub.add_parser("plot", help="the bias curve and the probe errors of --results, as a figure")
    g.add_argument("--out", type=Path, default=Path("docs/img/pose_precision.png"))
    p.add_argument("--results", type=Path, default=Path("outputs/pose_precision.jsonl"))
    a = p.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    rows = {"bias": run_bias, "estimate": run_estimate, "probe": run_probe, "plot": run_plot,
            "codec": run_codec, "heldout": run_heldout, "reset": run_reset}[a.measurement](a)
    a.results.parent.mkdir(parents=True, exist_ok=True)
    with open(a.results, "a") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
