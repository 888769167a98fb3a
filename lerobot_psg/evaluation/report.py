"""Paper-style tables (markdown, 'linear / MLP' cells) and matplotlib figures, written beside a JSON of results."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def _fmt(v: float, digits: int = 2) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def probe_tables(results: dict, metric: str = "r") -> str:
    """One table per probe kind: rows = encoders, columns = targets, cells = 'linear / MLP'."""
    out = []
    titles = {"single": "Single-latent probes z_t -> target", "pair": "Pairwise probes (z_t, z_{t+s}) -> target"}
    for kind in ("single", "pair"):
        block = results.get(kind) or {}
        if not block:
            continue
        names = list(block)
        encoders = list(next(iter(block.values())))
        rows = [[enc] + [f"{_fmt(block[n][enc]['linear'][metric])} / {_fmt(block[n][enc]['mlp'][metric])}"
                         for n in names] for enc in encoders]
        label = "Pearson r" if metric == "r" else "R^2"
        out.append(f"**{titles[kind]}** ({label}, linear / MLP, held-out episodes)\n\n"
                   + markdown_table(["Encoder", *names], rows))
    return "\n\n".join(out)


def write_json(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def _plt():
    import matplotlib

    matplotlib.use("Agg")  # headless: the figures go to files
    import matplotlib.pyplot as plt

    return plt


def probe_bar_chart(results: dict, path: Path) -> None:
    plt = _plt()
    panels = [(kind, probe) for kind in ("single", "pair") if results.get(kind) for probe in ("linear", "mlp")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.6), squeeze=False)
    for ax, (kind, probe) in zip(axes[0], panels):
        block = results[kind]
        names = list(block)
        encoders = list(next(iter(block.values())))
        width = 0.8 / len(encoders)
        for k, enc in enumerate(encoders):
            vals = [block[n][enc][probe]["r"] for n in names]
            ax.bar(np.arange(len(names)) + k * width, np.nan_to_num(vals), width, label=enc)
        ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2, names, rotation=30, ha="right")
        ax.set_ylim(min(0.0, ax.get_ylim()[0]), 1.0)
        ax.set_title(f"{kind} / {probe}")
        ax.set_ylabel("Pearson r (test episodes)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def line_plot(series: dict[str, tuple[list, list, list | None]], xlabel: str, ylabel: str, path: Path,
              title: str = "", logy: bool = False, floor: tuple[str, float] | None = None) -> None:
    """series[label] = (x, mean, std or None); std is drawn as a band; `floor` = (label, y) a dashed reference."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for label, (x, y, s) in series.items():
        x, y = np.asarray(x, float), np.asarray(y, float)
        ax.plot(x, y, marker="o", label=label)
        if s is not None:
            s = np.asarray(s, float)
            ax.fill_between(x, y - s, y + s, alpha=0.2)
    if floor is not None:
        ax.axhline(floor[1], color="gray", linestyle="--", label=floor[0])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if logy:
        ax.set_yscale("log")
    if title:
        ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
