"""ResNet34 keeps torchvision's state_dict layout, and local torchvision files load by key."""

from __future__ import annotations

import torch

from fova_warp.nets import RefinementNet, ResNet34, load_resnet34_weights


def torchvision_resnet34_shapes() -> dict[str, tuple[int, ...]]:
    """torchvision.models.resnet34().state_dict() key -> shape, written out from its definition
    (BasicBlock, layers [3, 4, 6, 3], 1x1 strided downsample in the first block of layers 2-4)."""
    shapes: dict[str, tuple[int, ...]] = {}

    def bn(prefix: str, c: int) -> None:
        for name in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{prefix}.{name}"] = (c,)
        shapes[f"{prefix}.num_batches_tracked"] = ()

    shapes["conv1.weight"] = (64, 3, 7, 7)
    bn("bn1", 64)
    inplanes = 64
    for li, (planes, blocks) in enumerate(zip((64, 128, 256, 512), (3, 4, 6, 3), strict=True), start=1):
        for bi in range(blocks):
            p = f"layer{li}.{bi}"
            cin = inplanes if bi == 0 else planes
            shapes[f"{p}.conv1.weight"] = (planes, cin, 3, 3)
            bn(f"{p}.bn1", planes)
            shapes[f"{p}.conv2.weight"] = (planes, planes, 3, 3)
            bn(f"{p}.bn2", planes)
            if bi == 0 and li > 1:
                shapes[f"{p}.downsample.0.weight"] = (planes, inplanes, 1, 1)
                bn(f"{p}.downsample.1", planes)
        inplanes = planes
    shapes["fc.weight"] = (1000, 512)
    shapes["fc.bias"] = (1000,)
    return shapes


def test_resnet34_state_dict_keys_and_shapes_match_torchvision():
    expected = torchvision_resnet34_shapes()
    got = {k: tuple(v.shape) for k, v in ResNet34(3, 4).state_dict().items()}
    assert got == {k: v for k, v in expected.items() if not k.startswith("fc.")}


def test_load_resnet34_weights_copies_matching_keys_and_reports_the_rest(tmp_path):
    gen = torch.Generator().manual_seed(0)
    state = {
        k: torch.randn(s, generator=gen) if s else torch.tensor(7) for k, s in torchvision_resnet34_shapes().items()
    }
    del state["layer1.0.bn1.num_batches_tracked"]
    path = tmp_path / "resnet34-test.pth"
    torch.save(state, path)

    trunk = ResNet34(3, 3)  # the feature extractor: no layer4
    report = load_resnet34_weights(trunk, path)
    own = trunk.state_dict()
    for key in report.loaded:
        torch.testing.assert_close(own[key], state[key].to(own[key].dtype))
    assert set(report.unexpected) == {k for k in state if k.startswith(("layer4.", "fc."))}
    assert report.missing == ["layer1.0.bn1.num_batches_tracked"]
    assert report.mismatched == []
    assert len(report.loaded) == len(own) - 1

    encoder = RefinementNet(4).encoder  # 4-channel conv1: kept random, reported
    before = encoder.conv1.weight.clone()
    report = load_resnet34_weights(encoder, path)
    assert report.mismatched == ["conv1.weight"]
    torch.testing.assert_close(encoder.conv1.weight, before)
    torch.testing.assert_close(getattr(encoder.layer4, "2").conv2.weight, state["layer4.2.conv2.weight"])
    assert "mismatched [conv1.weight]" in str(report)
