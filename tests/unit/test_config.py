"""Config building: coercion, unknown keys, keys of other algorithms, ranges, YAML files."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from policylab.config import BaseConfig, build_config, field_docs, in_range, load_config_file
from policylab.errors import ConfigError


@dataclass
class AConfig(BaseConfig):
    learning_rate: float = 1e-3
    """Step size."""
    hidden: tuple[int, ...] = (64, 64)
    """Layer sizes."""
    flag: bool = False
    """A switch."""
    target_kl: float | None = None
    """Optional threshold."""
    gamma: float = 0.99
    """Discount."""

    def validate(self) -> None:
        super().validate()
        in_range(self, "gamma", 0.0, 1.0)


@dataclass
class BConfig(BaseConfig):
    clip_eps: float = 0.2
    """Clip range."""


OTHERS = {"a": AConfig, "b": BConfig}


def test_coercion_from_cli_strings():
    cfg = build_config(AConfig, {"learning_rate": "3e-4", "hidden": "32,16", "flag": "true",
                                 "target_kl": "none", "total_timesteps": "1e5"}, algo="a")
    assert cfg.learning_rate == 3e-4 and cfg.hidden == (32, 16) and cfg.flag is True
    assert cfg.target_kl is None and cfg.total_timesteps == 100_000
    assert isinstance(cfg.total_timesteps, int)


def test_unknown_key_suggests_closest():
    with pytest.raises(ConfigError, match=r"unknown option 'learning_rat' for a; did you mean "
                                          r"'learning_rate'"):
        build_config(AConfig, {"learning_rat": 1.0}, algo="a", other_algos=OTHERS)


def test_key_of_another_algorithm_is_named():
    with pytest.raises(ConfigError, match=r"option 'clip_eps' belongs to b, not a"):
        build_config(AConfig, {"clip_eps": 0.1}, algo="a", other_algos=OTHERS)


@pytest.mark.parametrize("key,value,match", [
    ("gamma", 1.5, r"gamma=1.5 is invalid: gamma must be in \[0.0, 1.0\]"),
    ("total_timesteps", -5, r"total_timesteps=-5 is invalid"),
    ("hidden", "a,b", r"hidden expects an integer"),
    ("flag", "maybe", r"flag expects true or false"),
    ("total_timesteps", 1.5, r"expects an integer"),
])
def test_bad_values_are_named(key, value, match):
    with pytest.raises(ConfigError, match=match):
        build_config(AConfig, {key: value}, algo="a")


def test_field_docs_are_collected_with_base_fields():
    docs = field_docs(AConfig)
    assert docs["learning_rate"] == "Step size."
    assert "Environment steps" in docs["total_timesteps"]


def test_yaml_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("learning_rate: 0.01\nhidden: [8, 8]\n")
    cfg = build_config(AConfig, load_config_file(p), algo="a")
    assert cfg.learning_rate == 0.01 and cfg.hidden == (8, 8)


def test_malformed_yaml_names_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("learning_rate: 0.01\nhidden: [8, 8\n")
    with pytest.raises(ConfigError, match=r"malformed at line \d+"):
        load_config_file(p)


def test_yaml_must_be_mapping_and_safe(tmp_path):
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="must hold a mapping"):
        load_config_file(p)
    q = tmp_path / "evil.yaml"
    q.write_text("x: !!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(ConfigError, match="malformed"):
        load_config_file(q)


def test_missing_file():
    with pytest.raises(ConfigError, match="does not exist"):
        load_config_file("/nonexistent/c.yaml")
