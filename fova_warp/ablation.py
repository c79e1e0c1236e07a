"""The paper's ablations, the library behind `python -m fova_warp.train --ablation
era|cube_padding|sampling --seeds 0 1`.

Trains the same config with the switch on and off, on the same data and budget, for each seed,
evaluates every run zero-shot on the configured test sets, and writes `ablation-<switch>.md`
and `.json` (means and per-seed values) under `runs_dir`. With `train.max_minutes` the first run
fits its step count to the time budget; every later run then trains exactly that many steps, so
the variants share one budget in steps whatever the machine's load.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from fova_warp import evaluation, training
from fova_warp.checkpoint import load_checkpoint
from fova_warp.run_config import RunConfig
from fova_warp.runtime import pick_device

SWITCHES = {
    # name: (label on, label off, config transform for "off")
    "era": ("with ERA", "without ERA", lambda c: replace(c, train=replace(c.train, era=False))),
    "cube_padding": (
        "cube padding",
        "zero padding per face",
        lambda c: replace(c, model=replace(c.model, cube_padding=False)),
    ),
    "sampling": (
        "reciprocal tangent",
        "inverse distance",
        lambda c: replace(c, model=replace(c.model, sampling="inverse")),
    ),
}


def run_ablation(cfg: RunConfig, switch: str, seeds: list[int]) -> dict:
    """Train and evaluate `cfg` with `switch` on and off for every seed; returns the summary."""
    if switch not in SWITCHES:
        raise ValueError(f"switch must be one of {sorted(SWITCHES)}, got {switch!r}")
    if switch == "cube_padding" and cfg.model.canonical != "cube":
        raise ValueError("the cube_padding ablation needs a cube model (e.g. --preset small-cube)")
    label_on, label_off, turn_off = SWITCHES[switch]
    stamp = time.strftime("%Y%m%d-%H%M%S")
    root = Path(cfg.runs_dir) / f"ablation-{switch}-{stamp}"
    results: dict[str, dict[str, list[dict]]] = {label_on: {}, label_off: {}}
    for seed in seeds:
        for label in (label_on, label_off):
            variant = cfg if label == label_on else turn_off(cfg)  # cfg may have just taken its steps
            variant = replace(variant, train=replace(variant.train, seed=seed))
            run_dir = root / f"{label.replace(' ', '_')}-seed{seed}"
            final = training.train(variant, run_dir)
            if cfg.train.max_minutes is not None:  # the first run's fitted steps become the budget
                steps = int(load_checkpoint(final)["step"])
                cfg = replace(cfg, train=replace(cfg.train, steps=steps, max_minutes=None))
                print(f"ablation budget: {steps} steps for every run (fitted to train.max_minutes by the first)")
            model = evaluation.load_model_from(final, pick_device(variant.train.device))
            device = next(model.parameters()).device
            for spec in variant.data.test:
                summary = evaluation.evaluate_dataset(model, variant, spec, device)["summary"]
                results[label].setdefault(spec, []).append(summary["refined"])
    table = _table(results, seeds)
    (root / f"ablation-{switch}.md").write_text(f"# Ablation: {switch}, seeds {seeds}\n\n{table}\n")
    (root / f"ablation-{switch}.json").write_text(json.dumps(results, indent=2))
    print(table)
    print(f"ablation folder: {root}")
    return results


def _table(results: dict[str, dict[str, list[dict]]], seeds: list[int]) -> str:
    keys = ("abs_rel", "sq_rel", "rmse", "delta1")
    lines = ["| dataset | variant | " + " | ".join(f"{k} (mean ± sd)" for k in keys) + " |"]
    lines.append("|" + "---|" * (len(keys) + 2))
    for label, per_set in results.items():
        for spec, rows in per_set.items():
            cells = []
            for k in keys:
                vals = np.array([r[k] for r in rows])
                cells.append(f"{vals.mean():.3f} ± {vals.std():.3f}")
            lines.append(f"| {spec} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines[:2] + sorted(lines[2:], key=lambda s: s.split("|")[1]))
