"""The sweep's eager autograd path: outside `torch.compile` the custom ops' implementations run
through a plain autograd Function, whose dispatch costs less than the custom op's.
"""

from __future__ import annotations

import torch

__all__ = ["dispatch"]


class _Eager(torch.autograd.Function):
    """Eager autograd around a sweep op's implementation with the setup and gradient functions its
    custom op registers: the custom-op dispatch costs more than the rest of the host path
    (bench/RESULTS.md); `torch.compile` still sees the custom ops (`dispatch`)."""

    @staticmethod
    def forward(ctx, impl, setup, grad, *inputs):
        output = impl(*inputs)
        setup(ctx, inputs, output)
        ctx.eager = True
        ctx.grad = grad
        ctx.mark_non_differentiable(output[1])
        return output

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out, grad_valid):
        return None, None, None, *ctx.grad(ctx, grad_out, grad_valid)


def dispatch(op, impl, setup, grad, *inputs) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the custom op `op` under `torch.compile`, else its implementation `impl` directly,
    through `_Eager` (with `setup` and `grad`, the op's autograd) when a gradient is wanted."""
    if torch.compiler.is_compiling():
        return op(*inputs)
    if not (torch.is_grad_enabled() and (inputs[0].requires_grad or inputs[1].requires_grad)):
        return impl(*inputs)
    return _Eager.apply(impl, setup, grad, *inputs)
