"""Strict configuration loading: unknown keys, wrong types, overrides and presets."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from fova_warp.schema import ConfigError, from_dict, merge, parse_override, read_yaml, to_dict


@dataclass(frozen=True)
class Inner:
    lr: float = 1e-4
    milestones: tuple[float, ...] = (0.2, 0.4)
    mode: str = "a"


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    steps: int = 10
    flag: bool = True
    clamp: tuple[float, float] | None = None


def test_unknown_key_names_it_and_lists_valid_keys():
    with pytest.raises(ConfigError, match=r"config.inner: unknown key\(s\) \['lrr'\]; valid keys: \['lr', 'm"):
        from_dict(Outer, {"inner": {"lrr": 1.0}}, "config")


def test_wrong_types_are_errors_naming_the_key():
    with pytest.raises(ConfigError, match="config.steps: expected an integer"):
        from_dict(Outer, {"steps": "ten"}, "config")
    with pytest.raises(ConfigError, match="config.flag: expected true/false"):
        from_dict(Outer, {"flag": 1}, "config")
    with pytest.raises(ConfigError, match=r"config.clamp"):
        from_dict(Outer, {"clamp": [1.0]}, "config")


def test_overrides_parse_yaml_values_and_merge_deeply():
    merged = merge({"inner": {"lr": 1.0, "mode": "b"}}, parse_override("inner.lr=3e-4"))
    cfg = from_dict(Outer, merge(merged, parse_override("clamp=[0.2, 10]")))
    assert cfg.inner.lr == pytest.approx(3e-4) and cfg.inner.mode == "b"
    assert cfg.clamp == (0.2, 10.0)
    assert from_dict(Outer, to_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match="must look like"):
        parse_override("inner.lr")


def test_missing_preset_and_file_are_named(tmp_path):
    with pytest.raises(ConfigError, match="unknown preset 'nope'"):
        read_yaml("nope")
    with pytest.raises(ConfigError, match="does not exist"):
        read_yaml(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        read_yaml(bad)
