"""Multi-process pretraining on CPU (gloo, 2 processes): SIGReg and the projector's BatchNorm are statistics of the
global batch, and a 2-process step equals a 1-process step on the same global batch.

What is compared, and what is not:
- Unit level (torch.multiprocessing.spawn, plain torch.distributed): the SIGReg value and its gradient w.r.t. the
  latents; and, through DDP, the parameter gradients and BatchNorm running statistics of a projector trained with
  a per-rank mean term + SIGReg, against one process on the global batch, in float64. The ranks' RNGs are seeded
  differently, so matching projections come from the broadcast, not from luck. Per-rank latent gradients are
  world_size x the 1-process ones (the all-reduce's backward sums over ranks; DDP's gradient averaging divides it
  back out, which the parameter-gradient comparison checks). A control without the process group (today's
  per-rank statistics) must differ.
- Training steps through accelerate's Accelerator (tests/distributed_worker.py, `accelerate launch`): 3 optimizer
  steps of PSGWorldModelPolicy (tiny) on fixed global batches, each rank taking its half, against one process on
  the whole batches: per-step global loss, SIGReg, and the final weights and buffers, without and with gradient
  accumulation (Accelerator.accumulate, 2 micro-batches per step; the 1-process run accumulates the same global
  micro-batches). SGD, since Adam's first steps move weights with a zero exact gradient (biases feeding a
  BatchNorm) by +-lr on rounding noise; no dropout, since its masks cannot match across batch splits.
- lerobot-train end to end: `accelerate launch --multi_gpu --num_processes 2 lerobot-train` at batch 2 against
  `lerobot-train` at batch 4, same seed. LeRobot's EpisodeAwareSampler gives every rank the same permutation and
  accelerate shards it batch by batch (rank r takes batches r, r + 2, ...), so the two ranks' batches at a step are
  the 1-process batch, in order: the global batch really is the same. Compared: the logged loss and SIGReg (LeRobot
  prints 3 decimals) and the checkpoint's weights. lerobot-train 0.6.1 has no gradient accumulation (it steps the
  optimizer after every batch and never enters Accelerator.accumulate), so that is only compared above.
  `accelerate launch --cpu --num_processes 2` starts a single process (accelerate's multi-CPU path needs mpirun),
  hence --multi_gpu, which goes through torchrun; --policy.device=cpu makes LeRobot's Accelerator use gloo.
"""

import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from conftest import cli
from safetensors.torch import load_file

import distributed_worker as worker

HERE = Path(__file__).parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch_two(*args: str) -> list[str]:
    return [cli("accelerate"), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
            "--mixed_precision", "no", "--dynamo_backend", "no", "--main_process_port", str(free_port()), *args]


# --- unit level ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ranks(tmp_path_factory):
    out = tmp_path_factory.mktemp("gloo")
    mp.spawn(worker.sigreg_worker, args=(2, str(out / "init"), str(out)), nprocs=2, join=True)
    return [torch.load(out / f"rank{r}.pt") for r in range(2)], worker.sigreg_reference()


def test_sigreg_and_its_gradient_are_those_of_the_global_batch(ranks):
    results, ref = ranks
    n = worker.N // 2
    for r, res in enumerate(results):
        got = res["global"]
        assert torch.allclose(got["stat"], ref["stat"], rtol=1e-12, atol=0), (r, got["stat"], ref["stat"])
        # The all-reduce's backward sums over ranks: each rank holds 2x its share, which DDP's averaging halves.
        assert torch.allclose(got["z_grad"] / 2, ref["z_grad"][:, r * n:(r + 1) * n], rtol=1e-10, atol=1e-14)
        print(f"rank {r}: |SIGReg diff| {float((got['stat'] - ref['stat']).abs()):.1e}, max |dz diff| "
              f"{float((got['z_grad'] / 2 - ref['z_grad'][:, r * n:(r + 1) * n]).abs().max()):.1e}")


def test_ddp_parameter_gradients_and_batchnorm_statistics_match_one_process(ranks):
    results, ref = ranks
    for res in results:
        got = res["global"]
        for k, g in ref["grads"].items():
            assert torch.allclose(got["grads"][k], g, rtol=1e-10, atol=1e-13), k
        assert torch.allclose(got["running_mean"], ref["running_mean"], rtol=1e-10, atol=1e-13)
        assert torch.allclose(got["running_var"], ref["running_var"], rtol=1e-10, atol=1e-13)
        print("max |param grad diff|", max(float((got["grads"][k] - g).abs().max()) for k, g in ref["grads"].items()))
    # The global loss is the mean of the per-rank losses (equal shards).
    mean_loss = (results[0]["global"]["loss"] + results[1]["global"]["loss"]) / 2
    assert torch.allclose(mean_loss, ref["loss"], rtol=1e-12)


def test_per_rank_statistics_do_not_match(ranks):
    """The control: without the process group each rank's SIGReg and BatchNorm see only its own shard."""
    results, ref = ranks
    for res in results:
        assert abs(float(res["per_rank"]["stat"] - ref["stat"])) > 0.1
        worst = max(float((res["per_rank"]["grads"][k] - g).abs().max()) for k, g in ref["grads"].items())
        assert worst > 1e-3


