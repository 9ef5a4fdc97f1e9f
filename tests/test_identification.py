"""Stiffness identification: the deflection model against the closed form of a two-segment
cantilever, recovery of planted moduli (noise-free and with tracker noise), bad inputs."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from catheter_drake.fem.catheter import load_catheter
from catheter_drake.geometry.environment import load_environment
from catheter_drake.identification import LoadCase, identify_stiffness, scaled_catheter, tip_deflections

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def spec():
    # 41 nodes (5 mm elements): the fit is the same problem as with 101, five times cheaper
    return dataclasses.replace(load_catheter(MODELS / "catheters" / "paper_catheter.yaml"), nodes=41)


@pytest.fixture(scope="module")
def sheath():
    return load_environment(MODELS / "environments" / "calibration_sheath.yaml")


def cases_for(protrusions_mm, force=0.01):
    # paper_catheter: base at x = -0.195 m, length 0.2 m, so the tip is at x = 0.005 + insertion
    return [LoadCase(p * 1e-3 - 0.005, (0.0, 0.0, -force)) for p in protrusions_mm]


def test_free_cantilever_deflection_matches_the_two_segment_closed_form(spec):
    """No sheath: the whole catheter is a cantilever from its base; a small lateral tip
    force F gives w = F [(L^3 - L_b^3) / (3 EI_s) + L_b^3 / (3 EI_b)] + shear terms."""
    F = 1e-4
    d = tip_deflections(spec, None, [LoadCase(0.0, (0.0, 0.0, -F))])[0]
    shaft, bend = spec.segments
    Ls, Lb = shaft.length, bend.length
    L = Ls + Lb
    sec_s, sec_b = shaft.section(), bend.section()
    EIs, EIb = shaft.youngs_modulus * sec_s["I"], bend.youngs_modulus * sec_b["I"]

    def kGA(seg, sec):
        return sec["k"] * seg.youngs_modulus / (2 * (1 + seg.poisson_ratio)) * sec["A"]

    w = F * ((L ** 3 - Lb ** 3) / (3 * EIs) + Lb ** 3 / (3 * EIb)) + F * (Ls / kGA(shaft, sec_s) + Lb / kGA(bend, sec_b))
    assert -d[2] == pytest.approx(w, rel=1e-4)  # (measured: 1e-6)
    assert abs(d[1]) < 1e-9


def test_identification_recovers_planted_moduli_without_noise(spec, sheath):
    cases = cases_for((20, 40, 70, 100))
    truth = {"shaft": 0.8, "bending_section": 1.2}
    meas = tip_deflections(scaled_catheter(spec, truth), sheath, cases)
    fit = identify_stiffness(spec, sheath, cases, meas)
    for k, v in truth.items():
        assert fit.scales[k] == pytest.approx(v, rel=1e-5), fit
    assert fit.rms < 1e-9


def test_identification_with_tracker_noise_is_within_its_reported_uncertainty(spec, sheath):
    """Aurora-like noise (0.3 mm 3D RMS), 200 frames averaged per load state: the planted
    factors lie within 4 reported standard deviations, which are below 3 %."""
    cases = cases_for((20, 40, 70, 100))
    truth = {"shaft": 1.25, "bending_section": 0.85}
    true = tip_deflections(scaled_catheter(spec, truth), sheath, cases)
    rng = np.random.default_rng(5)
    sigma, frames = 3e-4 / math.sqrt(3), 200
    meas = true + (rng.normal(0, sigma, (len(cases), frames, 3)).mean(1)
                   - rng.normal(0, sigma, (len(cases), frames, 3)).mean(1))
    fit = identify_stiffness(spec, sheath, cases, meas)
    for k, v in truth.items():
        assert fit.std[k] < 0.03 * v
        assert abs(fit.scales[k] - v) <= 4 * fit.std[k], (k, fit.scales[k], v, fit.std[k])


def test_a_single_protrusion_fixes_only_the_segment_it_bends(spec, sheath):
    """Identifying the bending section alone from a 20 mm protrusion (only it leaves the
    sheath) recovers it whatever the shaft is (the shaft is held by the sheath)."""
    cases = cases_for((20,))
    for shaft in (0.7, 1.4):
        meas = tip_deflections(scaled_catheter(spec, {"shaft": shaft, "bending_section": 1.3}), sheath, cases)
        fit = identify_stiffness(spec, sheath, cases, meas, segments=["bending_section"])
        assert fit.scales["bending_section"] == pytest.approx(1.3, rel=0.03), (shaft, fit.scales)


@pytest.mark.parametrize("kw, match", [
    (dict(cases=[]), "at least one LoadCase"),
    (dict(cases=[LoadCase(0.0, (0.0, 0.0, 0.0))]), r"cases\[0\]\.force"),
    (dict(measured=np.zeros((2, 3))), "measured must be finite with shape"),
    (dict(segments=["tip"]), "'tip' is not a segment"),
    (dict(bounds=(1.0, 2.0)), "bounds"),
])
def test_bad_inputs_are_named(spec, sheath, kw, match):
    args = dict(cases=cases_for((20,)), measured=np.zeros((1, 3)))
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        identify_stiffness(spec, sheath, args.pop("cases"), args.pop("measured"), **args)


def test_identified_catheter_file_loads_with_the_scaled_moduli(tmp_path):
    from catheter_drake.cli.identify_stiffness import write_catheter
    nominal = MODELS / "catheters" / "paper_catheter.yaml"
    out = write_catheter(nominal, {"bending_section": 1.25}, tmp_path / "c.yaml", "test")
    a, b = load_catheter(nominal), load_catheter(out)
    assert b.name == "paper_catheter_identified"
    assert b.segments[0].youngs_modulus == a.segments[0].youngs_modulus
    assert b.segments[1].youngs_modulus == pytest.approx(1.25 * a.segments[1].youngs_modulus, rel=1e-15)
    assert [dataclasses.replace(s, youngs_modulus=0) for s in a.segments] == \
        [dataclasses.replace(s, youngs_modulus=0) for s in b.segments]
    assert a.cables == b.cables and a.nodes == b.nodes


@pytest.mark.parametrize("text, field, rule", [
    ("cases:\n  - {insertion: 0.015, force: [0, 0, -0.01], deflection: [0, 0, -1.26]}\n",
     "cases[0].deflection", "metres, not mm"),
    ("cases:\n  - {insertion: 0.015, force: [0, 0, 0], deflection: [0, 0, -0.001]}\n",
     "cases[0].force", "non-zero"),
    ("cases:\n  - {insertion: 0.015, force: [0, -0.01], deflection: [0, 0, -0.001]}\n",
     "cases[0].force", "3 items"),
    ("cases:\n  - {insertion: 0.015, load: [0, 0, -0.01], deflection: [0, 0, -0.001]}\n",
     "cases[0].load", "unknown key"),
    ("cases: []\n", "cases", "at least one"),
])
def test_bad_calibration_data_files_name_file_field_and_value(tmp_path, text, field, rule):
    from catheter_drake.identification import load_calibration_data
    from catheter_drake.yamlio import ConfigError
    p = tmp_path / "cal.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_calibration_data(p)
    msg = str(e.value)
    assert str(p) in msg and f": {field} = " in msg and rule in msg, msg


def test_calibration_data_file_round_trip(tmp_path, spec, sheath):
    """The format the tool writes for its virtual experiment loads back into the same
    cases and deflections, and fits to the same scales."""
    import yaml
    from catheter_drake.identification import load_calibration_data
    cases = cases_for((20, 70))
    meas = tip_deflections(scaled_catheter(spec, {"bending_section": 1.1}), sheath, cases)
    p = tmp_path / "cal.yaml"
    p.write_text(yaml.safe_dump(dict(cases=[dict(insertion=c.insertion, force=list(c.force), deflection=d.tolist())
                                            for c, d in zip(cases, meas)])))
    data = load_calibration_data(p)
    assert data.load_cases() == cases
    assert np.array_equal(data.deflections(), meas)
    fit = identify_stiffness(spec, sheath, data.load_cases(), data.deflections(), segments=["bending_section"])
    assert fit.scales["bending_section"] == pytest.approx(1.1, rel=1e-5)


def test_tool_reports_a_bad_data_file_and_exits_2(tmp_path, capsys):
    from catheter_drake.cli.identify_stiffness import main
    p = tmp_path / "cal.yaml"
    p.write_text("cases:\n  - {insertion: 0.015, force: [0, 0, -0.01], deflection: [0, 0, -1.2]}\n")
    assert main(["contact_force_rod", "--out", str(tmp_path), "--measured", str(p)]) == 2
    err = capsys.readouterr().err
    assert f"error: {p}: cases[0].deflection = [0.0, 0.0, -1.2]" in err
    assert not list(tmp_path.glob("*_identified.*"))  # nothing written from bad data
