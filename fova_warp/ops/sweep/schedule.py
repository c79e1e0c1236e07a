"""The texel forward's block schedule: how many blocks, and which ones are whole tiles, so that the
last wave of resident blocks finishes sooner (kernels.sweep.texel_block lays the blocks out).
"""

from __future__ import annotations

import functools

from fova_warp.checks import check_counts

__all__ = ["texel_schedule", "texel_small_blocks"]


def texel_small_blocks(rows: int, tiles: int, big: int, quads: int) -> int:
    """How many blocks of `quads` quads (1 to 3) cover what `big` whole-tile blocks (0 <= big <
    rows * tiles) leave of `rows` rows of `tiles` tiles, laid out as kernels.sweep.texel_block
    does: the rest of big's row, then whole rows, each row's last block shorter where `quads` does
    not divide it."""
    check_counts("texel_small_blocks", rows=rows, tiles=tiles)
    if quads not in (1, 2, 3):
        raise ValueError(f"texel_small_blocks: quads must be 1, 2 or 3, got {quads!r}")
    if isinstance(big, bool) or not isinstance(big, int) or not 0 <= big < rows * tiles:
        raise ValueError(f"texel_small_blocks: big must be an integer in [0, {rows * tiles}), got {big!r}")
    row_quads = 4 * tiles
    row, first = divmod(4 * big, row_quads)
    return -(-(row_quads - first) // quads) + (rows - row - 1) * -(-row_quads // quads)


def texel_schedule(rows: int, tiles: int, slots: int, tail_quads: int = 2) -> tuple[int, int, int]:
    """(blocks, big, small_quads) of a texel forward over `rows` rows of `tiles` tiles (16 pixels,
    4 quads of 4) when `slots` blocks run at once: `big` whole-tile blocks fill all but the last
    wave and blocks of `small_quads` (`tail_quads`, SweepTuning.texel_tail_quads) quads the rest,
    row by row (kernels.sweep.texel_block). Where whole tiles fill whole waves, (rows * tiles,
    rows * tiles, 0): every block a tile. In the wave model (blocks start in order as slots free
    up; a block takes as long as its quads) this never ends later than whole tiles with 2-quad
    blocks: the tail's 2 x its tiles blocks of half a tile take at most two half-tile waves (true
    of 1-quad blocks too, not of 3-quad ones)."""
    check_counts("texel_schedule", rows=rows, tiles=tiles, slots=slots)
    if tail_quads not in (1, 2, 3):
        raise ValueError(f"texel_schedule: tail_quads must be 1, 2 or 3, got {tail_quads!r}")
    return _texel_schedule(rows, tiles, slots, tail_quads)


@functools.lru_cache(maxsize=256)  # checked first: the cache would take 2.0 for 2
def _texel_schedule(rows: int, tiles: int, slots: int, tail_quads: int) -> tuple[int, int, int]:
    uniform = rows * tiles
    if uniform % slots == 0:
        return uniform, uniform, 0
    big = (uniform // slots) * slots
    return big + texel_small_blocks(rows, tiles, big, tail_quads), big, tail_quads
