"""Probe targets: named groups of (dataset key, indices), single-latent (from z_t) or pairwise (from z_t, z_{t+s}).

Spec strings, as the CLI takes them, separated by ';':
  ``Name=key``            every dimension of `key`
  ``Name=key[0:7]``       a slice;  ``Name=key[0,3,5]`` a list of indices
  ``Name=d:key[...]``     pairwise only: the change key[t+s] - key[t] instead of the values key[t..t+s-1]
  ``Name=cs2:key[...]``   angles (radians) read as cos and sin of m times each, here m = 2: an angle whose image
                          repeats every 1/m of a turn (a two-finger gripper after half a turn) is readable only so
Named defaults for the recorded sim datasets come from `lerobot_psg.sim.features` (PROBE_TARGETS/PAIR_TARGETS).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from lerobot_psg.evaluation.dataset import FrameTable

NON_TARGET_KEYS = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


@dataclass(frozen=True)
class Target:
    name: str
    key: str
    indices: tuple[int, ...] | None = None  # None: all dimensions
    delta: bool = False  # pairwise: key[t+s] - key[t]
    # > 0: the selected columns are angles, read as [cos(m a), sin(m a)] (an image that repeats every 1/m turn)
    angle_multiple: int = 0

    def values(self, table: FrameTable) -> np.ndarray:
        col = table.column(self.key)
        if self.indices is not None:
            bad = [i for i in self.indices if not 0 <= i < col.shape[1]]
            if bad:
                raise IndexError(f"target {self.name!r}: indices {bad} out of range for {self.key!r} of size "
                                 f"{col.shape[1]} (valid 0..{col.shape[1] - 1})")
            col = col[:, list(self.indices)]
        if self.angle_multiple:
            a = self.angle_multiple * col.astype(np.float64)
            col = np.concatenate([np.cos(a), np.sin(a)], axis=1).astype(np.float32)
        return col


_SPEC = re.compile(r"^\s*([^=]+?)\s*=\s*(d:|cs(\d+):)?\s*([^\[\]\s]+)\s*(?:\[([^\]]*)\])?\s*$")


def parse_targets(spec: str) -> list[Target]:
    out = []
    for part in filter(None, (p.strip() for p in spec.split(";"))):
        m = _SPEC.match(part)
        if not m:
            raise ValueError(f"cannot parse probe target {part!r}; expected 'Name=key', 'Name=key[0:7]', "
                             "'Name=key[0,2]', 'Name=cs2:key[...]' (cos/sin of 2x an angle) or (pairwise) "
                             "'Name=d:key[...]'")
        name, prefix, multiple, key, idx = m.groups()
        if multiple is not None and int(multiple) < 1:
            raise ValueError(f"bad angle multiple in {part!r}: use cs1:, cs2:, ... (cos/sin of m times the angle)")
        out.append(Target(name, key, _parse_indices(idx, part), prefix == "d:", int(multiple or 0)))
    return out


def _parse_indices(idx: str | None, part: str) -> tuple[int, ...] | None:
    if idx is None or not idx.strip():
        return None
    try:
        if ":" in idx:
            lo, hi = (int(v) if v.strip() else None for v in idx.split(":"))
            if lo is None or hi is None:
                raise ValueError
            return tuple(range(lo, hi))
        return tuple(int(v) for v in idx.split(","))
    except ValueError as e:
        raise ValueError(f"bad indices [{idx}] in {part!r}: use [lo:hi] or [i,j,k]") from e


def _from_sim_table(table: dict) -> list[Target]:
    """Targets from a features.py table: name -> (key, indices) or (key, indices, angle multiple)."""
    return [Target(name, entry[0], None if entry[1] is None else tuple(int(i) for i in entry[1]),
                   angle_multiple=entry[2] if len(entry) > 2 else 0) for name, entry in table.items()]


OPTIONAL_TARGET_KEY = "observation.environment_state"  # LeRobot's OBS_ENV_STATE


def sim_target_sets() -> tuple[dict, dict]:
    """PROBE_TARGETS / PAIR_TARGETS of the recorded envs, or empty dicts while `lerobot_psg.sim.features` is absent."""
    try:
        from lerobot_psg.sim import features
    except ImportError:
        return {}, {}
    return getattr(features, "PROBE_TARGETS", {}), getattr(features, "PAIR_TARGETS", {})


def detect_env(table: FrameTable, repo_id: str) -> str | None:
    """The recorded env whose named probe targets fit this dataset (None: use the generic ones)."""
    from lerobot_psg.recording_meta import recorded_env

    single, _ = sim_target_sets()
    return recorded_env(table.root, repo_id, single)


def generic_targets(table: FrameTable) -> tuple[list[Target], list[Target]]:
    """For any dataset: every numeric observation key from z_t; the action (and state change) from pairs."""
    keys = [k for k in table.numeric_keys() if k not in NON_TARGET_KEYS and k != "action"]
    single = [Target(k.removeprefix("observation."), k) for k in keys]
    pair = [Target("Action", "action")] if "action" in table.features else []
    if "observation.state" in table.features:
        pair.append(Target("StateChange", "observation.state", None, delta=True))
    return single, pair


def resolve_targets(table: FrameTable, repo_id: str, probe_set: str, single_spec: str | None,
                    pair_spec: str | None) -> tuple[list[Target], list[Target], str]:
    """Targets to probe and the name of the set they came from. Explicit specs override the named defaults."""
    sim_single, sim_pair = sim_target_sets()
    if probe_set == "auto":
        env = detect_env(table, repo_id)
        probe_set = env or "generic"
    if probe_set == "generic":
        single, pair = generic_targets(table)
    elif probe_set in sim_single:
        single, pair = _from_sim_table(sim_single[probe_set]), _from_sim_table(sim_pair.get(probe_set, {}))
        # The object pose is recorded only on request (lerobot-psg-record --env_state): without it, skip its target.
        single = [t for t in single if t.key in table.features or t.key != OPTIONAL_TARGET_KEY]
    else:
        known = ["auto", "generic", *sorted(sim_single)]
        raise ValueError(f"unknown probe_set {probe_set!r}; choose one of {known}")
    if single_spec is not None:
        single = parse_targets(single_spec)
    if pair_spec is not None:
        pair = parse_targets(pair_spec)
    for t in [*single, *pair]:
        if t.key not in table.features:
            raise KeyError(f"probe target {t.name!r} needs key {t.key!r}, which dataset {table.root} lacks. "
                           f"Numeric keys it has: {table.numeric_keys()}. Set --single / --pair to keys that exist.")
    return single, pair, probe_set


def pair_positions(episode: np.ndarray, stride: int) -> np.ndarray:
    """Positions t whose partner t+stride lies in the same episode (frames are in episode order)."""
    if stride < 1:
        raise ValueError(f"pair stride must be >= 1, got {stride}")
    t = np.arange(len(episode) - stride)
    return t[episode[t] == episode[t + stride]]


def pair_target_values(target: Target, table: FrameTable, positions: np.ndarray, stride: int) -> np.ndarray:
    v = target.values(table)
    if target.delta:
        return v[positions + stride] - v[positions]
    # The values over the s steps the pair spans (for the action: the chunk that drives z_t to z_{t+s}).
    return np.concatenate([v[positions + k] for k in range(stride)], axis=1)
