"""The GPU benchmark scripts in their CPU smoke mode (`--device cpu --tiny`: tiny shapes, wall-clock
timing, no CUDA-only parts, no torch.compile), run as a user runs them, so that a short GPU lease
does not find a broken script. Run by subprocess: nothing here imports bench/."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, out: Path, *args: str) -> str:
    env = {**os.environ, "OUT": str(out), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "bench" / script), *args, "--device", "cpu", "--tiny"]
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]
    assert "Traceback" not in run.stderr, run.stderr[-4000:]
    head = run.stdout.splitlines()[:2]
    assert head[0].startswith("date ") and "card cpu" in head[0], head
    assert all(f"{k} " in head[1] for k in ("torch", "warp", "cuda", "commit")), head
    return run.stdout


@pytest.mark.slow
def test_gpu_sweep_user_layout_runs_in_its_cpu_smoke_mode(tmp_path):
    stdout = _run("gpu_sweep.py", tmp_path, "--user-layout")
    assert "exactness float32 within 1e-5: PASS" in stdout
    assert "float16 vs naive64" in stdout and "float32 vs generic64" in stdout
    table = [line for line in stdout.splitlines() if line.startswith("| ERP 8x16 ")]
    assert len(table) == 4, stdout[-3000:]
    result = json.loads((tmp_path / "gpu_sweep_user_layout.json").read_text())
    assert result["exact_float32"] and result["card"].startswith("cpu")
    assert [(r["B"], r["V"], r["dtype"]) for r in result["rows"]] == [
        (1, 1, "float32"),
        (4, 1, "float32"),
        (1, 2, "float32"),
        (1, 1, "float16"),
    ]
    for row in result["rows"]:
        assert row["notes"] == ["torch.compile not run"], row["notes"]
        for key in ("naive_fwd_ms", "naive_fb_ms", "fused_fwd_ms", "fused_fb_ms", "host_fwd_ms", "host_fb_ms"):
            assert math.isfinite(row[key]) and row[key] > 0, (key, row)
        assert math.isfinite(row["host_fwd_new_pose_ms"]) and math.isfinite(row["host_fb_new_pose_ms"])


@pytest.mark.slow
def test_gpu_scaling_runs_in_its_cpu_smoke_mode(tmp_path):
    stdout = _run("gpu_scaling.py", tmp_path)
    result = json.loads((tmp_path / "gpu_scaling.json").read_text())
    axes = [r["axis"] for r in result["rows"]]
    assert axes == ["base", "D", "V", "B", "size", "corner"], axes
    for row in result["rows"]:
        assert row["notes"] == [] and set(row["status"].values()) == {"ok"}, row
        assert all(math.isfinite(row[k]) for k in ("naive_fwd_ms", "naive_fb_ms", "fused_fwd_ms", "fused_fb_ms"))
    assert set(result["naive_oom"]) == {"fwd", "fb"}
    assert "| axis | ERP |" in stdout and "naive forward+backward: smallest size out of memory" in stdout
