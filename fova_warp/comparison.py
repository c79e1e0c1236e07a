"""The paper's Table 2 (its Matterport360 comparison) on the embedded synthetic benchmark: the
library behind `python -m fova_warp.compare` (methods, their configs, training and evaluating
them, the tables, merging parts).

Every method trains on the same data (the synthetic pinhole training set) for the same number of
steps with the same batch size, seed and canonical resolution, then is evaluated zero-shot on the
synthetic ERP test set, the Matterport360 stand-in (distances in metres, per image then
averaged). Rows: 360MVSNet-FCN, 360MVSNet-ResNet (both without ERA, as 360MVSNet trains),
360MVSNet-ResNet-ERA, ours on the cube and on the ERP without and with refinement (+R), and our
cascade. MODE is not re-implemented here (`fova_warp.rectify` prepares its inputs).
"Ours X" without +R is the coarse output of the model trained with refinement: the refinement
sees the coarse map detached, so (without gradient clipping) training it leaves the coarse branch
as it would be alone. Writes `compare.md` (one table per test set) and `compare.json` into
`<runs_dir>/compare-<time>/`, beside each method's run folder.

    python -m fova_warp.compare --budget-steps 3 --max-samples 2 --device cpu   # a smoke run
    python -m fova_warp.compare --device cuda                                   # the presets' budget
    python -m fova_warp.compare --merge runs/compare-A runs/compare-B           # one table of parts

A comparison too long for one session runs as parts (`--methods`, same budget and size), and
`--merge` joins their compare.json files into one table; it refuses parts trained differently.
SIGINT/SIGTERM stop the whole comparison with the running method checkpointed; the same command
with `--resume <its folder>` keeps the finished methods and continues the stopped one.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import yaml

from fova_warp import evaluation, training
from fova_warp.checkpoint import load_checkpoint
from fova_warp.run_config import RunConfig, compose, to_dict
from fova_warp.runtime import pick_device
from fova_warp.schema import ConfigError


@dataclass(frozen=True)
class Method:
    """A row group of the table: a preset (+ overrides), its rows as (label, predictor, group)."""

    preset: str
    overrides: tuple[str, ...]
    rows: tuple[tuple[str, str, int], ...]  # group: 0 baselines, 1 without refinement, 2 with


METHODS: dict[str, Method] = {
    "360mvsnet-fcn": Method("360mvsnet-no-era", ("model.mvsnet_features=fcn",), (("360MVSNet-FCN", "coarse", 0),)),
    "360mvsnet-resnet": Method("360mvsnet-no-era", (), (("360MVSNet-ResNet", "coarse", 0),)),
    "360mvsnet-resnet-era": Method("360mvsnet", (), (("360MVSNet-ResNet-ERA", "coarse", 0),)),
    "ours-cube": Method("small-cube", (), (("Ours Cube", "coarse", 1), ("Ours Cube+R", "refined", 2))),
    # the small run preset trains metric without refinement over [0.25, 20] m, coarser than it is
    # read; the comparison keeps the paper's model, distances in baseline units, hypotheses,
    # estimate and loss, and trains every method at the shared size
    "ours-erp": Method(
        "small",
        (
            "model.refine=true",
            "train.canonical_scale=1.0",
            "train.normalise_baseline=true",
            "model.d_min=0.1",
            "model.d_max=1000.0",
            "model.estimate=mean",
            "train.hypothesis_ce=0",
        ),
        (("Ours ERP", "coarse", 1), ("Ours ERP+R", "refined", 2)),
    ),
    "cascade-erp": Method("cascade", (), (("Ours Cascade ERP", "coarse", 1), ("Ours Cascade ERP+R", "refined", 2))),
    "cascade-cube": Method(
        "cascade-cube", (), (("Ours Cascade Cube", "coarse", 1), ("Ours Cascade Cube+R", "refined", 2))
    ),
}
DEFAULT_TESTS = ("synthetic:erp-test",)
DEFAULT_RUNS_DIR = "runs"
DEFAULT_METHODS = ("360mvsnet-fcn", "360mvsnet-resnet", "360mvsnet-resnet-era", "ours-cube", "ours-erp", "cascade-erp")
# Canonical sizes shared by every method: ERP (height, width) and cube face. "small" is the least
# the 360MVSNet pyramid allows (its 1/16 stage must keep 8 rows through the regulariser); the
# cube face keeps about the ERP's pixel count, as the paper's 6x256x256 against 384x1024.
# "medium" is the least at which the model learns to match the synthetic pinhole pairs (a 256x512
# ERP; bench/RESULTS.md), its cube face the ERP's angular resolution (90 degrees in 128 pixels).
SIZES = {"small": ((128, 256), 64), "medium": ((256, 512), 128), "paper": ((384, 1024), 256)}
COLUMNS = (("abs_rel", "AbsRel ↓", min), ("sq_rel", "SqRel ↓", min), ("rmse", "RMSE ↓", min))
COLUMNS += (("delta1", "δ1 ↑", max), ("delta2", "δ2 ↑", max), ("delta3", "δ3 ↑", max))


def method_config(
    name: str,
    *,
    size: str = "small",
    steps: int | None = None,
    device: str = "auto",
    tests: Sequence[str] = DEFAULT_TESTS,
    max_samples: int | None = None,
    runs_dir: str | Path = DEFAULT_RUNS_DIR,
    overrides: Sequence[str] = (),
) -> RunConfig:
    """The run config of one method: its preset at the shared size, budget and test sets."""
    if name not in METHODS:
        raise ConfigError(f"unknown method {name!r}; methods: {list(METHODS)}")
    if size not in SIZES:
        raise ConfigError(f"unknown size {size!r}; sizes: {sorted(SIZES)}")
    method = METHODS[name]
    (h, w), face = SIZES[size]
    is_cube = compose(method.preset).model.canonical == "cube"
    shared = [
        f"model.height={face if is_cube else h}",
        f"model.width={face if is_cube else w}",
        f"train.device={device}",
        "train.max_minutes=null",  # the budget is steps, the same for every method
        f"data.test=[{', '.join(tests)}]",
        f"eval.max_samples={'null' if max_samples is None else max_samples}",
        "eval.figures=0",
        f"runs_dir={runs_dir}",
    ]
    if steps is not None:
        shared += [f"train.steps={steps}", f"train.checkpoint_every={steps}"]
    cfg = compose(method.preset, overrides=[*method.overrides, *shared, *overrides])
    return replace(cfg, name=name)


def _plain(cfg: dict) -> dict:
    """A config dict as YAML/JSON give it back (tuples as lists), without the settings that say
    where things are (a comparison folder may have moved; each machine has its data cache)."""
    out = json.loads(json.dumps(cfg))
    out.pop("runs_dir", None)
    out.get("data", {}).pop("cache", None)
    return out


def _resumable(root: Path, configs: dict[str, RunConfig]) -> dict[str, dict]:
    """The finished results of an interrupted comparison, after checking that every method it
    started (finished or checkpointed) was started with the configs of this call."""
    if not root.is_dir():
        raise FileNotFoundError(f"--resume: {root} is not a comparison folder")
    done = json.loads((root / "compare.json").read_text()) if (root / "compare.json").is_file() else {}
    for name, cfg in configs.items():
        saved = None
        if name in done:
            saved = done[name]["config"]
        elif (root / name / "config.yaml").is_file():
            saved = yaml.safe_load((root / name / "config.yaml").read_text())
        if saved is not None and _plain(saved) != _plain(to_dict(cfg)):
            want, got = _plain(to_dict(cfg)), _plain(saved)
            keys = [f"{sec}.{k}" for sec in want if isinstance(want[sec], dict)
                    for k in want[sec] if got.get(sec, {}).get(k) != want[sec][k]]  # fmt: skip
            raise ConfigError(
                f"--resume: {name} in {root} was started with other settings ({', '.join(keys) or 'name'}); "
                "pass the options of the interrupted command"
            )
    return {m: r for m, r in done.items() if m in configs}


def run_compare(
    methods: Sequence[str] = DEFAULT_METHODS,
    *,
    progress: bool = True,
    resume: str | Path | None = None,
    **settings: Any,
) -> Path:
    """Train and evaluate each method (same data, budget, size); returns the comparison folder.

    `settings`: `method_config`'s keywords (size, steps, device, tests, max_samples, runs_dir,
    overrides), the same for every method.
    `resume`: an interrupted comparison's folder. Its finished methods are kept, a method stopped
    by SIGINT/SIGTERM continues from its checkpoint, the others start; every one must have been
    started with the settings given now (the same command), else a ConfigError says which.
    """
    if resume is not None:
        settings["runs_dir"] = Path(resume).parent  # the methods' runs live beside it, as when it started
    # every config is checked before the first training starts
    configs = {m: method_config(m, **settings) for m in methods}
    tests = settings.get("tests", DEFAULT_TESTS)
    runs_dir = settings.get("runs_dir", DEFAULT_RUNS_DIR)
    results: dict[str, dict] = {}
    if resume is None:
        root = Path(runs_dir) / f"compare-{time.strftime('%Y%m%d-%H%M%S')}"
    else:
        root = Path(resume)
        results = _resumable(root, configs)
    for name, cfg in configs.items():
        if name in results:
            print(f"== {name}: kept from {root / 'compare.json'}")
            continue
        last = root / name / "checkpoints" / "last.pt"
        again = resume is not None and last.is_file()
        print(f"== {name}: preset {METHODS[name].preset}, {cfg.train.steps} steps, era={cfg.train.era}"
              + (f", resumed from {last}" if again else ""))  # fmt: skip
        # a resumed method's time includes its earlier segments' training loops (its checkpoint counts them)
        before = float(load_checkpoint(last).get("train_seconds", 0.0)) if again else 0.0
        started = time.monotonic()
        final = training.train(cfg, root / name, resume=again, progress=progress)
        train_s = before + time.monotonic() - started
        model = evaluation.load_model_from(final, pick_device(cfg.train.device))
        dev = next(model.parameters()).device
        metrics = {
            spec: evaluation.evaluate_dataset(model, cfg, spec, dev, progress=progress)["summary"] for spec in tests
        }
        results[name] = {
            "preset": METHODS[name].preset,
            "config": to_dict(cfg),
            "parameters": sum(p.numel() for p in model.parameters()),
            "train_s": train_s,
            "metrics": metrics,
        }
        # Written after every method, so an interrupted comparison keeps what it measured.
        write_comparison(root, {m: results[m] for m in configs if m in results}, tests)
    print(f"comparison folder: {root}")
    return root


def comparison_rows(results: dict[str, dict], spec: str) -> list[tuple[str, dict[str, float]]]:
    """(label, metrics) in the paper's order: baselines, then without, then with refinement."""
    rows = []
    for order, name in enumerate(results):
        for label, predictor, group in METHODS[name].rows:
            rows.append((group, order, label, results[name]["metrics"][spec][predictor]))
    return [(label, m) for _, _, label, m in sorted(rows, key=lambda r: r[:2])]


