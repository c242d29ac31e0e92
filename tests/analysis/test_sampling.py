"""Sampled sliding modes: |s| = O(T) for first-order SMC, O(T^2) for super-twisting."""

from __future__ import annotations

import json

import pytest

import smc_design
from analysis.sampling import sampled_band
from smc_design.cli import main
from tests import DOUBLE_INTEGRATOR_MODEL

DOUBLE_INTEGRATOR = {
    "name": "double_integrator",
    "model": DOUBLE_INTEGRATOR_MODEL,
    "scenario": {
        "duration": 4.0,
        "dt": 0.001,
        "initial_state": [0.1, 0.0],
        "disturbance": {"u": "0.8*sin(2*t)"},
    },
}


@pytest.mark.parametrize(
    ("reaching", "slope"),
    [
        ({"law": "constant", "k": 2}, 1.0),
        ({"law": "super_twisting", "k1": 6, "k2": 20}, 2.0),
    ],
)
def test_the_band_of_s_scales_with_the_sample_time_as_the_order_of_the_law(reaching, slope):
    design = smc_design.load_design(
        {**DOUBLE_INTEGRATOR, "surfaces": [{"expr": "10*e1 + e2", "reaching": reaching}]}
    )
    band = sampled_band(design)
    assert band.slopes[0] == pytest.approx(slope, abs=0.15)
    assert [row[0] for row in band.band] == sorted(row[0] for row in band.band)


def test_bounds_band_json_and_refusals(capsys):
    assert main(["bounds", "paper_nsmc_sta", "--band", "0.001", "0.004", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["sampled_band"]["periods"] == [0.001, 0.004]
    assert all(s == pytest.approx(2.0, abs=0.15) for s in payload["sampled_band"]["slopes"])
    assert main(["bounds", "paper_nsmc_sta", "--band", "0.001"]) == 2
    assert "--band: give at least two distinct sample times > 0" in capsys.readouterr().err


def test_a_slope_is_never_fitted_on_one_sample_time(capsys):
    """Two equal sample times are one point: no slope can come from them."""
    assert main(["bounds", "paper_nsmc_sta", "--band", "0.002", "0.002"]) == 2
    err = capsys.readouterr().err
    assert "--band: give at least two distinct sample times > 0" in err
    assert "0.002, 0.002" in err


def test_a_slope_names_the_sample_times_it_was_fitted_on():
    design = smc_design.load_design(
        {
            **DOUBLE_INTEGRATOR,
            "surfaces": [{"expr": "10*e1 + e2", "reaching": {"law": "constant", "k": 2}}],
        }
    )
    band = sampled_band(design, [0.001, 0.002, 0.001])
    assert band.periods == (0.001, 0.002)
    assert band.fitted_on == [[0.001, 0.002]]
    assert band.to_dict()["fitted_on"] == [[0.001, 0.002]]


@pytest.mark.parametrize(
    ("periods", "words"),
    [
        (["0.0015", "0.003"], "--band: the sample time 0.0015 s does not fit the scenario"),
        (["1e-300", "0.001"], "--band: the sample time 1e-300 s does not fit the scenario"),
        (["0.001", "5"], "--band: the sample time 5 s leaves fewer than 20 controller updates"),
        (["0.001", "4.0"], "--band: the sample time 4 s leaves fewer than 20 controller"),
    ],
)
def test_a_sample_time_that_does_not_fit_names_band(tmp_path, capsys, periods, words):
    """These named scenario.duration, scenario.dt and scenario.sample_time, which the user
    never set; a period as long as the run gave a 'slope' from one controller update."""
    design = {
        **DOUBLE_INTEGRATOR,
        "surfaces": [{"expr": "10*e1 + e2", "reaching": {"law": "constant", "k": 2}}],
    }
    import tomlkit

    path = tmp_path / "double_integrator.toml"
    path.write_text(tomlkit.dumps(design))
    assert main(["bounds", str(path), "--band", *periods]) == 2
    assert words in capsys.readouterr().err
