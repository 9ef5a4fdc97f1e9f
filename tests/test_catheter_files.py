"""Catheter model files: the shipped one loads and means what it says; bad files are rejected
with an error naming the file, the field, the value and the rule."""
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from catheter_drake.fem.catheter import Sections, load_catheter
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.yamlio import ConfigError

MODELS = Path(__file__).resolve().parents[1] / "models"
PAPER = MODELS / "catheters" / "paper_catheter.yaml"


def test_paper_catheter_is_like_the_papers():
    spec = load_catheter(PAPER)
    assert {s.outer_diameter for s in spec.segments} == {0.007}
    assert len(spec.cables) == 4
    angles = sorted(c.angle % (2 * math.pi) for c in spec.cables)
    assert np.allclose(np.diff(angles), math.pi / 2, atol=1e-6)
    shaft, bend = spec.segments
    assert shaft.youngs_modulus > 10 * bend.youngs_modulus
    # "About 1 N bends the bending section by about 90 degrees": kappa = T r / EI (tendon
    # closed form) over the section's length.
    EI = bend.youngs_modulus * bend.section()["I"]
    theta = 1.0 * spec.cables[0].offset_radius * bend.length / EI
    assert theta == pytest.approx(math.pi / 2, rel=0.02)


def test_paper_catheter_bends_about_90_degrees_with_1_N():
    """The FE model of the shipped file, bending section alone (tendon anchored at the tip)."""
    model = FEModel.from_files(PAPER)
    first_bend_node = model.spec.elements_per_segment()[0]
    r = model.solve(model.rest_state(), Inputs(cable_tensions=[0, 0, 0, 1.0]), tol=1e-9)
    assert r.converged
    t0 = r.state.R[first_bend_node][:, 0]
    t1 = r.state.R[-1][:, 0]
    bend = math.degrees(math.acos(np.clip(t0 @ t1, -1, 1)))
    assert 75 < bend < 95  # 90 deg less the 4.5 % axial shortening, as the file says


def write(tmp_path, data, name="bad.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def base():
    return yaml.safe_load(PAPER.read_text())


@pytest.mark.parametrize("mutate, field, value, rule", [
    (lambda d: d["segments"][1].update(youngs_modulus=-3.0), "segments[1].youngs_modulus", "-3.0", "must be > 0"),
    (lambda d: d["segments"][0].update(length=0.0), "segments[0].length", "0.0", "zero-length"),
    (lambda d: d.update(colour="red"), "colour", "'red'", "unknown key in CatheterSpec"),
    (lambda d: d["cables"][2].update(offset_radius=0.004), "cables[2].offset_radius", "0.004",
     "must lie inside the wall"),
    (lambda d: d["cables"][0].update(offset_radius=0.001), "cables[0].offset_radius", "0.001",
     "must lie inside the wall"),
    (lambda d: d["segments"][0].update(inner_diameter=0.008), "segments[0].inner_diameter", "0.008",
     "must be >= 0 and < outer_diameter"),
    (lambda d: d["segments"][0].update(shear_modulus=1e6), "segments[0].poisson_ratio", "0.45",
     "exactly one of poisson_ratio and shear_modulus"),
    (lambda d: d["cables"][1].update(last_node=500), "cables[1].last_node", "500", "must index a node"),
    (lambda d: d["cables"][1].update(name="cable_1"), "cables[1].name", "'cable_1'", "unique"),
    (lambda d: d.update(nodes=2), "nodes", "2", "must be >= number of segments + 1"),
    (lambda d: d.update(nodes="many"), "nodes", "'many'", "must be an integer"),
    (lambda d: d.update(base_position=[0, 0]), "base_position", "[0.0, 0.0]", "3 numbers"),
])
def test_bad_catheter_files_name_file_field_value_rule(tmp_path, mutate, field, value, rule):
    d = base()
    mutate(d)
    p = write(tmp_path, d)
    with pytest.raises(ConfigError) as e:
        load_catheter(p)
    msg = str(e.value)
    assert msg.startswith(str(p)), msg
    assert f"{field} = {value}" in msg, msg
    assert rule in msg, msg


def test_non_finite_number_is_rejected(tmp_path):
    p = tmp_path / "nan.yaml"
    p.write_text(PAPER.read_text().replace("youngs_modulus: 7.0e5", "youngs_modulus: .nan"))
    with pytest.raises(ConfigError, match=r"segments\[1\]\.youngs_modulus = nan: must be a finite number"):
        load_catheter(p)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot be read"):
        load_catheter(tmp_path / "missing.yaml")
    p = tmp_path / "broken.yaml"
    p.write_text("name: x\nsegments: [\n")
    with pytest.raises(ConfigError, match=r"broken.yaml: is not valid YAML at line"):
        load_catheter(p)


def test_sections_follow_the_file():
    spec = load_catheter(PAPER)
    sec = Sections.from_spec(spec)
    assert len(sec.L0) == spec.nodes - 1
    assert sec.L0.sum() == pytest.approx(0.2, rel=1e-12)
    n_shaft = spec.elements_per_segment()[0]
    I = math.pi / 64 * (0.007 ** 4 - 0.003 ** 4)
    assert sec.C_kappa[0, 1] == pytest.approx(2.1e7 * I, rel=1e-12)
    assert sec.C_kappa[n_shaft, 1] == pytest.approx(7.0e5 * I, rel=1e-12)
