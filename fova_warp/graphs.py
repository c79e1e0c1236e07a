"""FovaDepth's inference, and a whole training step, replayed from one CUDA graph.

At batch 1 the paper-size networks are launch-bound: several hundred small kernels, each with
microseconds of Python, dispatcher and driver work on the host, so the GPU waits on the CPU.
Capturing one call into a CUDA graph and replaying it leaves one launch per call. A graph fixes
shapes, dtypes and buffer addresses: every call copies its inputs into the captured buffers,
so it must have the shapes, dtypes and device of the example the graph was built from.

ERP models only: a cube model culls faces by their data (`valid`), which gives data-dependent
shapes that no graph can hold. Inputs are checked on every call (shape, dtype, device, finite
poses: the sweep's own value checks cannot run inside a graph).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from fova_warp.losses import distance_loss

__all__ = ["GraphedInference", "GraphedTrainStep", "StateSnapshot"]


def _check_model(model: torch.nn.Module) -> torch.device:
    config = getattr(model, "config", None)
    if config is None or getattr(config, "canonical", None) != "erp":
        raise ValueError(
            "model: CUDA graphs need an ERP model (a cube model culls faces by their data, "
            f"which gives data-dependent shapes); got canonical={getattr(config, 'canonical', None)!r}"
        )
    device = next(model.parameters()).device
    if device.type != "cuda":
        raise ValueError(f"model: CUDA graphs need the model on a CUDA device, got {device}")
    return device


def _static_copy(name: str, t: object, device: torch.device) -> torch.Tensor:
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.device != device:
        raise ValueError(f"{name} must be on the model's device {device}, got {t.device}")
    return t.detach().clone()


def _check_pose(pose: torch.Tensor) -> None:
    # the sweep's own value checks cannot run inside a graph
    if not bool(torch.isfinite(pose).all()):
        raise ValueError("canon_to_world must be finite")


def _copy_in(static: dict[str, torch.Tensor], given: dict[str, object]) -> None:
    for name, t in given.items():
        want = static[name]
        if not isinstance(t, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if t.shape != want.shape or t.dtype != want.dtype or t.device != want.device:
            raise ValueError(
                f"{name} must match the captured example: {tuple(want.shape)} {want.dtype} on {want.device}, "
                f"got {tuple(t.shape)} {t.dtype} on {t.device} (build a new graph for other shapes)"
            )
    _check_pose(given["canon_to_world"])
    for name, t in given.items():
        static[name].copy_(t)


def _warm_up(fn: Callable[[], object], iters: int) -> None:
    """Run `fn` on a side stream (cuDNN autotuning, Warp module loads, lazy state) before capture."""
    if isinstance(iters, bool) or not isinstance(iters, int) or iters < 1:
        raise ValueError(f"warmup must be a positive int (capture needs warmed-up modules), got {iters!r}")
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):
        for _ in range(iters):
            fn()
    torch.cuda.current_stream().wait_stream(side)


class StateSnapshot:
    """The weights, buffers and optimiser state of now, to undo warm-up steps in place.

    In place matters: a captured graph holds these tensors' addresses. Optimiser state that
    did not exist yet (AdamW creates it at its first step) is zeroed on restore, which is what
    a fresh state holds (zero moments, step 0).
    """

    def __init__(self, model: torch.nn.Module, optimizer: torch.optim.Optimizer) -> None:
        if not isinstance(model, torch.nn.Module) or not isinstance(optimizer, torch.optim.Optimizer):
            raise TypeError(
                f"StateSnapshot needs an nn.Module and an Optimizer, got {type(model).__name__}, "
                f"{type(optimizer).__name__}"
            )
        self.model, self.optimizer = model, optimizer
        self.saved = [(t, t.detach().clone()) for t in self._tensors()]

    def _tensors(self) -> list[torch.Tensor]:
        # the Parameter objects themselves (p.data would be a new object on every call)
        out = list(self.model.parameters()) + list(self.model.buffers())
        for state in self.optimizer.state.values():
            out += [v for v in state.values() if isinstance(v, torch.Tensor)]
        return out

    def restore(self) -> None:
        known = {id(t) for t, _ in self.saved}
        with torch.no_grad():
            for t, copy in self.saved:
                t.copy_(copy)
            for t in self._tensors():
                if id(t) not in known:
                    t.zero_()


class GraphedInference:
    """`model(images, valid, canon_to_world)` in eval mode and without gradients, as one CUDA graph.

    images, valid, canon_to_world: an example batch (`FovaDepth.forward`'s inputs) on the
    model's CUDA device; every call must have the same shapes and dtypes. `autocast_dtype`:
    None (float32) or torch.float16/torch.bfloat16 autocast. Calls return the output dict with
    fresh tensors (copies of the graph's outputs).
    """

    def __init__(
        self,
        model: torch.nn.Module,
        images: torch.Tensor,
        valid: torch.Tensor,
        canon_to_world: torch.Tensor,
        *,
        autocast_dtype: torch.dtype | None = None,
        warmup: int = 2,
    ) -> None:
        if autocast_dtype not in (None, torch.float16, torch.bfloat16):
            raise ValueError(f"autocast_dtype must be None, torch.float16 or torch.bfloat16, got {autocast_dtype}")
        device = _check_model(model)
        if model.training:
            raise ValueError("model must be in eval mode (model.eval()) for GraphedInference")
        self.model = model
        self.static = {
            "images": _static_copy("images", images, device),
            "valid": _static_copy("valid", valid, device),
            "canon_to_world": _static_copy("canon_to_world", canon_to_world, device),
        }
        _check_pose(self.static["canon_to_world"])

        def forward() -> dict:
            # no autocast weight cache: the casts must be part of the graph, not its capture
            with (
                torch.no_grad(),
                torch.autocast(
                    "cuda",
                    dtype=autocast_dtype or torch.float16,
                    enabled=autocast_dtype is not None,
                    cache_enabled=False,
                ),
            ):
                return model(self.static["images"], self.static["valid"], self.static["canon_to_world"])

        _warm_up(forward, warmup)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph):
            self.outputs = forward()

    def __call__(self, images: torch.Tensor, valid: torch.Tensor, canon_to_world: torch.Tensor) -> dict:
        _copy_in(self.static, {"images": images, "valid": valid, "canon_to_world": canon_to_world})
        self.graph.replay()
        return {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in self.outputs.items()}


class GraphedTrainStep:
    """One training step (forward, `distance_loss` with its `hypothesis_ce` weight, backward,
    optional clipping, optimiser step) as one CUDA graph.

    optimizer: built over `model.parameters()` with `capturable=True` (e.g.
    `torch.optim.AdamW(..., capturable=True)`); its learning rates become CUDA tensors so that a
    scheduler's changes reach the graph. `autocast_dtype`: torch.bfloat16 (default: float16
    would need a GradScaler, whose overflow checks sync the host), torch.float16 is refused,
    None trains in float32. The warm-up steps that precede capture run on copies of the
    example and are undone: weights, BatchNorm statistics and optimiser state are restored, so
    the first replay is the first step. Calls return `(loss, parts, grad_norm)` as fresh tensors.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        optimizer: torch.optim.Optimizer,
        images: torch.Tensor,
        valid: torch.Tensor,
        canon_to_world: torch.Tensor,
        gt: torch.Tensor,
        *,
        autocast_dtype: torch.dtype | None = torch.bfloat16,
        grad_clip: float | None = None,
        hypothesis_ce: float = 0.0,
        warmup: int = 3,
    ) -> None:
        if autocast_dtype not in (None, torch.bfloat16):
            raise ValueError(f"autocast_dtype must be None or torch.bfloat16 in a graph, got {autocast_dtype}")
        device = _check_model(model)
        if not all(g.get("capturable", False) or g.get("fused", False) for g in optimizer.param_groups):
            raise ValueError("optimizer must be built with capturable=True to be replayed from a CUDA graph")
        self.model, self.optimizer = model, optimizer
        for group in optimizer.param_groups:
            if not isinstance(group["lr"], torch.Tensor):
                group["lr"] = torch.tensor(float(group["lr"]), device=device)
        self.static = {
            "images": _static_copy("images", images, device),
            "valid": _static_copy("valid", valid, device),
            "canon_to_world": _static_copy("canon_to_world", canon_to_world, device),
            "gt": _static_copy("gt", gt, device),
        }
        _check_pose(self.static["canon_to_world"])
        params = [p for p in model.parameters() if p.requires_grad]

        def step():
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=autocast_dtype is not None, cache_enabled=False):
                kwargs = {"logits": True} if hypothesis_ce else {}
                out = model(self.static["images"], self.static["valid"], self.static["canon_to_world"], **kwargs)
                loss, parts = distance_loss(out, self.static["gt"], hypothesis_ce=hypothesis_ce)
            loss.backward()
            grads = [p.grad for p in params if p.grad is not None]
            norm = torch.nn.utils.get_total_norm(grads)
            if grad_clip is not None:
                torch.nn.utils.clip_grads_with_norm_(params, grad_clip, norm)
            optimizer.step()
            return loss.detach(), parts, norm

        model.train()
        saved = StateSnapshot(model, optimizer)
        optimizer.zero_grad(set_to_none=True)
        _warm_up(lambda: (optimizer.zero_grad(set_to_none=False), step()), warmup)
        optimizer.zero_grad(set_to_none=True)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph):
            self.outputs = step()
        saved.restore()

    def __call__(
        self, images: torch.Tensor, valid: torch.Tensor, canon_to_world: torch.Tensor, gt: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
        _copy_in(self.static, {"images": images, "valid": valid, "canon_to_world": canon_to_world, "gt": gt})
        self.graph.replay()
        loss, parts, norm = self.outputs
        return loss.clone(), {k: v.clone() for k, v in parts.items()}, norm.clone()
