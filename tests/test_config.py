"""Config files and overrides become typed dataclasses; mistakes name the key."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from experiments.pipeline.label import LabelConfig
from experiments.run.config import ConfigError, apply_overrides, build, parse_override, to_dict


@dataclass(frozen=True)
class Inner:
    name: str = "a"
    weight: float = 1.0


@dataclass(frozen=True)
class Outer:
    count: int = 3
    inner: Inner = field(default_factory=Inner)
    items: tuple[Inner, ...] = ()
    tags: tuple[str, ...] = ()


def test_overrides_are_read_as_toml_values():
    assert parse_override("a.b=3") == ("a.b", 3)
    assert parse_override("a=0.5") == ("a", 0.5)
    assert parse_override("a=true") == ("a", True)
    assert parse_override("a=pybullet") == ("a", "pybullet")
    assert parse_override('a=["x", "y"]') == ("a", ["x", "y"])
    with pytest.raises(ConfigError):
        parse_override("novalue")


def test_nested_build_with_lists_of_tables():
    mapping = apply_overrides({"items": [{"name": "x"}, {"weight": 2}]}, ["inner.weight=4", "count=7"])
    cfg = build(Outer, mapping)
    assert cfg.count == 7 and cfg.inner.weight == 4.0 and isinstance(cfg.inner.weight, float)
    assert cfg.items == (Inner("x", 1.0), Inner("a", 2.0))
    assert to_dict(cfg)["items"][1] == {"name": "a", "weight": 2.0}


@pytest.mark.parametrize("mapping,key", [({"cuont": 1}, "cuont"), ({"inner": {"wieght": 1}}, "inner.wieght"),
                                         ({"count": "many"}, "count"), ({"count": 1.5}, "count"),
                                         ({"items": [{"nme": 1}]}, "items[0].nme")])
def test_mistakes_name_the_key(mapping, key):
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        build(Outer, mapping)


def test_label_config_round_trips():
    cfg = build(LabelConfig, {"n_draws": 10, "noise": {"object_rotation": 0.2}, "friction": {"soft_finger": "coupled"}})
    assert build(LabelConfig, to_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match="soft_finger"):
        build(LabelConfig, {"friction": {"soft_finger": "sticky"}})
    with pytest.raises(ConfigError, match="n_draws"):
        build(LabelConfig, {"n_draws": 0})
