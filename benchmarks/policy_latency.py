"""select_action latency of psg_jepa vs LeRobot's ACT on this CPU, same run, same input, plus parameter counts.

Input: what lerobot-eval hands a policy on the stock ALOHA env after its preprocessor: one 480x640 `top` frame
(float in [0, 1]) and a 14-D state, batch 1. Both policies get identical tensors; weights are random (latency
does not depend on them). Per policy it reports

- `select_action` p50/p95/mean over an episode-like stream of calls (most calls pop the action queue; one in
  `n_action_steps` runs the model), which is the per-control-step cost at 50 Hz, and
- `predict_action_chunk` p50/p95 (one model query), the worst-case step.

    OMP_NUM_THREADS=1 python benchmarks/policy_latency.py [--threads 1] [--steps 400] [--json out.json]

The machine is shared, so the run records the load average before and after; compare numbers within one run only.

Measured 2026-12-14, 2-core Intel Xeon VM shared with other jobs, 1 thread, torch 2.11, 480x640 input
(ms; select_action p50/p95 over 400 calls | predict_action_chunk p50/p95 | params):
  load avg 2.7 (about one core busy elsewhere):
    psg_jepa cpu preset, chunk 25    0.45 / 0.72  |    8.5 / 10.1  |  6.1 M
    psg_jepa cpu preset, chunk 8     0.46 / 9.8   |    8.5 / 9.3   |  5.9 M
    psg_jepa lewm preset, chunk 25   1.2  / 2.4   |   74   / 85    | 11.6 M
    ACT (LeRobot default, chunk 100) 0.58 / 0.78  |  595   / 1323  | 51.6 M
  load avg 6-7 (heavily contended): psg_jepa cpu/25 0.87 / 13.0 | 45 / 71;  ACT 1.1 / 13.1 | 1057 / 2151.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

CAMERA = "observation.images.top"
STATE_DIM = ACTION_DIM = 14


def features(h: int, w: int):
    inputs = {CAMERA: PolicyFeature(type=FeatureType.VISUAL, shape=(3, h, w)),
              "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,))}
    return inputs, {"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}


def psg_jepa(h, w, model_size: str, chunk: int, n_action_steps: int):
    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    inputs, outputs = features(h, w)
    cfg = PSGJEPAConfig(input_features=inputs, output_features=outputs, device="cpu", model_size=model_size,
                        chunk_size=chunk, n_action_steps=n_action_steps)
    return PSGJEPAPolicy(cfg)


def act(h, w):
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    inputs, outputs = features(h, w)
    # LeRobot's defaults (resnet18, dim 512, chunk 100 executed open-loop); no ImageNet download offline.
    cfg = ACTConfig(input_features=inputs, output_features=outputs, device="cpu", pretrained_backbone_weights=None)
    return ACTPolicy(cfg)


def percentile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q / 100 * (len(xs) - 1)))]


def measure(policy, h, w, steps: int, queries: int) -> dict:
    policy.eval()
    torch.manual_seed(0)
    # A fresh frame per step, as from an env (and so the history of psg_jepa holds distinct tensors).
    stream = [{CAMERA: torch.rand(1, 3, h, w), "observation.state": torch.randn(1, STATE_DIM)} for _ in range(32)]
    with torch.inference_mode():
        policy.reset()
        for i in range(10):  # warm-up: allocator, first-call overheads
            policy.predict_action_chunk(stream[i])
        policy.reset()
        step_ms = []
        for i in range(steps):
            t0 = time.perf_counter()
            policy.select_action(stream[i % len(stream)])
            step_ms.append(1e3 * (time.perf_counter() - t0))
        query_ms = []
        for i in range(queries):
            t0 = time.perf_counter()
            policy.predict_action_chunk(stream[i % len(stream)])
            query_ms.append(1e3 * (time.perf_counter() - t0))
    n_params = sum(p.numel() for p in policy.parameters())
    return {
        "params_M": round(n_params / 1e6, 2),
        "chunk_size": policy.config.chunk_size,
        "n_action_steps": policy.config.n_action_steps,
        "select_action_p50_ms": round(percentile(step_ms, 50), 3),
        "select_action_p95_ms": round(percentile(step_ms, 95), 3),
        "select_action_mean_ms": round(statistics.fmean(step_ms), 3),
        "predict_chunk_p50_ms": round(percentile(query_ms, 50), 2),
        "predict_chunk_p95_ms": round(percentile(query_ms, 95), 2),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--steps", type=int, default=400, help="select_action calls per policy (400 = one ALOHA episode)")
    p.add_argument("--queries", type=int, default=30, help="predict_action_chunk calls per policy")
    p.add_argument("--json", default=None, help="also write the results here")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    h, w = a.height, a.width
    candidates = {
        # The CPU preset's 64 px ViT with OFT's ALOHA chunk (25) and the paper's (8), and the GPU preset's ViT. The
        # example configs use chunk 16 (docs/history.md, section 6: the chunk-size sweep); a query costs about the same at 8 or 25.
        "psg_jepa cpu-preset chunk25": lambda: psg_jepa(h, w, "cpu", 25, 25),
        "psg_jepa cpu-preset chunk8": lambda: psg_jepa(h, w, "cpu", 8, 8),
        "psg_jepa lewm-preset chunk25": lambda: psg_jepa(h, w, "lewm", 25, 25),
        "act (lerobot default)": lambda: act(h, w),
    }
    load_before = os.getloadavg()
    results = {}
    for name, build in candidates.items():
        results[name] = measure(build(), h, w, a.steps, a.queries)
        print(f"{name:30s} {json.dumps(results[name])}", flush=True)
    run = {"input": f"1x3x{h}x{w} + state {STATE_DIM}", "threads": a.threads, "cpu": platform.processor() or
           platform.machine(), "cpus": os.cpu_count(), "loadavg_before": load_before,
           "loadavg_after": os.getloadavg(), "torch": torch.__version__, "results": results}
    print(f"load average before {load_before}, after {run['loadavg_after']} (1/5/15 min)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(run, f, indent=2)


if __name__ == "__main__":
    main()