def format_table(rows: list[tuple[str, dict[str, float]]], constant: tuple[float, dict] | None = None) -> str:
    """Markdown in the shape of the paper's Table 2; the best value of each column in bold."""
    lines = ["| Method | " + " | ".join(head for _, head, _ in COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    # the best of each column in bold, unless every row ties (nothing to single out)
    best = {key: pick(m[key] for _, m in rows) for key, _, pick in COLUMNS if len({m[key] for _, m in rows}) > 1}
    for label, m in rows:
        cells = [f"**{m[k]:.3f}**" if m[k] == best.get(k) else f"{m[k]:.3f}" for k, _, _ in COLUMNS]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if constant is not None:
        distance, m = constant
        lines.append(
            f"| *best constant ({distance:.2f} m)* | " + " | ".join(f"*{m[k]:.3f}*" for k, _, _ in COLUMNS) + " |"
        )
    return "\n".join(lines)


def write_comparison(root: Path, results: dict[str, dict], tests: Sequence[str]) -> None:
    """compare.json and compare.md (one table per test set) into `root`."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "compare.json").write_text(json.dumps(results, indent=2))
    first = next(iter(results.values()))["config"]
    steps, batch = first["train"]["steps"], first["train"]["batch_size"]
    sizes = sorted({(r["config"]["model"]["canonical"], r["config"]["model"]["height"], r["config"]["model"]["width"])
                    for r in results.values()})  # fmt: skip
    shapes = ", ".join(f"ERP {h}x{w}" if c == "erp" else f"cube 6x{w}x{w}" for c, h, w in sizes)
    text = [
        "# Comparison on the synthetic benchmark (the shape of the paper's Table 2)",
        "",
        f"Trained on `{first['data']['train']}` for {steps} steps at batch {batch} (seed {first['train']['seed']}; "
        f"ERA except 360MVSNet-FCN and -ResNet), canonical {shapes}; evaluated zero-shot, distances in metres, "
        "per image then averaged. +R: with the monocular refinement; without it, the coarse output of the same "
        "model.",
    ]
    for spec in tests:
        summary = next(iter(results.values()))["metrics"][spec]
        constant = (summary["constant_distance_m"], summary["constant"])
        text += ["", f"## {spec} ({summary['num_images']} images)", ""]
        text += [format_table(comparison_rows(results, spec), constant)]
    text += ["", "| method | preset | device | parameters | training time (s) |", "|---|---|---|---|---|"]
    text += [
        f"| {n} | {r['preset']} | {r['config']['train']['device']} | {r['parameters'] / 1e6:.2f} M "
        f"| {r['train_s']:.0f} |"
        for n, r in results.items()
    ]
    (root / "compare.md").write_text("\n".join(text) + "\n")


# What every merged row must share with the others for them to stand in one table (the methods'
# own presets differ, so only the shared settings are compared); the test sets' image counts and
# constants are compared too, as the table's constant row comes from one of them.
_SHARED_KEYS = (
    ("train", "steps"),
    ("train", "batch_size"),
    ("train", "seed"),
    ("data", "train"),
    ("data", "test"),
    ("data", "num_views"),
    ("data", "train_size"),
    ("data", "test_size"),
    ("eval", "max_samples"),
)


def _size_name(model: dict) -> str:
    """The SIZES key of a method's canonical size (ERP height x width, or cube face)."""
    for name, ((h, w), face) in SIZES.items():
        if model["canonical"] == "cube":
            if model["width"] == face:
                return name
        elif (model["height"], model["width"]) == (h, w):
            return name
    return f"{model['canonical']} {model['height']}x{model['width']} (not a --size)"


def _signature(result: dict) -> dict[str, object]:
    cfg = result["config"]
    sig: dict[str, object] = {f"{a}.{b}": cfg[a][b] for a, b in _SHARED_KEYS}
    sig["size"] = _size_name(cfg["model"])
    for spec, summary in result["metrics"].items():
        sig[f"{spec} images"] = summary["num_images"]
        sig[f"{spec} constant"] = summary["constant_distance_m"]
    return sig


def merge_comparisons(parts: Sequence[str | Path], runs_dir: str | Path = DEFAULT_RUNS_DIR) -> Path:
    """Join the compare.json of several comparison parts (folders or files) into a new folder.

    Every row must have been trained and evaluated alike (`--budget-steps`, `--size`, data and
    test sets); a later part's run of a method replaces an earlier one.
    """
    results: dict[str, dict] = {}
    first: tuple[str, str, dict[str, object]] | None = None  # (method, file, signature)
    for part in parts:
        path = Path(part)
        path = path / "compare.json" if path.is_dir() else path
        if not path.is_file():
            raise FileNotFoundError(f"--merge: {part}: no compare.json there")
        try:
            loaded = json.loads(path.read_text())
            for name, result in loaded.items():
                if name not in METHODS:
                    raise ConfigError(f"--merge: {path} holds unknown method {name!r}; methods: {list(METHODS)}")
                sig = _signature(result)
                if first is None:
                    first = (name, str(path), sig)
                diff = [f"{k}: {v!r} vs {first[2].get(k)!r}" for k, v in sig.items() if first[2].get(k) != v]
                if diff or sig.keys() != first[2].keys():
                    raise ConfigError(
                        f"--merge: {name} in {path} was not trained or evaluated like {first[0]} in {first[1]}: "
                        + ("; ".join(diff) or "other test sets")
                    )
                results[name] = result
        except json.JSONDecodeError as exc:
            raise ConfigError(f"--merge: {path} is not valid JSON ({exc})") from None
        except (KeyError, TypeError, AttributeError) as exc:
            raise ConfigError(f"--merge: {path} is not a compare.json ({type(exc).__name__}: {exc})") from None
    if not results:
        raise ConfigError("--merge: the parts hold no results")
    tests = list(next(iter(results.values()))["metrics"])
    ordered = {m: results[m] for m in METHODS if m in results}
    root = Path(runs_dir) / f"compare-{time.strftime('%Y%m%d-%H%M%S')}-merged"
    write_comparison(root, ordered, tests)
    return root
