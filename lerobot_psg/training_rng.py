"""The policies' training randomness as a pure function of (seed, step), saved with every checkpoint, so a run resumed
with `lerobot-train --resume=true` draws the random numbers the uninterrupted run would have drawn.

Why the plugin needs it: on resume LeRobot 0.6.1 restores the global RNGs from the checkpoint
(lerobot/common/train_utils.py, load_training_state -> load_rng_state) and only then builds the DataLoader, whose
iterator draws its base seed from the global torch RNG when it is created (torch.utils.data's
_BaseDataLoaderIter.__init__). The uninterrupted run drew that seed at its first step and at each epoch start; the
resumed run draws it again at the resumed step. From there on every SIGReg projection and dropout mask would differ
from the uninterrupted run's (measured: psg_world_model's sigreg term differs from the first resumed step).

So each training-mode forward of psg_world_model and psg_jepa runs under `torch.random.fork_rng`, seeded with
SeedSequence([seed, step]) (as LeRobot's EpisodeAwareSampler derives each epoch's order from (seed, epoch)); the global
RNG comes out of the forward exactly as it went in. `seed` is drawn from the global torch RNG when the policy is built
(so lerobot-train's --seed decides it), `step` counts training-mode forwards; `save_pretrained` writes both next to
model.safetensors (psg_train_rng.json) and `from_pretrained` reads them back from a local checkpoint directory.
Eval-mode forwards (lerobot-train's held-out eval) draw from the global RNG as before and do not count.
"""

from __future__ import annotations

import json
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np
import torch

RNG_FILE = "psg_train_rng.json"


class TrainingRNG:
    def __init__(self, seed: int | None = None, step: int = 0):
        self.seed = int(torch.randint(2**62, ()).item()) if seed is None else int(seed)
        self.step = int(step)

    def step_seed(self, step: int) -> int:
        return int(np.random.SeedSequence([self.seed, step]).generate_state(1, dtype=np.uint64)[0])

    @contextmanager
    def fork(self, device: torch.device):
        """The next step's randomness on the CPU and on `device`; the global RNG states are restored at exit."""
        seed = self.step_seed(self.step)
        self.step += 1
        if device.type in ("cpu", "meta"):
            with torch.random.fork_rng(devices=[]):
                torch.default_generator.manual_seed(seed)
                yield
            return
        module = torch.get_device_module(device.type)
        index = device.index if device.index is not None else module.current_device()
        with torch.random.fork_rng(devices=[index], device_type=device.type):
            torch.default_generator.manual_seed(seed)
            generators = getattr(module, "default_generators", None)
            if generators is not None:
                generators[index].manual_seed(seed)
            else:  # single-device backends (mps)
                module.manual_seed(seed)
            yield

    def save(self, directory: Path) -> None:
        (Path(directory) / RNG_FILE).write_text(json.dumps({"seed": self.seed, "step": self.step}) + "\n")

    @classmethod
    def load(cls, directory) -> TrainingRNG | None:
        """The state saved in a local checkpoint directory; None for a Hub id or a checkpoint written without it."""
        path = Path(str(directory)) / RNG_FILE
        if not path.is_file():
            return None
        state = json.loads(path.read_text())
        return cls(seed=state["seed"], step=state["step"])


class TrainingRNGMixin:
    """For a PreTrainedPolicy that sets `self.training_rng = TrainingRNG()` in __init__ (after building its modules, so
    the weights' initialization is untouched) and runs its forward under `self.training_randomness()`."""

    training_rng: TrainingRNG

    def training_randomness(self):
        if not self.training:
            return nullcontext()
        return self.training_rng.fork(next(self.parameters()).device)

    def _save_pretrained(self, save_directory: Path, state_dict=None) -> None:
        super()._save_pretrained(save_directory, state_dict=state_dict)
        self.training_rng.save(save_directory)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs):
        policy = super().from_pretrained(pretrained_name_or_path, **kwargs)
        saved = TrainingRNG.load(pretrained_name_or_path)
        if saved is not None:
            policy.training_rng = saved
        return policy
