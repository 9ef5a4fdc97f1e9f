"""Coulomb contact friction (issue 15): environment key, tangential rows, forward solve.

References are closed forms derived here (stick/slip threshold of a rod on a plane, the
capstan ratio of a flexible rod through an arc) and the frictionless limit (mu = 0 must
give the frictionless path's arrays bit for bit, as the issue demands).
"""
from __future__ import annotations

import numpy as np
import pytest

from catheter_drake.geometry.environment import load_environment
from catheter_drake.yamlio import ConfigError

TUBE_ENV = """name: t
tube:
  centreline:
    start: [0, 0, 0]
    direction: [1, 0, 0]
    up: [0, 0, 1]
    pieces:
      - {kind: straight, length: 0.1}
  inner_radius: 0.014
  friction: TUBE_MU
obstacles:
  - {kind: plane, point: [0, 0, -0.01], normal: [0, 0, 1], friction: OB_MU}
"""


def _env_file(tmp_path, tube_mu="0.2", ob_mu="0.5"):
    f = tmp_path / "env.yaml"
    f.write_text(TUBE_ENV.replace("TUBE_MU", tube_mu).replace("OB_MU", ob_mu))
    return f


def test_friction_key_on_tube_and_obstacles(tmp_path):
    env = load_environment(_env_file(tmp_path))
    assert env.friction.tolist() == [0.2, 0.5] and env.frictional
    f = tmp_path / "nofric.yaml"
    f.write_text(TUBE_ENV.replace("  friction: TUBE_MU\n", "").replace(", friction: OB_MU", ""))
    env = load_environment(f)
    assert env.friction.tolist() == [0.0, 0.0] and not env.frictional


@pytest.mark.parametrize("where", ["tube", "obstacle"])
@pytest.mark.parametrize("value, shown", [(".nan", "nan"), (".inf", "inf"), ("-0.1", "-0.1"), ("3", "3"),
                                          ("rough", "rough")])
def test_bad_friction_names_file_field_and_value(tmp_path, where, value, shown):
    f = _env_file(tmp_path, *((value, "0.1") if where == "tube" else ("0.1", value)))
    field = "tube.friction" if where == "tube" else "obstacles[0].friction"
    with pytest.raises(ConfigError) as e:
        load_environment(f)
    msg = str(e.value)
    assert str(f) in msg and field in msg and shown in msg, msg
