"""Benchmarks: `pytest bench/ --benchmark-only` collects bench_*.py here; torch's CPU thread
count is fixed (BENCH_THREADS, default 2) and printed in the header and each result's extra_info."""

from __future__ import annotations

import os

import pytest
import torch

import fova_warp  # noqa: F401  (initialises Warp)

THREADS = int(os.environ.get("BENCH_THREADS", "2"))
torch.set_num_threads(THREADS)


def pytest_collect_file(file_path, parent):
    # a file named on the command line is collected by pytest itself: only add the others
    if file_path.suffix == ".py" and file_path.name.startswith("bench_") and not parent.session.isinitpath(file_path):
        return pytest.Module.from_parent(parent, path=file_path)
    return None


def pytest_report_header(config):
    return f"torch {torch.__version__}, torch threads: {torch.get_num_threads()} (BENCH_THREADS)"


@pytest.fixture
def threads(benchmark) -> int:
    benchmark.extra_info["torch_threads"] = torch.get_num_threads()
    return torch.get_num_threads()
