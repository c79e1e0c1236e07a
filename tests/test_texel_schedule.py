"""The texel forward's block schedule (ops.sweep.texel_schedule, kernels.sweep.texel_block), on the CPU:
every pixel quad of every row swept exactly once, and the last wave no later than whole tiles'
(in the wave model)."""

from __future__ import annotations

import heapq
import random

import pytest
import torch
import warp as wp

from fova_warp.kernels.sweep import texel_block
from fova_warp.ops.sweep import texel_schedule, texel_small_blocks


@wp.kernel
def _blocks(tiles: int, big: int, small_quads: int, out: wp.array2d(dtype=wp.int32)):
    i = wp.tid()
    row, q0, nq = texel_block(i, tiles, big, small_quads)
    out[i, 0] = row
    out[i, 1] = q0
    out[i, 2] = nq


def _layout(blocks: int, tiles: int, big: int, small: int) -> list[tuple[int, int, int]]:
    out = torch.full((blocks, 3), -1, dtype=torch.int32)
    wp.launch(_blocks, dim=blocks, inputs=[tiles, big, small], outputs=[wp.from_torch(out)], device="cpu")
    return [tuple(r) for r in out.tolist()]


def _span(quads: list[int], slots: int) -> int:
    """The wave model: blocks start in order on the first free slot, each taking its quads."""
    free = [0] * slots
    end = 0
    for q in quads:
        t = heapq.heappop(free) + q
        end = max(end, t)
        heapq.heappush(free, t)
    return end


CASES = [(2, 1536, 660), (8, 1536, 660), (8, 1536, 528), (4, 1536, 792), (12, 256, 660), (3, 7, 5), (1, 1, 1)]
CASES += [(r.randint(1, 6), r.randint(1, 40), r.randint(1, 50)) for r in [random.Random(s) for s in range(12)]]


@pytest.mark.parametrize("rows, tiles, slots", CASES)
def test_schedule_sweeps_every_quad_once_and_ends_no_later(rows, tiles, slots):
    blocks, big, small = texel_schedule(rows, tiles, slots)
    layout = _layout(blocks, tiles, big, small)
    seen = torch.zeros((rows, 4 * tiles), dtype=torch.int64)
    for i, (row, q0, nq) in enumerate(layout):
        assert 0 <= row < rows and 1 <= nq <= 4 and 0 <= q0 and q0 + nq <= 4 * tiles, (i, row, q0, nq)
        if small == 0 or i < big:
            assert nq == 4 and q0 % 4 == 0  # a whole tile
        seen[row, q0 : q0 + nq] += 1
    assert bool((seen == 1).all()), "a quad swept twice or never"
    uniform = _span([4] * (rows * tiles), slots)
    assert _span([nq for _, _, nq in layout], slots) <= uniform


def test_the_paper_size_keeps_four_whole_waves_then_half_tiles():
    """ERP 96x256 at B=1, D=48 in two chunks of 24 on an H100 (132 multiprocessors, 5 blocks each):
    4.65 waves of whole tiles; the schedule keeps four whole waves (2640 tiles) and sweeps the
    other 432 tiles in 864 blocks of 2 quads (SweepTuning.texel_tail_quads; bench/RESULTS.md)."""
    blocks, big, small = texel_schedule(2, 1536, 660)
    assert (blocks, big, small) == (2640 + 864, 2640, 2)
    layout = _layout(blocks, 1536, big, small)
    assert [nq for _, _, nq in layout[big:]] == [2] * 864
    assert _span([nq for _, _, nq in layout], 660) == _span([4] * 3072, 660) == 20


def test_whole_waves_of_tiles_stay_whole():
    assert texel_schedule(2, 1320, 660) == (2640, 2640, 0)
    assert texel_schedule(1, 5, 5) == (5, 5, 0)


@pytest.mark.parametrize("rows, tiles, slots", [(2, 1536, 660), (2, 1328, 1000), (2, 1297, 528), (3, 7, 5)])
def test_small_block_count_covers_every_quad_once_for_any_split(rows, tiles, slots):
    # every (big, quads) a schedule may force (any SweepTuning.texel_tail_quads), not only the
    # op's choice: the count is exactly the blocks that sweep what the big blocks leave
    for big in range(0, rows * tiles, slots):
        for quads in (1, 2, 3):
            blocks = big + texel_small_blocks(rows, tiles, big, quads)
            swept = [(r, q) for r, q0, nq in _layout(blocks, tiles, big, quads) for q in range(q0, q0 + nq)]
            assert sorted(swept) == [(r, q) for r in range(rows) for q in range(4 * tiles)]


def test_uniform_schedule_is_the_plain_tile_order():
    layout = _layout(6, 3, 6, 0)
    assert layout == [(0, 0, 4), (0, 4, 4), (0, 8, 4), (1, 0, 4), (1, 4, 4), (1, 8, 4)]


@pytest.mark.parametrize("args", [(0, 4, 10), (2, -1, 10), (2, 4, 0), (2.0, 4, 10)])
def test_schedule_rejects_non_positive_counts(args):
    texel_schedule(2, 4, 10)  # a cached good answer must not stand in for a float count
    with pytest.raises(ValueError, match="must be a positive integer"):
        texel_schedule(*args)


@pytest.mark.parametrize(
    "args, what",
    [
        ((0, 4, 0, 1), "rows"),
        ((2, 4, 8, 1), "big"),
        ((2, 4, -1, 1), "big"),
        ((2, 4, 0, 4), "quads"),
        ((2, 4, 1.0, 2), "big"),
    ],
)
def test_small_block_count_rejects_bad_arguments_by_name(args, what):
    with pytest.raises(ValueError, match=f"texel_small_blocks: {what} must be"):
        texel_small_blocks(*args)


def test_schedule_takes_the_tunings_tail_size_and_refuses_others():
    blocks, big, small = texel_schedule(2, 1536, 660, tail_quads=3)
    assert (big, small) == (2640, 3) and blocks == big + texel_small_blocks(2, 1536, 2640, 3)
    with pytest.raises(ValueError, match="tail_quads must be 1, 2 or 3"):
        texel_schedule(2, 1536, 660, tail_quads=4)
