"""Kill and resume: a real `lerobot-train` run (pretraining, then a psg_jepa policy) is killed with SIGKILL after a
mid-run checkpoint exists, resumed with LeRobot's own `--resume=true --config_path=<run>/checkpoints/last/...`, and
compared with an uninterrupted run of the same total steps, on CPU.

What is compared, and why it can be exact (docs/resume.md has the sources):
- Every logged step of the resumed run (log_freq=1): the loss, grad norm, lr and every policy term, as LeRobot prints
  them (3 decimals; LeRobot logs nothing more precise), against the uninterrupted run's line for the same step.
- Bit for bit, every checkpoint the resumed run writes: model.safetensors, the optimizer state, the scheduler state,
  the training step and the policies' own RNG state (psg_train_rng.json). Equal weights after the last step mean
  every resumed update was the uninterrupted one. The next checkpoint after `last` is left half-written before the
  resume (truncated model.safetensors, no scheduler state), as a kill during a save leaves it: LeRobot updates
  `last` only after a complete save, so the resume starts from the complete one and rewrites the broken one.
- Data order: LeRobot's EpisodeAwareSampler is a pure function of (seed, epoch), and on resume lerobot-train puts it
  at the right epoch and offset (the "Resuming data order at epoch E, sample S" line is checked against the step).
  accelerate then calls the sampler's set_epoch with its own pass counter (0 in the resumed process); the plugin
  keeps the sampler's own epoch (lerobot_psg/resume_data_order.py), so a kill after the first epoch resumes exactly.
  Both datasets here have a partial last batch and the resumed part crosses epoch boundaries.
- RNG: the pretraining stage draws SIGReg projections and predictor dropout (0.1) at every step; the policy run sets
  head.dropout=0.1 (its default is 0, i.e. no randomness at all). LeRobot restores the global RNGs on resume, but the
  DataLoader iterator it then creates draws its base seed from the global torch RNG at the resumed step, which the
  uninterrupted run did not do there; the policies therefore draw their training randomness from their own
  (seed, step) stream, saved with the checkpoint (lerobot_psg/training_rng.py). Without it the sigreg term differs
  from the first resumed step on.

The gap the plugin cannot close, asserted as it is: the checkpoint's *global* torch RNG state (LeRobot's
rng_state.safetensors) of the resumed run is not the uninterrupted run's once it resumed mid-epoch (Python's and
numpy's are); anything else drawing from it (LeRobot's image transforms, `--dataset.image_transforms.enable=true`,
or DataLoader workers' seeds) is not reproduced after a resume. Not covered here, and not exact in LeRobot 0.6.1:
streaming datasets (no sampler, the stream restarts), a changed batch size or number of processes, GPU kernels.
"""

import json
import os
import re
import signal
import subprocess
from pathlib import Path

import pytest
import torch
from conftest import cli
from safetensors.torch import load_file

# Killed in the second epoch of both runs (8 pretraining batches an epoch, 11 policy batches): before the plugin's
# lerobot_psg/resume_data_order.py, accelerate reset the resumed sampler to epoch 0 there.
STEPS, SAVE_FREQ, KILL_AT = 30, 2, 12
COMMON = ["--dataset.repo_id=local/synthetic_arm", f"--steps={STEPS}", f"--save_freq={SAVE_FREQ}", "--batch_size=4",
          "--num_workers=0", "--policy.device=cpu", "--wandb.enable=false", "--log_freq=1", "--seed=7"]
WORLD_MODEL = ["--policy.type=psg_world_model", "--policy.model_size=tiny", "--policy.frameskip=2",
               "--policy.sigreg_num_proj=64"]  # predictor_dropout keeps its default 0.1
POLICY = ["--policy.type=psg_jepa", "--policy.model_size=tiny", "--policy.head.hidden_dim=32", "--policy.chunk_size=2",
          "--policy.n_action_steps=2", "--policy.head.dropout=0.1"]
TIMING = re.compile(r" (updt_s|data_s|smp/s):\S+")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """2 episodes of 21 frames: 30 pretraining windows (8 batches of 4, the last of 2), 42 policy samples (11)."""
    from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset

    root = tmp_path_factory.mktemp("data") / "resume_arm"
    make_synthetic_dataset(root, num_episodes=2, length=21)
    return root


