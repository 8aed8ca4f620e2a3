"""Settings validation: every bad value is a ConfigError naming the key and the value."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from gflqr_cas.config import Config, ConfigError, config_from_dict, load_config


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"simm": {"dt": 0.01}}, "unknown section [simm]"),
        ({"sim": {"dtt": 0.01}}, "unknown setting 'dtt' in [sim]"),
        ({"sim": {"tol": math.inf}}, "[sim] tol must be finite, got inf"),
        ({"sim": {"tol": 2.0}}, "[sim] tol must be at most 1.0"),
        ({"lqr": {"r": math.nan}}, "[lqr] r must be finite, got nan"),
        ({"lqr": {"care_tol": math.nan}}, "[lqr] care_tol must be finite, got nan"),
        ({"lqr": {"care_tol": 0.0}}, "[lqr] care_tol must be positive, got 0.0"),
        ({"sim": {"dt": 100}}, "[sim] dt must be at most 0.1 s (RK4 step), got 100.0"),
        ({"sim": {"dt": 0.05, "t_max": 0.01}}, "[sim] dt = 0.05 must not exceed t_max = 0.01"),
        ({"sim": {"t_max": math.inf}}, "[sim] t_max must be finite, got inf"),
        ({"sim": {"t_max": 1e300}}, "t_max = 1e+300 with dt = 0.0167 is more than 1000000 steps"),
        ({"plant": {"gravity": "abc"}}, "[plant] gravity must be a list of numbers, got 'abc'"),
        ({"plant": {"gravity": [0, "g", 0]}}, "[plant] gravity[1] must be a number, got 'g'"),
        ({"plant": {"gravity": [0, math.nan, 0]}}, "[plant] gravity must be finite"),
        ({"plant": {"tau_max": [1.0, 0.0]}}, "[plant] tau_max must be positive"),
        ({"cases": {"starts": [[0.0]]}}, "[cases] starts[0] must have at least 2 numbers"),
        ({"cases": {"starts": [[0.0, math.inf]]}}, "[cases] starts must be finite"),
        ({"cases": {"theta1_targets": "0, 45"}}, "[cases] theta1_targets must be a list"),
        ({"cases": {"theta2_targets": []}}, "[cases] theta2_targets must not be empty"),
        ({"lqr": {"q_log10_min": -math.inf}}, "[lqr] q_log10_min must be finite, got -inf"),
        ({"lqr": {"q_log10_max": 40.0}}, "[lqr] q_log10_max must be within ±12"),
        ({"lqr": {"warm_iterations": -1}}, "[lqr] warm_iterations must be in 0..1000, got -1"),
        ({"sim": 3}, "[sim] must be a table, got 3"),
    ],
)
def test_bad_values_are_refused_by_name(data: dict, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    assert message in str(info.value)


def test_good_values_pass_and_other_tables_are_left_alone() -> None:
    cfg = config_from_dict({"sim": {"dt": 0.01, "t_max": 5}, "train": {"seed": 3}})
    assert cfg.sim.dt == 0.01 and cfg.sim.t_max == 5.0
    assert config_from_dict(Config().to_dict()) == Config()
    assert Config().sim.max_steps == 599


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xff\xfe[sim]\n", "is not UTF-8 text"),
        (b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n", "config file"),
        (b"[sim\n", "is not valid TOML"),
        (b"[sim]\ntol = inf\n", "[sim] tol must be finite, got inf"),
    ],
    ids=["non-utf8", "deep", "not-toml", "value"],
)
def test_bad_files_name_the_file(tmp_path: Path, content: bytes, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_bytes(content)
    with pytest.raises(ConfigError) as info:
        load_config(p)
    assert str(p) in str(info.value) and message in str(info.value)
