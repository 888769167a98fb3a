"""A resumed lerobot-train keeps the data order of the uninterrupted run past its first epoch.

lerobot-train resumes the data order by positioning LeRobot's EpisodeAwareSampler (`load_state_dict`: the epoch and
the offset into it), and the sampler counts epochs itself from there (`__iter__` advances it). But accelerate's
DataLoaderShard calls `sampler.set_epoch(self.iteration)` at the start of every pass over the data, with its own pass
counter, which starts at 0 in the resumed process: after a resume in epoch E >= 1, the rest of that epoch is drawn
from epoch 0's permutation and every later epoch from E epochs too early (LeRobot 0.6.1 with accelerate; measured
in tests/test_resume.py: killed in epoch 1, the loss differs from the first resumed step). In an uninterrupted run
accelerate's counter equals the sampler's own at every call, so ignoring the call changes nothing there. LeRobot
itself never calls `set_epoch`; its docstring says the training loop drives the epoch through `__iter__` alone.
"""

from __future__ import annotations


def install() -> None:
    from lerobot.datasets.sampler import EpisodeAwareSampler

    if getattr(EpisodeAwareSampler.set_epoch, "_psg_keeps_own_epoch", False):
        return

    def set_epoch(self, epoch: int) -> None:  # accelerate's pass counter; the sampler keeps its own (see above)
        return None

    set_epoch._psg_keeps_own_epoch = True
    EpisodeAwareSampler.set_epoch = set_epoch
