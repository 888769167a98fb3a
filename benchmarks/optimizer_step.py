"""The optimizer step of the psg_jepa head: torch's default AdamW (multi-tensor) against its fused kernel, side by side.

    python benchmarks/optimizer_step.py                      # the main job's head: input 6656, hidden 1024, 4 blocks
    python benchmarks/optimizer_step.py --in_dim 2048 --steps 50 --json out.json

The head is the policy's own ActionChunkHead at the given size (the main job's: two frames of a cls_pixels encoding,
3200 values each, and the 256-D robot-state features), trained on one fixed random batch with L1, as lerobot-train
steps it. Both optimizers start from the same weights and run in turn, --rounds times in alternating order; the
step is timed alone (forward and backward are the same for both). The weights of the two after their first step
(the same weights and gradients in) are compared: the fused kernel does the same update in another order, so they
differ by float rounding only. Later steps drift further apart, as any reordering does under L1's sign gradients. The presets use the fused one
(lerobot_psg/presets.py, FusedAdamWConfig). Timings need an idle machine: the busy cores before each run are recorded.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from lerobot.optim.optimizers import AdamWConfig
from results_section import busy_cores, git_commit, machine

from lerobot_psg.policy.head import ActionChunkHead
from lerobot_psg.presets import FusedAdamWConfig

# LeRobot's AdamW config against the presets' own (what lerobot-train builds for both policy types).
KINDS = {"default": AdamWConfig, "fused": FusedAdamWConfig}


def run(kind: str, a, seed: int = 0) -> tuple[float, dict]:
    """Mean seconds of one optimizer step after --warmup steps, and the weights after the first step."""
    torch.manual_seed(seed)
    head = ActionChunkHead(a.in_dim, a.chunk_size, a.action_dim, a.hidden_dim, a.num_blocks)
    opt = KINDS[kind](lr=3e-4, weight_decay=1e-4).build(head.parameters())
    x, y = torch.randn(a.batch_size, a.in_dim), torch.randn(a.batch_size, a.chunk_size * a.action_dim)
    times, first = [], None
    for i in range(a.warmup + a.steps):
        loss = (head(x).reshape(a.batch_size, -1) - y).abs().mean()
        opt.zero_grad()
        loss.backward()
        t0 = time.perf_counter()
        opt.step()
        if i >= a.warmup:
            times.append(time.perf_counter() - t0)
        if first is None:
            first = {k: v.detach().clone() for k, v in head.state_dict().items()}
    return statistics.fmean(times), first


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--in_dim", type=int, default=6656)
    p.add_argument("--hidden_dim", type=int, default=1024)
    p.add_argument("--num_blocks", type=int, default=4)
    p.add_argument("--chunk_size", type=int, default=16)
    p.add_argument("--action_dim", type=int, default=14)
    p.add_argument("--batch_size", type=int, default=64)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    torch.set_num_threads(1)  # the CPU runs' setting (OMP_NUM_THREADS=1)
    kinds = list(KINDS)
    runs, weights = [], {}
    for r in range(a.rounds):
        for kind in kinds if r % 2 == 0 else kinds[::-1]:
            busy = busy_cores()
            step_s, weights[kind] = run(kind, a)
            runs.append({"optimizer": kind, "step_s": step_s, "busy_cores_at_start": busy})
            print(f"[optimizer_step] {kind}: {step_s * 1000:.1f} ms a step, {busy} cores busy before", flush=True)
    params = sum(v.numel() for v in weights["default"].values())
    gap = max((weights["default"][k] - weights["fused"][k]).abs().max().item() for k in weights["default"])
    base = statistics.fmean(r["step_s"] for r in runs if r["optimizer"] == kinds[0])
    print(f"\nMachine: {json.dumps(machine())}; commit {git_commit()}; {time.strftime('%Y-%m-%d %H:%M')}; head "
          f"{a.in_dim} -> {a.hidden_dim} x {a.num_blocks} blocks -> {a.chunk_size * a.action_dim} ({params} "
          f"parameters), batch {a.batch_size}, {a.steps} steps timed after {a.warmup}")
    print("| AdamW | runs | step ms (mean, min-max) | ratio to default | busy cores before (max) |")
    print("|---|---|---|---|---|")
    summary = []
    for kind in kinds:
        rs = [r["step_s"] for r in runs if r["optimizer"] == kind]
        busy = max((r["busy_cores_at_start"] or 0) for r in runs if r["optimizer"] == kind)
        summary.append({"optimizer": kind, "step_s": statistics.fmean(rs), "ratio": base / statistics.fmean(rs)})
        flag = " (**not idle**)" if busy > 0.5 else ""
        print(f"| {kind} | {len(rs)} | {statistics.fmean(rs) * 1000:.1f} ({min(rs) * 1000:.1f}-{max(rs) * 1000:.1f})"
              f" | {summary[-1]['ratio']:.2f}x | {busy:.1f}{flag} |")
    print(f"Largest weight difference after one step from the same weights: {gap:.2e}")
    if a.json:
        a.json.write_text(json.dumps({"machine": machine(), "commit": git_commit(), "params": params, "runs": runs,
                                      "summary": summary, "max_weight_difference": gap}, indent=2))


if __name__ == "__main__":
    main()
