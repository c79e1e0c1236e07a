"""The training-time footprint crop of an ERP canonical frame (`FovaDepth.forward(..., crop=True)`).

A 50-90 deg pinhole view fills a few tenths of the sphere; the rest of its canonical ERP is zeros
that the feature net and the regulariser would convolve for nothing. A `FootprintCrop` is one
window per view that holds all of that view's valid pixels: the feature net runs on the windows,
the features go back into full frames for the sweep (texels outside a window carry no data and
are unseen by construction), and the regulariser runs on the reference's window of the volume.
Evaluation and prediction keep the whole frame: the networks are fully convolutional.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fova_warp.models.config import STRIDE


def _covering_arc(cols: torch.Tensor) -> tuple[int, int]:
    """(start, length) of the shortest arc of a circle of len(cols) columns that holds every True
    column: the complement of the longest run of empty columns (which may wrap); (0, 0) for none."""
    w = cols.numel()
    idx = torch.nonzero(cols).flatten().tolist()
    if not idx:
        return 0, 0
    gaps = [(idx[(i + 1) % len(idx)] - c - 1) % w for i, c in enumerate(idx)]
    best = max(range(len(idx)), key=gaps.__getitem__)
    start = idx[(best + 1) % len(idx)]
    return start, w - gaps[best]


@dataclass(frozen=True)
class FootprintCrop:
    """One `height x width` window per view of a batch of ERP frames.

    rows, cols: `(N, height)`, `(N, width)` int64 pixel indices of each window (columns wrap in
    longitude); `height` and `width` are multiples of `STRIDE` and every window starts on a
    multiple of it, so the networks' strided grids inside a window are those of the full frame.
    """

    rows: torch.Tensor
    cols: torch.Tensor
    full: tuple[int, int]

    @property
    def is_full(self) -> bool:
        """Whether every window is its whole frame (cropping would change nothing)."""
        return self.rows.shape[1] == self.full[0] and self.wraps  # a full-width window starts at 0

    @property
    def wraps(self) -> bool:
        """Whether the windows span the whole longitude (then the ERP's circular padding holds)."""
        return self.cols.shape[1] == self.full[1]

    @classmethod
    def around(cls, valid: torch.Tensor) -> FootprintCrop:
        """Windows around each frame's valid pixels: `valid (N, H, W)` bool. All windows share
        the smallest size (multiples of `STRIDE`) that covers every frame's footprint."""
        n, h, w = valid.shape
        rows_any = valid.any(-1).cpu()
        cols_any = valid.any(-2).cpu()
        spans = []
        for k in range(n):
            r = torch.nonzero(rows_any[k]).flatten()
            r0, r1 = (int(r[0]), int(r[-1]) + 1) if r.numel() else (0, 0)  # an empty frame sizes nothing
            c0, clen = _covering_arc(cols_any[k])
            # start on the stride grid; the length then grows by what the start moved back
            r0s, c0s = r0 - r0 % STRIDE, c0 - c0 % STRIDE
            spans.append((r0s, r1 - r0s, c0s, clen + c0 - c0s))
        # at least two strides wide: a window of one stride leaves the regulariser's coarsest level
        # a single value per channel, which batch norm cannot train on at one sample a process
        hc = min(h, max(STRIDE, -(-max(s[1] for s in spans) // STRIDE) * STRIDE))
        wc = min(w, max(2 * STRIDE, -(-max(s[3] for s in spans) // STRIDE) * STRIDE))
        dev = valid.device
        rows = torch.stack([torch.arange(hc) + min(s[0], h - hc) for s in spans]).to(dev)
        cols = torch.stack([(torch.arange(wc) + (0 if wc == w else s[2])) % w for s in spans]).to(dev)
        return cls(rows, cols, (h, w))

    def of_rows(self, which: slice) -> FootprintCrop:
        """The windows of the frames `which` selects (e.g. every reference of a flattened batch)."""
        return FootprintCrop(self.rows[which], self.cols[which], self.full)

    def scaled(self, factor: int) -> FootprintCrop:
        """The same windows on a grid `factor` times coarser (factor divides `STRIDE`)."""
        h, w = self.full
        rows, cols = self.rows[:, ::factor] // factor, self.cols[:, ::factor] // factor
        return FootprintCrop(rows, cols, (h // factor, w // factor))

    def take(self, x: torch.Tensor) -> torch.Tensor:
        """`(N, ..., H, W)` -> `(N, ..., height, width)`: each frame's window."""
        n = torch.arange(x.shape[0], device=x.device).view(-1, 1, 1)
        moved = x.movedim((-2, -1), (1, 2))  # (N, H, W, ...)
        win = moved[n, self.rows[:, :, None], self.cols[:, None, :]]  # (N, height, width, ...)
        return win.movedim((1, 2), (-2, -1)).contiguous()

    def place(self, win: torch.Tensor, fill: float) -> torch.Tensor:
        """The inverse of `take`: windows `(N, ..., height, width)` into full frames filled with
        `fill` elsewhere (gradients flow to the windows only)."""
        h, w = self.full
        full = win.new_full((*win.shape[:-2], h, w), fill).movedim((-2, -1), (1, 2))
        n = torch.arange(win.shape[0], device=win.device).view(-1, 1, 1)
        full = full.index_put((n, self.rows[:, :, None], self.cols[:, None, :]), win.movedim((-2, -1), (1, 2)))
        return full.movedim((1, 2), (-2, -1)).contiguous()
