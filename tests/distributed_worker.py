"""What the processes of tests/test_distributed.py run (a module, not a test file: spawned children import it).

- `sigreg_worker`: one rank of a plain torch.distributed (gloo) group, started by torch.multiprocessing.spawn.
- `python distributed_worker.py train OUT GA`: a few optimizer steps of PSGWorldModelPolicy on fixed global
  batches through accelerate's Accelerator (DDP when started by `accelerate launch --num_processes 2`, a plain
  single process otherwise), each rank taking its contiguous slice of the global batch.
"""

from __future__ import annotations

import json
import os
import sys

import torch
import torch.distributed as dist
from torch import nn

from lerobot_psg.world_model.encoder import Projector
from lerobot_psg.world_model.sigreg import SIGReg

# --- unit level: SIGReg and the projector's BatchNorm under a 2-rank gloo group --------------------------------
T, N, D_IN, D = 3, 16, 5, 6  # time slices, global batch, projector input and latent dims
SEED_RANK0 = 100  # the 1-process reference seeds its RNG the same as rank 0


def global_inputs():
    g = torch.Generator().manual_seed(0)
    z = torch.randn(T, N, D, generator=g, dtype=torch.float64) * 1.3 + 0.2  # latents, not quite N(0, I)
    x = torch.randn(T, N, D_IN, generator=g, dtype=torch.float64)  # projector inputs
    target = torch.randn(T, N, D, generator=g, dtype=torch.float64)
    return z, x, target


def projector_model() -> nn.Module:
    torch.manual_seed(7)
    return Projector(D_IN, 16, D).double()


def projector_loss(model, reg, x, target):
    """A per-rank mean term (averaged by DDP) plus SIGReg, as in the world-model objective."""
    out = model(x)
    return ((out - target) ** 2).mean() + 0.09 * reg(out)


def _rank_results(rank: int, world: int, make_global: bool) -> dict:
    z, x, target = global_inputs()
    n = N // world
    part = slice(rank * n, (rank + 1) * n)
    # Ranks' RNGs differ on purpose: the projections agree only because rank 0's are broadcast.
    torch.manual_seed(SEED_RANK0 + rank)
    reg = SIGReg(num_proj=32).double()
    if make_global:
        reg.use_process_group()
    zr = z[:, part].clone().requires_grad_()
    stat = reg(zr)
    stat.backward()

    model = projector_model()
    if make_global:
        for m in model.modules():
            if hasattr(m, "use_process_group"):
                m.use_process_group()
    ddp = nn.parallel.DistributedDataParallel(model)
    torch.manual_seed(SEED_RANK0 + rank)
    loss = projector_loss(ddp, reg, x[:, part], target[:, part])
    loss.backward()  # DDP averages the parameter gradients over the ranks
    bn = model.net[1]
    return dict(stat=stat.detach(), z_grad=zr.grad, loss=loss.detach(),
                grads={k: p.grad for k, p in model.named_parameters()},
                running_mean=bn.running_mean.clone(), running_var=bn.running_var.clone())