# --- training steps through accelerate's Accelerator ----------------------------------------------------------
@pytest.fixture(scope="module")
def accelerate_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("accelerate")
    script = str(HERE / "distributed_worker.py")
    one = subprocess.run([sys.executable, script, "train", str(out / "one"), "1,2"], capture_output=True, text=True,
                         timeout=300, cwd=HERE)
    assert one.returncode == 0, one.stderr[-3000:]
    two = subprocess.run(launch_two(script, "train", str(out / "two"), "1,2"), capture_output=True, text=True,
                         timeout=300, cwd=HERE)
    assert two.returncode == 0, two.stderr[-3000:]
    return out


def assert_weights_match(a: dict, b: dict, rtol: float, atol: float) -> float:
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=rtol, atol=atol, msg=lambda m, k=k: f"{k}: {m}")
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)


@pytest.mark.parametrize("grad_accum", [1, 2])
def test_accelerate_steps_match_one_process(accelerate_runs, grad_accum):
    one = json.loads((accelerate_runs / f"one/ga{grad_accum}/log.json").read_text())
    two = json.loads((accelerate_runs / f"two/ga{grad_accum}/log.json").read_text())
    assert (one["num_processes"], two["num_processes"]) == (1, 2)
    assert len(one["log"]) == len(two["log"]) == worker.STEPS * grad_accum
    for a, b in zip(one["log"], two["log"], strict=True):
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-5)
        assert b["sigreg"][0] == b["sigreg"][1]  # every rank holds the same, global, statistic
        assert b["sigreg"][0] == pytest.approx(a["sigreg"][0], rel=1e-5)
    w1 = load_file(accelerate_runs / f"one/ga{grad_accum}/model.safetensors")
    w2 = load_file(accelerate_runs / f"two/ga{grad_accum}/model.safetensors")
    torch.manual_seed(0)
    init = worker.make_policy().state_dict()
    moved = max(float((w1[k] - init[k]).abs().max()) for k in w1 if w1[k].is_floating_point())
    assert moved > 0.1  # the steps really changed the weights
    worst = assert_weights_match(w1, w2, rtol=1e-4, atol=1e-5)
    loss_diff = max(abs(a["loss"] - b["loss"]) for a, b in zip(one["log"], two["log"]))
    print(f"grad_accum={grad_accum}: max |loss diff| {loss_diff:.2e}, max |weight diff| {worst:.2e}, "
          f"max |update| {moved:.2f}")


# --- lerobot-train end to end ------------------------------------------------------------------------------------
E2E_ARGS = ["--policy.type=psg_world_model", "--dataset.repo_id=local/synthetic_arm", "--steps=3", "--save_freq=3",
            "--policy.model_size=tiny", "--policy.frameskip=2", "--policy.sigreg_num_proj=64",
            "--policy.predictor_dropout=0.0", "--num_workers=0", "--policy.device=cpu", "--wandb.enable=false",
            "--log_freq=1", "--seed=1", "--use_policy_training_preset=false", "--optimizer.type=sgd",
            "--optimizer.lr=0.05", "--optimizer.momentum=0.9", "--optimizer.grad_clip_norm=1.0",
            "--scheduler.type=constant_with_warmup", "--scheduler.num_warmup_steps=0"]


def logged(log: str, term: str) -> list[float]:
    return [float(v) for v in re.findall(rf"step:\d+ .*? {term}:([0-9.]+)", log)]


def test_lerobot_train_two_processes_equals_one_process_on_the_same_global_batch(synthetic_dataset, tmp_path):
    common = [*E2E_ARGS, f"--dataset.root={synthetic_dataset}"]
    one = subprocess.run([cli("lerobot-train"), *common, "--batch_size=4", f"--output_dir={tmp_path / 'one'}"],
                         capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr[-3000:]
    two = subprocess.run(launch_two(cli("lerobot-train"), *common, "--batch_size=2", f"--output_dir={tmp_path / 'two'}"),
                         capture_output=True, text=True, timeout=300)
    assert two.returncode == 0, two.stderr[-3000:]
    log1, log2 = one.stdout + one.stderr, two.stdout + two.stderr
    assert "SIGReg and BatchNorm over the global batch of 2 processes" in log2
    assert "global batch of" not in log1
    for term in ("loss", "sigreg", "fwd"):
        a, b = logged(log1, term), logged(log2, term)
        assert len(a) == len(b) == 3, (term, a, b)
        assert b == pytest.approx(a, abs=1.5e-3), term  # LeRobot logs 3 decimals
    ckpt = "checkpoints/last/pretrained_model/model.safetensors"
    w1, w2 = load_file(tmp_path / "one" / ckpt), load_file(tmp_path / "two" / ckpt)
    # float32 over 3 clipped SGD-momentum steps: observed max |diff| ~1e-4 (a BatchNorm running mean), 1e-5 for
    # weights. Today's per-rank statistics moved them by up to 0.13 and failed half the tensors at this tolerance.
    worst = assert_weights_match(w1, w2, rtol=1e-3, atol=5e-4)
    print(f"lerobot-train: max |weight diff| {worst:.2e}")
