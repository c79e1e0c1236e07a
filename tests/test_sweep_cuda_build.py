"""The CUDA-only cooperative sweep kernels compile for the GPUs users bring, on any machine.

They cannot run on the CPU (their CPU branches are stubs), but NVRTC ships inside warp-lang, so
their CUDA source is compiled here for each architecture, the way Warp compiles it on a GPU:
Turing (sm_75), Ampere (sm_80, sm_86), Ada (sm_89) and Hopper (sm_90). Hopper's 16-byte vector
atomics (red.global.add.v4.f32) once broke every older GPU's backward build.
"""

from __future__ import annotations

import pytest
import torch
import warp as wp

from fova_warp.kernels import sweep as sweep_kernels
from fova_warp.ops.sweep import cuda as sweep_cuda


@pytest.fixture(scope="module")
def can_compile_cuda(tmp_path_factory):
    @wp.kernel(module="unique")
    def probe(x: wp.array(dtype=float)):
        x[wp.tid()] = 1.0

    try:
        wp.compile_aot_module(probe.module, arch=80, use_ptx=False, module_dir=str(tmp_path_factory.mktemp("probe")))
    except Exception as exc:  # a warp-lang build without NVRTC: nothing to check here
        pytest.skip(f"warp-lang cannot compile CUDA here: {exc}")


@pytest.mark.parametrize("arch", [75, 86, 90])  # sm_80 and sm_89 take sm_86's branches
def test_the_ops_cooperative_kernels_build_for_each_gpu_architecture(can_compile_cuda, arch, tmp_path):
    # what the op launches for the model's features (C=128, groups of 16; float16 under
    # autocast) and, for other shapes, the shuffle kernels with 2 channels per lane
    kernels = [*sweep_cuda.coop_kernels(torch.float16, 128, 8), sweep_kernels.coop_kernels(wp.float32, 2, 8)[1]]
    # the texel-correlation forward (gwc, G = 8): the op's for ERP and cube, others with 2 and 1
    # channels per lane and each step size
    kernels += [sweep_cuda.coop_kernels(torch.float32, 128, 8, 0, cube, 4096)[0] for cube in (False, True)]
    kernels += [sweep_kernels.texel_forward(wp.float16, 2, True)]
    kernels += [sweep_kernels.texel_forward(wp.float32, 1, False, 0, 8, loads_first=True)]
    for kernel in kernels:
        paths = wp.compile_aot_module(kernel.module, arch=arch, use_ptx=False, module_dir=str(tmp_path))
        assert paths and paths[0].stat().st_size > 0, kernel.key
