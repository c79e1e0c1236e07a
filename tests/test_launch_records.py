"""fova_warp._warp.launch_tensors: recorded launches replayed with other tensors (CPU)."""

from __future__ import annotations

import gc
import threading
import weakref

import pytest
import torch
import warp as wp

from fova_warp import _warp
from fova_warp._warp import launch_tensors


@wp.kernel
def _affine(x: wp.array2d(dtype=wp.float32), a: float, b: int, y: wp.array2d(dtype=wp.float32)):
    i, j = wp.tid()
    y[i, j] = a * x[i, j] + float(b)


@wp.kernel
def _apply(m: wp.array(dtype=wp.mat33f), v: wp.array(dtype=wp.vec3f), out: wp.array(dtype=wp.vec3f)):
    i = wp.tid()
    out[i] = m[i] * v[i]


def _run(x: torch.Tensor, a: float, b: int, y: torch.Tensor) -> None:
    launch_tensors(_affine, tuple(x.shape), [x, a, b, y], "cpu")


def test_replay_writes_the_new_tensors_and_leaves_the_recorded_ones():
    gen = torch.Generator().manual_seed(0)
    x1, x2 = torch.randn((3, 5), generator=gen), torch.randn((3, 5), generator=gen)
    y1, y2 = torch.full((3, 5), -7.0), torch.full((3, 5), -7.0)
    _run(x1, 2.0, 1, y1)
    first = y1.clone()
    _run(x2, 2.0, 1, y2)  # the same layout: a replay
    torch.testing.assert_close(y2, 2.0 * x2 + 1.0)
    torch.testing.assert_close(y1, first)
    torch.testing.assert_close(first, 2.0 * x1 + 1.0)


def test_scalars_shapes_and_strides_each_get_their_own_record():
    gen = torch.Generator().manual_seed(1)
    x = torch.randn((4, 6), generator=gen)
    y = torch.empty((4, 6))
    _run(x, 2.0, 1, y)
    for a, b in ((3.0, 1), (3.0, -2)):  # a scalar changed
        _run(x, a, b, y)
        torch.testing.assert_close(y, a * x + b)
    xt = torch.randn((6, 4), generator=gen).t()  # another layout of the same shape (strides 1, 4)
    _run(xt, 3.0, -2, y)
    torch.testing.assert_close(y, 3.0 * xt - 2.0)
    small, ys = torch.randn((2, 3), generator=gen), torch.empty((2, 3))  # another shape
    _run(small, 3.0, -2, ys)
    torch.testing.assert_close(ys, 3.0 * small - 2.0)
    base = torch.randn((4, 7), generator=gen)
    view = base[:, 1:]  # an offset pointer, the strides of (4, 7)
    _run(view, 0.5, 0, y)
    torch.testing.assert_close(y, 0.5 * view)


def test_a_tensor_on_another_device_is_refused_not_replayed():
    # the same layout on another device makes its own record, whose conversion refuses it (a
    # replay would hand the kernel that tensor's pointer: here a null one)
    x, y = torch.randn((2, 3)), torch.empty((2, 3))
    _run(x, 1.0, 0, y)
    with pytest.raises(RuntimeError, match="meta"):
        _run(torch.empty((2, 3), device="meta"), 1.0, 0, y)
    v, out = torch.ones(2, 3), torch.empty(2, 3)
    launch_tensors(_apply, 2, [(torch.eye(3).repeat(2, 1, 1), wp.mat33f), v, out], "cpu")  # (a pair)
    torch.testing.assert_close(out, v)
    with pytest.raises(RuntimeError, match="meta"):
        launch_tensors(_apply, 2, [(torch.empty((2, 3, 3), device="meta"), wp.mat33f), v, out], "cpu")


def test_vector_and_matrix_arrays_take_trailing_dimensions():
    gen = torch.Generator().manual_seed(2)
    for _ in range(2):  # a record, then a replay
        m = torch.randn((5, 3, 3), generator=gen)
        v = torch.randn((5, 3), generator=gen)
        out = torch.empty((5, 3))
        launch_tensors(_apply, 5, [(m, wp.mat33f), v, out], "cpu")
        torch.testing.assert_close(out, torch.einsum("nij,nj->ni", m, v))


