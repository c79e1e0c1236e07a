"""The evaluation library behind `python -m fova_warp.evaluate` and the end of a training run:
the paper's metrics of a model on a dataset (`evaluate_dataset`), the report files, a finished
run's evaluation (`evaluate_run`) and checkpoint loading onto a device (`load_model_from`).

Predictions are made in the canonical representation without ERA, warped back to the reference
camera at its full resolution and rescaled by the baseline, then compared with the dataset's
ground-truth distance: AbsRel, SqRel, RMSE, log-RMSE, delta < 1.25^k, per image then averaged,
for the coarse and refined outputs, beside the best constant-distance predictor of the same set.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from fova_warp.checkpoint import load_checkpoint
from fova_warp.data.registry import open_dataset
from fova_warp.data.sample import collate_samples
from fova_warp.figures import learning_curve_table, write_learning_curve, write_sample_figures
from fova_warp.metrics import METRIC_KEYS, depth_metrics
from fova_warp.models import FovaDepth, load_model
from fova_warp.pipeline import full_size_prediction, model_normalises, predict_reference
from fova_warp.release import is_release_checkpoint, load_release_checkpoint
from fova_warp.run_config import RunConfig
from fova_warp.runtime import pick_device


def best_constant(gts: list[np.ndarray], candidates: int = 400) -> float:
    """The constant distance with the lowest AbsRel averaged over images (a grid search in log space)."""
    values = np.concatenate(gts) if gts else np.empty(0)
    if values.size == 0:
        raise ValueError("the test set has no valid ground-truth distance to choose a constant from")
    grid = np.geomspace(max(values.min(), 1e-3), values.max(), candidates)
    score = np.zeros_like(grid)
    for gt in gts:
        score += (np.abs(gt[None, :] - grid[:, None]) / gt[None, :]).mean(axis=1)
    return float(grid[np.argmin(score)])


def _mean(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.nanmean([r[k] for r in rows])) for k in METRIC_KEYS}


@torch.no_grad()
def evaluate_dataset(
    model: FovaDepth,
    cfg: RunConfig,
    spec: str,
    device: torch.device,
    *,
    progress: bool = True,
) -> dict:
    """Metrics of `model` on dataset `spec`; returns summary, per-image rows and figure material.

    The summary's "refined" holds the model's final prediction and "coarse" the soft-argmin's;
    without the refinement network (`"refinement": False`) they are the same prediction, and the
    table reports it once.

    The prediction is `pipeline.predict_reference`'s (the model's own canonical size and
    normalisation: a release file's table, else the checkpoint's `train.normalise_baseline`;
    `cfg.train.normalise_baseline` only for a model that carries neither).
    """
    carries = hasattr(model, "normalise_baseline") or hasattr(model, "release")
    normalise = model_normalises(model) if carries else cfg.train.normalise_baseline
    model.eval()
    dataset = open_dataset(spec, cfg.data, split="test")
    count = len(dataset) if cfg.eval.max_samples is None else min(len(dataset), cfg.eval.max_samples)
    rows, gts, gt_maps, figures = [], [], [], []
    refinement = True
    for i in tqdm(range(count), desc=f"eval {spec}", unit="sample", disable=not progress):
        batch = collate_samples([dataset[i]])
        if batch.distances is None:
            raise ValueError(f"dataset {spec!r} sample {batch.names[0]!r} has no ground-truth distance")
        pred = predict_reference(model, batch, device=device, normalise=normalise)
        canon, out, camera = pred["canon"], pred["out"], pred["camera"]
        coarse, refined = pred["coarse"].cpu(), pred["refined"].cpu()
        if out["refined"] is None:
            refinement = False  # the model's one prediction is the coarse one, upsampled
            out = {**out, "refined": full_size_prediction(out)}  # figures draw the full-size map
        gt = batch.distances[:, 0].float()
        gt_maps.append(gt)
        row = {"name": batch.names[0]}
        for key, value in depth_metrics(refined, gt, clamp=cfg.eval.clamp).items():
            row[key] = float(value)
        for key, value in depth_metrics(coarse, gt, clamp=cfg.eval.clamp).items():
            row[f"{key}_coarse"] = float(value)
        rows.append(row)
        valid = torch.isfinite(gt) & (gt > 0)
        g = gt[valid].double().numpy()
        if cfg.eval.clamp is not None:
            g = np.clip(g, *cfg.eval.clamp)
        if g.size > 20000:  # the constant's search needs a fair sample, not every pixel
            g = g[np.random.default_rng(i).choice(g.size, 20000, replace=False)]
        gts.append(g)
        if len(figures) < cfg.eval.figures:
            figures.append({"batch": batch, "canon": canon, "out": out, "refined": refined, "camera": camera})
    constant = best_constant(gts)
    const_rows = []
    for gt in gt_maps:
        metrics = depth_metrics(torch.full_like(gt, constant), gt, clamp=cfg.eval.clamp)
        const_rows.append({k: float(v) for k, v in metrics.items()})
    summary = {
        "refined": _mean(rows),
        "coarse": _mean([{k: r[f"{k}_coarse"] for k in METRIC_KEYS} for r in rows]),
        "refinement": refinement,
        "constant": _mean(const_rows),
        "constant_distance_m": constant,
        "num_images": count,
    }
    return {"summary": summary, "rows": rows, "figures": figures}


@torch.no_grad()
def heldout_abs_rel(
    model: torch.nn.Module,
    dataset: torch.utils.data.Dataset,
    count: int,
    *,
    normalise: bool,
    clamp: tuple[float, float] | None = None,
) -> float:
    """Mean AbsRel of `model`'s final prediction over the first `count` samples of `dataset`, as
    `evaluate_dataset` measures it (the learning curve's held-out point). The model is left in
    eval mode; training steps set their own."""
    device = next(model.parameters()).device
    model.eval()
    values = []
    for i in range(min(count, len(dataset))):
        batch = collate_samples([dataset[i]])
        pred = predict_reference(model, batch, device=device, normalise=normalise)
        gt = batch.distances[:, 0].float()
        values.append(float(depth_metrics(pred["refined"].cpu(), gt, clamp=clamp)["abs_rel"]))
    return float(np.nanmean(values)) if values else float("nan")


def format_table(results: dict[str, dict]) -> str:
    """Markdown table: one row per (dataset, predictor): refined and coarse, or one model row for
    a model without the refinement network, then the best constant."""
    head = "| dataset | predictor | " + " | ".join(METRIC_KEYS) + " |"
    lines = [head, "|" + "---|" * (len(METRIC_KEYS) + 2)]
    for spec, summary in results.items():
        rows = {"refined": "refined", "coarse": "coarse"} if summary.get("refinement", True) else {"refined": "model"}
        rows["constant"] = f"constant ({summary['constant_distance_m']:.2f} m)"
        for predictor, label in rows.items():
            vals = " | ".join(f"{summary[predictor][k]:.3f}" for k in METRIC_KEYS)
            lines.append(f"| {spec} | {label} | {vals} |")
    return "\n".join(lines)


_HIGHER_BETTER = ("delta1", "delta2", "delta3")
_LABELS = {"abs_rel": "AbsRel", "sq_rel": "SqRel", "rmse": "RMSE", "log_rmse": "log-RMSE"}


def _leads(a: dict, b: dict) -> str:
    """The metrics on which predictor `a` is better than `b`, by name."""
    keys = [k for k in METRIC_KEYS if (a[k] > b[k] if k in _HIGHER_BETTER else a[k] < b[k])]
    return ", ".join(_LABELS.get(k, k) for k in keys) or "no metric"


def constant_verdicts(results: dict[str, dict]) -> list[str]:
    """A line for each test set where the refined prediction does not beat the best constant
    distance on AbsRel, naming the metrics on which each leads. The constant is an oracle chosen
    on the set's own ground truth to minimise AbsRel, so a short run often trails it there while
    leading on others; a reader of the table alone could miss either."""
    lines = []
    for spec, summary in results.items():
        model, constant = summary["refined"], summary["constant"]
        if model["abs_rel"] < constant["abs_rel"]:
            continue
        lines.append(
            f"note: on {spec} the model's AbsRel ({model['abs_rel']:.3f}) does not beat the best constant "
            f"distance's ({constant['abs_rel']:.3f}), an oracle: the one distance minimising this set's "
            f"AbsRel. The model leads on {_leads(model, constant)}; the constant on {_leads(constant, model)}. "
            "More training helps: python -m fova_warp.train --set train.max_minutes=30 (or train.steps "
            "with train.max_minutes=null)."
        )
    return lines


def format_results(results: dict[str, dict]) -> str:
    """The metrics table, then each `constant_verdicts` note as its own Markdown quote: what the
    report holds and the commands print."""
    return "\n\n".join([format_table(results), *(f"> {line}" for line in constant_verdicts(results))])


def write_results(results: dict[str, dict], out_dir: Path, title: str, curve: dict | None = None) -> None:
    """metrics.json, per-image CSVs, report.md and figure PNGs into `out_dir`; with a training
    run's `curve` (its checkpoint's), the learning curve's picture and table too."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries = {spec: r["summary"] for spec, r in results.items()}
    (out_dir / "metrics.json").write_text(json.dumps(summaries, indent=2))
    figure_paths = []
    for spec, r in results.items():
        safe = spec.replace(":", "_").replace("/", "_")
        with open(out_dir / f"per_image_{safe}.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(r["rows"][0]))
            writer.writeheader()
            writer.writerows(r["rows"])
        for k, fig in enumerate(r["figures"]):
            figure_paths += write_sample_figures(fig, out_dir / "figures", f"{safe}_{k}")
    report = [f"# {title}", "", "Zero-shot metrics (distance along the ray, metres; per image, then mean):", ""]
    report += [format_results(summaries), ""]
    if curve and (curve.get("loss") or curve.get("heldout")):
        picture = write_learning_curve(curve, out_dir / "figures" / "learning_curve.png")
        report += ["## Learning curve", "", f"![learning curve](figures/{picture.name})", ""]
        report += [learning_curve_table(curve), ""]
    report += [f"![{p.stem}](figures/{p.name})" for p in figure_paths]
    (out_dir / "report.md").write_text("\n".join(report) + "\n")


def evaluate_checkpoint(cfg: RunConfig, checkpoint: str | Path, specs: list[str] | tuple[str, ...]) -> dict:
    """The model of `checkpoint` on `cfg.train.device`, evaluated on every dataset of `specs`."""
    model = load_model_from(checkpoint, pick_device(cfg.train.device))
    device = next(model.parameters()).device
    return {spec: evaluate_dataset(model, cfg, spec, device) for spec in specs}


def evaluate_run(cfg: RunConfig, checkpoint: Path, run_dir: Path) -> dict:
    """Evaluate a finished training run on its configured test sets and write the report."""
    results = evaluate_checkpoint(cfg, checkpoint, cfg.data.test)
    write_results(results, run_dir, f"Run {run_dir.name}", load_checkpoint(checkpoint).get("curve"))
    print(format_results({s: r["summary"] for s, r in results.items()}))
    return results


def load_model_from(
    checkpoint: str | Path, device: torch.device, *, canonical_size: tuple[int, int] | None = None
) -> FovaDepth:
    """The model of a checkpoint (ours: a file or run folder; or an authors' release .ckpt), on
    `device`, in eval mode, carrying how it was trained for `pipeline.predict_reference`.

    canonical_size: `(height, width)` of the canonical representation to run at (for the cube
        `(face, face)`); None keeps the checkpoint's (a release file: its table's).
    Ours get `model.normalise_baseline` from the run's `train.normalise_baseline`; a release
    file's model has `model.release` (its key set and whether it normalises).
    """
    height, width = canonical_size if canonical_size is not None else (None, None)
    if is_release_checkpoint(checkpoint):
        return load_release_checkpoint(checkpoint, height=height, width=width).to(device).eval()
    state = load_checkpoint(checkpoint)
    if canonical_size is not None and "model_config" in state:
        state = {**state, "model_config": {**state["model_config"], "height": height, "width": width}}
    model = load_model(state, source=checkpoint)
    run = state.get("run_config")
    model.normalise_baseline = bool(run["train"].get("normalise_baseline", True)) if run else True
    return model.to(device).eval()
