"""Training throughput of the world model: psg (grounded) vs lewm (no grounding), same machine, same run.

Each variant trains in its own child process (so peak memory is its own), interleaved over several rounds so a
noisy neighbour on a shared machine hits both alike. Reports frames/s (images encoded per second of training),
peak memory, the ratio psg/lewm, and how close a training step gets to this machine's measured matmul FLOP rate.

    python benchmarks/pretrain_throughput.py                 # CPU, `cpu` preset
    python benchmarks/pretrain_throughput.py --size lewm --batch 128 --device cuda --dtype bf16   # GPU
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import statistics
import time


def matmul_flops(device: str, dtype, n: int, seconds: float = 2.0) -> float:
    import torch

    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    a @ b
    sync(device)
    reps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        reps += 1
    sync(device)
    return 2 * n**3 * reps / (time.perf_counter() - start)


def sync(device: str) -> None:
    import torch

    if device.startswith("cuda"):
        torch.cuda.synchronize()


def measure(args: dict, queue) -> None:
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from lerobot_psg.world_model import SIZE_PRESETS, WorldModel, WorldModelConfig, load_variant

    torch.set_num_threads(args["threads"])
    torch.manual_seed(0)
    device, dtype = args["device"], {"fp32": torch.float32, "bf16": torch.bfloat16}[args["dtype"]]
    cfg = WorldModelConfig(**SIZE_PRESETS[args["size"]], action_dim=14, frameskip=5, state_dim=14, joint_dim=14,
                           objective=load_variant(args["variant"]))
    model = WorldModel(cfg).to(device).train()
    opt = torch.optim.AdamW(model.parameters(), lr=5e-5, weight_decay=1e-3)
    b, s = args["batch"], cfg.image_size
    data = dict(images=torch.rand(b, 4, 3, s, s, device=device), actions=torch.randn(b, 3, 70, device=device),
                state=torch.randn(b, 4, 14, device=device), joints=torch.randn(b, 4, 14, device=device))

    def step():
        with torch.autocast(device_type=device.split(":")[0], dtype=dtype, enabled=dtype != torch.float32):
            loss, _ = model.loss(**data)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    with FlopCounterMode(display=False) as counter:
        step()
    flops = counter.get_total_flops()
    for _ in range(args["warmup"]):
        step()
    sync(device)
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    for _ in range(args["steps"]):
        step()
    sync(device)
    dt = (time.perf_counter() - start) / args["steps"]
    peak = (torch.cuda.max_memory_allocated() if device.startswith("cuda")
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
    queue.put(dict(step_s=dt, frames_per_s=b * 4 / dt, peak_mb=peak / 2**20, flops_per_step=flops))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", default="cpu")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--device", default="cpu")
    p.add_argument("--dtype", default="fp32", choices=["fp32", "bf16"])
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", help="also write the results here")
    a = p.parse_args()
    import torch

    torch.set_num_threads(a.threads)
    peak_flops = matmul_flops(a.device, {"fp32": torch.float32, "bf16": torch.bfloat16}[a.dtype],
                              4096 if a.device.startswith("cuda") else 1024)
    ctx = mp.get_context("spawn")
    results: dict[str, list[dict]] = {"psg": [], "lewm": []}
    for _ in range(a.rounds):
        for variant in results:
            q = ctx.Queue()
            proc = ctx.Process(target=measure, args=(vars(a) | {"variant": variant}, q))
            proc.start()
            results[variant].append(q.get())
            proc.join()
    summary = {}
    for variant, runs in results.items():
        fps = statistics.median(r["frames_per_s"] for r in runs)
        summary[variant] = dict(frames_per_s=fps, peak_mb=max(r["peak_mb"] for r in runs),
                                flops_per_step=runs[0]["flops_per_step"],
                                achieved_tflops=runs[0]["flops_per_step"] * fps / (a.batch * 4) / 1e12)
    print(f"device={a.device} size={a.size} batch={a.batch} dtype={a.dtype} threads={a.threads} rounds={a.rounds}")
    print(f"matmul peak: {peak_flops / 1e12:.3f} TFLOP/s")
    print(f"{'variant':8} {'frames/s':>10} {'peak MB':>9} {'GFLOP/step':>11} {'TFLOP/s':>8} {'% of matmul':>11}")
    for v, s in summary.items():
        print(f"{v:8} {s['frames_per_s']:10.1f} {s['peak_mb']:9.0f} {s['flops_per_step'] / 1e9:11.2f} "
              f"{s['achieved_tflops']:8.3f} {100 * s['achieved_tflops'] * 1e12 / peak_flops:10.1f}%")
    ratio = summary["psg"]["frames_per_s"] / summary["lewm"]["frames_per_s"]
    print(f"psg / lewm throughput ratio: {ratio:.3f}  (grounding heads cost {100 * (1 - ratio):.1f}%)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(args=vars(a), matmul_flops=peak_flops, summary=summary, ratio=ratio), f, indent=2)


if __name__ == "__main__":
    main()