def logged_steps(text: str) -> dict[int, str]:
    """step -> LeRobot's log line of that step from `step:` on, without its timings."""
    return {int(m.group(1)): TIMING.sub("", m.group(0)) for m in re.finditer(r"step:(\d+) .*", text)}


def run_uninterrupted(args, out):
    res = subprocess.run([cli("lerobot-train"), *args, f"--output_dir={out}"], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout + res.stderr


def last_step(last) -> int:
    return int(os.readlink(last))


# lerobot-train itself, with one change: right after LeRobot points `last` at the checkpoint of step KILL_AT, the
# process sends itself SIGKILL. A watcher polling `last` from the test process raced the tiny run: on CI's busy cores
# it was descheduled while training reached step STEPS, and the test failed without a kill. The kill still lands
# mid-training, between LeRobot's own calls, exactly where the watcher meant it to.
KILLED_TRAIN = f"""
import os, signal, sys
import lerobot.scripts.lerobot_train as train
update = train.update_last_checkpoint
def update_then_die(checkpoint_dir):
    update(checkpoint_dir)
    if int(checkpoint_dir.name) >= {KILL_AT}:
        os.kill(os.getpid(), signal.SIGKILL)
train.update_last_checkpoint = update_then_die
sys.argv[0] = "lerobot-train"
sys.exit(train.main())
"""


def run_and_kill(args, out, log_path):
    """Run lerobot-train until `last` points at checkpoint KILL_AT, SIGKILLed there; return that step."""
    last = out / "checkpoints" / "last"
    with open(log_path, "w") as log:
        proc = subprocess.run([str(Path(cli("lerobot-train")).parent / "python"), "-c", KILLED_TRAIN, *args,
                               f"--output_dir={out}"], stdout=log, stderr=subprocess.STDOUT, timeout=600)
    assert proc.returncode == -signal.SIGKILL, f"lerobot-train exited ({proc.returncode}) without the kill: " + \
        log_path.read_text()[-3000:]
    assert not (out / "checkpoints" / f"{STEPS:06d}").exists(), \
        f"the run reached step {STEPS} before the kill: it was not killed mid-training"
    assert last_step(last) == KILL_AT
    return KILL_AT


def break_next_checkpoint(out, step):
    """What a kill during the save of the next checkpoint leaves: a directory with a truncated model.safetensors."""
    nxt = out / "checkpoints" / f"{step + SAVE_FREQ:06d}"
    model = nxt / "pretrained_model" / "model.safetensors"
    if not model.is_file():  # the kill came before that save started: make one as a kill during it would leave it
        model.parent.mkdir(parents=True, exist_ok=True)
        model.write_bytes((out / "checkpoints" / f"{step:06d}" / "pretrained_model" / "model.safetensors").read_bytes())
    model.write_bytes(model.read_bytes()[: model.stat().st_size // 2])
    (nxt / "training_state" / "scheduler_state.json").unlink(missing_ok=True)


def assert_same_tensors(a, b, what):
    ta, tb = load_file(a), load_file(b)
    assert set(ta) == set(tb), what
    diff = [k for k in ta if not torch.equal(ta[k], tb[k])]
    assert not diff, f"{what}: {diff[:5]} differ"


def kill_and_resume(args, tmp_path, samples_per_epoch):
    full, killed = tmp_path / "full", tmp_path / "killed"
    full_log = logged_steps(run_uninterrupted(args, full))
    assert sorted(full_log) == list(range(1, STEPS + 1))

    resumed_from = run_and_kill(args, killed, tmp_path / "killed.log")
    assert json.loads((killed / "checkpoints/last/training_state/training_step.json").read_text())["step"] \
        == resumed_from
    break_next_checkpoint(killed, resumed_from)

    res = subprocess.run([cli("lerobot-train"), "--resume=true",
                          f"--config_path={killed}/checkpoints/last/pretrained_model/train_config.json"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    text = res.stdout + res.stderr
    resumed_log = logged_steps(text)

    # It continues at the step after the checkpoint, and ends where the uninterrupted run ended.
    assert sorted(resumed_log) == list(range(resumed_from + 1, STEPS + 1))
    order = re.search(r"Resuming data order at epoch (\d+), sample (\d+)", text)
    assert order, "LeRobot did not restore the sampler position"
    batches_per_epoch = -(-samples_per_epoch // 4)  # the last batch of an epoch is partial
    assert (int(order.group(1)), int(order.group(2))) == (resumed_from // batches_per_epoch,
                                                          resumed_from % batches_per_epoch * 4)
    # The loss curve: the first resumed step and every one after it, as LeRobot logs them.
    diff = [s for s in resumed_log if resumed_log[s] != full_log[s]]
    assert not diff, "\n".join(f"uninterrupted {full_log[s]}\nresumed       {resumed_log[s]}" for s in diff[:3])

    # Every checkpoint the resumed run wrote (the half-written one included) equals the uninterrupted run's.
    for step in range(resumed_from + SAVE_FREQ, STEPS + 1, SAVE_FREQ):
        a, b = (run / "checkpoints" / f"{step:06d}" for run in (full, killed))
        assert_same_tensors(a / "pretrained_model/model.safetensors", b / "pretrained_model/model.safetensors",
                            f"weights at step {step}")
        assert_same_tensors(a / "training_state/optimizer_state.safetensors",
                            b / "training_state/optimizer_state.safetensors", f"optimizer state at step {step}")
        for name in ("training_state/optimizer_param_groups.json", "training_state/scheduler_state.json",
                     "training_state/training_step.json", "pretrained_model/psg_train_rng.json"):
            assert json.loads((a / name).read_text()) == json.loads((b / name).read_text()), (name, step)
    assert json.loads((killed / "checkpoints/last/pretrained_model/psg_train_rng.json").read_text())["step"] == STEPS

    # The gap LeRobot leaves (see the module docstring): its global torch RNG is not continued exactly.
    rng_a, rng_b = (load_file(run / "checkpoints" / f"{STEPS:06d}" / "training_state/rng_state.safetensors")
                    for run in (full, killed))
    assert all(torch.equal(rng_a[k], rng_b[k]) for k in rng_a if k.startswith(("py_", "np_")))
    if resumed_from % batches_per_epoch:
        # Resumed mid-epoch: LeRobot's new DataLoader iterator drew its seed from the restored global RNG, which the
        # uninterrupted run did not do there (at an epoch start it did too, so nothing to show then).
        assert not torch.equal(rng_a["torch_rng_state"], rng_b["torch_rng_state"])


def test_pretraining_killed_and_resumed_equals_the_uninterrupted_run(dataset, tmp_path):
    # 2 episodes x (21 - window span 6) windows; SIGReg projections and predictor dropout 0.1 every step
    kill_and_resume([*WORLD_MODEL, *COMMON, f"--dataset.root={dataset}"], tmp_path, samples_per_epoch=30)


def test_policy_killed_and_resumed_equals_the_uninterrupted_run(dataset, tmp_path):
    kill_and_resume([*POLICY, *COMMON, f"--dataset.root={dataset}"], tmp_path, samples_per_epoch=42)


def test_training_rng_is_a_function_of_seed_and_step_and_leaves_the_global_rng_alone(tmp_path):
    from lerobot_psg.training_rng import TrainingRNG

    rng = TrainingRNG(seed=123)
    torch.manual_seed(0)
    before = torch.get_rng_state()
    with rng.fork(torch.device("cpu")):
        first = torch.rand(4)
    with rng.fork(torch.device("cpu")):
        second = torch.rand(4)
    assert torch.equal(torch.get_rng_state(), before) and rng.step == 2
    assert not torch.equal(first, second)
    rng.save(tmp_path)
    again = TrainingRNG.load(tmp_path)
    assert (again.seed, again.step) == (123, 2)
    with TrainingRNG(seed=123, step=1).fork(torch.device("cpu")):
        assert torch.equal(torch.rand(4), second)
    assert TrainingRNG.load(tmp_path / "elsewhere") is None