def test_records_do_not_keep_tensors_alive():
    x, y = torch.randn((2, 2)), torch.empty((2, 2))
    _run(x, 1.0, 0, y)
    refs = [weakref.ref(x), weakref.ref(y)]
    del x, y
    gc.collect()
    assert all(r() is None for r in refs)


def test_tables_are_per_thread_and_concurrent_replays_stay_apart():
    gen = torch.Generator().manual_seed(3)
    inputs = [torch.randn((8, 8), generator=gen) for _ in range(4)]
    outputs = [torch.empty((8, 8)) for _ in range(4)]
    errors = []

    def work(k: int) -> None:
        try:
            for _ in range(50):
                _run(inputs[k], float(k), k, outputs[k])
        except BaseException as e:  # re-raised below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for k in range(4):
        torch.testing.assert_close(outputs[k], k * inputs[k] + k)


def test_a_full_table_starts_over_and_zero_threads_launch_nothing(monkeypatch):
    monkeypatch.setattr(_warp, "RECORDS_MAX", 2)
    gen = torch.Generator().manual_seed(4)
    for n in range(1, 6):
        x, y = torch.randn((n, 2), generator=gen), torch.empty((n, 2))
        _run(x, 1.5, n, y)
        torch.testing.assert_close(y, 1.5 * x + n)
    assert len(_warp._RECORDS.table) <= 2
    y = torch.full((0, 2), 3.0)
    _run(torch.empty((0, 2)), 1.0, 0, y)  # no threads: nothing launched, nothing raised


def test_other_arguments_are_refused_by_position():
    x = torch.randn((3, 3))
    y = torch.full((3, 3), -7.0)
    with pytest.raises(TypeError, match="argument 0 must be a torch.Tensor"):
        launch_tensors(_affine, (3, 3), [wp.from_torch(x), 2.0, 0, y], "cpu")
    with pytest.raises(TypeError, match="argument 1 .* got str"):
        launch_tensors(_affine, (3, 3), [x, "2", 0, y], "cpu")
    assert bool((y == -7.0).all())  # nothing launched
    with pytest.raises(RuntimeError):  # Warp's own checks still apply: a float64 tensor
        launch_tensors(_affine, (3, 3), [x.double(), 2.0, 0, y], "cpu")


@pytest.mark.parametrize("impl", ["pixel", "generic"])
def test_the_sweep_replayed_equals_the_sweep_recorded(impl):
    """The op's forward and backward, replayed for other inputs of the same layout, give what
    a first (recorded) launch gives for them."""
    from fova_warp.ops.sweep import sweep_with

    gen = torch.Generator().manual_seed(5)
    pose = torch.eye(4, dtype=torch.float64).repeat(1, 1, 1, 1)
    pose[..., :3, 3] = torch.tensor([0.2, -0.1, 0.05], dtype=torch.float64)
    dist = torch.tensor([0.7, 1.5, 4.0], dtype=torch.float64)
    inputs = [
        (torch.randn((1, 16, 6, 12), generator=gen), torch.randn((1, 1, 16, 6, 12), generator=gen)) for _ in range(2)
    ]

    def run(ref, src):
        ref, src = ref.clone().requires_grad_(), src.clone().requires_grad_()
        out, valid = sweep_with(ref, src, pose.float(), dist.float(), groups=4, impl=impl)
        out.backward(torch.ones_like(out))
        return out.detach(), valid, ref.grad, src.grad

    _warp._RECORDS.table = {}
    run(*inputs[0])  # records the layout
    replayed = run(*inputs[1])
    _warp._RECORDS.table = {}
    recorded = run(*inputs[1])
    for a, b in zip(replayed, recorded, strict=True):
        assert torch.equal(a, b)
    assert not torch.equal(replayed[0], run(*inputs[0])[0])