def sigreg_worker(rank: int, world: int, init_file: str, out_dir: str) -> None:
    """Both the global statistics and, as the control, today's per-rank ones, in one process group."""
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        out = {"global": _rank_results(rank, world, True), "per_rank": _rank_results(rank, world, False)}
        torch.save(out, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


def sigreg_reference() -> dict:
    """The same computations in one process on the global batch."""
    z, x, target = global_inputs()
    torch.manual_seed(SEED_RANK0)
    reg = SIGReg(num_proj=32).double()
    z = z.clone().requires_grad_()
    stat = reg(z)
    stat.backward()
    model = projector_model()
    torch.manual_seed(SEED_RANK0)
    loss = projector_loss(model, reg, x, target)
    loss.backward()
    bn = model.net[1]
    return dict(stat=stat.detach(), z_grad=z.grad, loss=loss.detach(),
                grads={k: p.grad for k, p in model.named_parameters()},
                running_mean=bn.running_mean.clone(), running_var=bn.running_var.clone())


# --- training steps of the policy through accelerate -------------------------------------------------------------
CAM = "observation.images.top"
GLOBAL_BATCH, STEPS, FRAMESKIP, NUM_FRAMES = 8, 3, 2, 4


def global_batch(step: int, micro: int) -> dict[str, torch.Tensor]:
    """The fixed global (micro-)batch of an optimizer step, as LeRobot's preprocessor hands it to forward."""
    g = torch.Generator().manual_seed(1000 * step + micro)
    b = GLOBAL_BATCH
    return {CAM: torch.rand(b, NUM_FRAMES, 3, 24, 32, generator=g),
            "observation.state": torch.randn(b, NUM_FRAMES, 2, generator=g),
            "action": torch.randn(b, (NUM_FRAMES - 1) * FRAMESKIP, 2, generator=g)}


def make_policy():
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig
    from lerobot_psg.pretrain.modeling_psg_world_model import PSGWorldModelPolicy

    inputs = {CAM: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 24, 32)),
              "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(2,))}
    outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(2,))}
    # No dropout: its masks are drawn per rank over a different batch size, so they cannot match a 1-process run.
    cfg = PSGWorldModelConfig(model_size="tiny", frameskip=FRAMESKIP, num_frames=NUM_FRAMES, sigreg_num_proj=64,
                              predictor_dropout=0.0, input_features=inputs, output_features=outputs, device="cpu")
    return PSGWorldModelPolicy(cfg)


def train(out_dir: str, grad_accums: list[int]) -> None:
    """For each k in grad_accums: a fresh policy (seed 0), STEPS optimizer steps of k micro-batches each through
    Accelerator.accumulate; writes <out_dir>/ga<k>/{model.safetensors,log.json} from the main process."""
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs, set_seed
    from safetensors.torch import save_file

    torch.set_num_threads(1)
    # As lerobot-train builds it (find_unused_parameters for the variants that leave a head unused).
    acc = Accelerator(cpu=True, step_scheduler_with_optimizer=False,
                      kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)])
    n = GLOBAL_BATCH // acc.num_processes
    part = slice(acc.process_index * n, (acc.process_index + 1) * n)
    for grad_accum in grad_accums:
        acc.gradient_accumulation_steps = grad_accum
        acc.step = 0  # accumulate() counts micro-steps across runs otherwise
        set_seed(0)
        policy = make_policy()
        # SGD, not AdamW: Adam's first steps move every weight by about +-lr whatever its gradient's size, so weights
        # whose exact gradient is zero (a Linear's bias right before a BatchNorm) would move on rounding noise.
        optimizer = torch.optim.SGD(policy.parameters(), lr=0.05, momentum=0.9)
        policy, optimizer = acc.prepare(policy, optimizer)
        log = []
        for step in range(STEPS):
            for micro in range(grad_accum):
                batch = {k: v[part] for k, v in global_batch(step, micro).items()}
                with acc.accumulate(policy):
                    loss, terms = policy(batch)
                    acc.backward(loss)
                    if acc.sync_gradients:
                        acc.clip_grad_norm_(policy.parameters(), 1.0)
                    optimizer.step()
                    optimizer.zero_grad()
                # The global loss: the mean of the per-rank losses (per-rank means over equal shards).
                log.append(dict(loss=float(acc.reduce(loss.detach(), reduction="mean")),
                                sigreg=acc.gather(torch.tensor([terms["sigreg"]])).tolist()))
        if acc.is_main_process:
            out = os.path.join(out_dir, f"ga{grad_accum}")
            os.makedirs(out, exist_ok=True)
            state = {k: v.contiguous() for k, v in acc.unwrap_model(policy).state_dict().items()}
            save_file(state, os.path.join(out, "model.safetensors"))
            with open(os.path.join(out, "log.json"), "w") as f:
                json.dump(dict(num_processes=acc.num_processes, log=log), f)
        acc.wait_for_everyone()
    acc.end_training()


if __name__ == "__main__":
    if sys.argv[1] == "train":
        train(sys.argv[2], [int(k) for k in sys.argv[3].split(",")])
    else:
        raise SystemExit(f"unknown mode {sys.argv[1]!r}")
