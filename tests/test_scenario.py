"""Scenario files: bundled roe1-3, round trips, overrides and one-line validation errors."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from spacepose.errors import ConfigError
from spacepose.orbits import MU_EARTH
from spacepose.simulation import (
    box_inertia,
    list_scenarios,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_toml,
    with_overrides,
)

TABLE2 = {
    "roe1": [0.0, -10.0, 0.0, 0.0, 0.0, 0.0],
    "roe2": [0.0, -5.0, 0.3, 0.0, -0.3, 0.0],
    "roe3": [-0.15, -3.75, 0.225, 0.0, -0.225, 0.0],
}


@pytest.fixture(scope="module")
def roe3():
    return load_scenario("roe3")


@pytest.fixture()
def base(roe3):
    return copy.deepcopy(roe3.to_dict())


def _error(d, **kw) -> str:
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(d, **kw)
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


# ---- bundled scenarios ------------------------------------------------------------------------
def test_list_and_load_bundled():
    assert list_scenarios() == [
        "intermediate_axis",
        "nutating_spin",
        "roe1",
        "roe2",
        "roe3",
        "tumble_box",
    ]
    for name, roe in TABLE2.items():
        s = load_scenario(name)
        assert s.name == name
        np.testing.assert_array_equal(s.target.roe_m.as_array(), roe)
        o = s.servicer.orbit
        assert (o.a_m, o.e, o.i_deg, o.raan_deg, o.argp_deg, o.mean_anomaly_deg) == (
            7078100.0,
            0.001,
            98.2,
            189.9,
            0.0,
            0.0,
        )
        # q(0) = [0.707, 0.707, 0, 0] normalised on load; omega = [3, 0, 0] deg/s
        np.testing.assert_allclose(s.target.attitude.q_s_t, [2**-0.5, 2**-0.5, 0, 0], atol=1e-15)
        np.testing.assert_allclose(s.target.attitude.omega_t0, np.radians([3.0, 0, 0]))
        # Table 3
        assert s.measurements.pixel_noise_px == 5.0 and s.measurements.lines == 4
        assert s.filter.position_error_m == (0.1, 0.1, 0.1)
        assert s.filter.attitude_error_deg == (1.0, 1.0, 10.0)
        assert s.filter.velocity_error_m_s == (1.0, 1.0, 1.0)
        assert s.filter.omega_error_deg_s == (0.6, 0.6, 0.6)
        # one orbit when duration_s is omitted
        assert s.duration_is_period
        assert s.duration_s == pytest.approx(2 * math.pi * math.sqrt(7078100.0**3 / MU_EARTH))
        assert s.n_steps == 5927 and s.times[-1] == 5926.0
        assert s.truth.gravity_degree == 40 and s.truth.drag and s.truth.srp and s.truth.sun_moon


def test_path_loads_like_name(tmp_path, roe3):
    from importlib import resources

    text = resources.files("spacepose").joinpath("scenarios/roe3.toml").read_text()
    p = tmp_path / "copy.toml"
    p.write_text(text)
    assert load_scenario(p) == roe3
    assert load_scenario(str(p)) == roe3


def test_unknown_scenario_name_suggests():
    with pytest.raises(ConfigError, match=r"unknown scenario 'roe4'.*did you mean 'roe\d'"):
        load_scenario("roe4")
    with pytest.raises(ConfigError, match="scenario file not found"):
        load_scenario("does/not/exist.toml")


def test_invalid_toml_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("name = \n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_scenario(p)


def test_error_in_file_names_file_and_field(tmp_path, base):
    text = scenario_to_toml(scenario_from_dict(base)).replace("interval_s = 1.0", "interval_s = -1")
    p = tmp_path / "neg.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_scenario(p)
    assert str(exc.value).endswith("measurements.interval_s must be > 0, got -1")
    assert "neg.toml" in str(exc.value)


def test_toml_round_trip(tmp_path, roe3):
    s = with_overrides(roe3, {"outages.intervals_s": [[100.0, 200.0]], "duration_s": 600.0})
    p = save_scenario(s, tmp_path / "out.toml")
    assert load_scenario(p) == s
    assert load_scenario(save_scenario(roe3, tmp_path / "r3.toml")) == roe3


def test_defaults_of_a_minimal_file():
    d = {
        "name": "minimal",
        "epoch": "2011-06-01T00:00:00Z",
        "servicer": {
            "orbit": {
                "a_m": 7078100.0,
                "e": 0.001,
                "i_deg": 98.2,
                "raan_deg": 189.9,
                "argp_deg": 0,
                "mean_anomaly_deg": 0,
            }
        },
        "target": {
            "roe_m": dict(
                zip(("da", "dlambda", "dex", "dey", "dix", "diy"), TABLE2["roe1"], strict=True)
            ),
            "attitude": {"q_s_t": [1, 0, 0, 0], "omega_deg_s": [0, 0, 1]},
        },
    }
    s = scenario_from_dict(d)
    assert s.step_s == 1.0 and s.camera.preset == "prisma"
    assert s.camera.boresight_rtn == (0.0, -1.0, 0.0)
    assert s.target.spacecraft.model == "tango" and s.target.spacecraft.mass_kg == 40.0
    assert s.target.spacecraft.inertia_from_box
    np.testing.assert_allclose(
        s.target.spacecraft.inertia, box_inertia(40.0, (0.56, 0.55, 0.30)), rtol=1e-15
    )
    np.testing.assert_allclose(
        np.diag(s.target.spacecraft.inertia), [1.30833, 1.34533, 2.05367], atol=1e-5
    )
    assert s.servicer.spacecraft.mass_kg == 150.0
    assert s.outages.intervals_s == () and s.filter.dynamics == "keplerian"


# ---- overrides ----------------------------------------------------------------------------------
def test_with_overrides(roe3):
    s = with_overrides(roe3, {"measurements.pixel_noise_px": 10, "truth": {"drag": False}})
    assert s.measurements.pixel_noise_px == 10.0 and not s.truth.drag
    assert s.truth.srp and s.servicer == roe3.servicer
    assert roe3.measurements.pixel_noise_px == 5.0  # the original is untouched
    assert roe3.with_overrides({"filter.dynamics": "j2"}).filter.dynamics == "j2"
    # the default one-orbit duration follows an overridden orbit
    s2 = with_overrides(roe3, {"servicer.orbit.a_m": 7000e3})
    assert s2.duration_s == pytest.approx(2 * math.pi * math.sqrt(7000e3**3 / MU_EARTH))
    with pytest.raises(
        ConfigError, match=r"unknown field 'measurements.pixel_noise'.*pixel_noise_px"
    ):
        with_overrides(roe3, {"measurements.pixel_noise": 10})
    with pytest.raises(ConfigError, match="measurements.lines must be an integer"):
        with_overrides(roe3, {"measurements.lines": 2.5})
    with pytest.raises(ConfigError, match="is a value"):
        with_overrides(roe3, {"step_s.x": 1})


def test_measurement_times_and_outages(roe3):
    s = with_overrides(
        roe3, {"measurements.interval_s": 3.0, "outages.intervals_s": [[10.0, 20.0]]}
    )
    t = s.measurement_times
    assert t[0] == 3.0 and np.all(np.diff(t) % 3.0 == 0)
    assert not np.any((t >= 10.0) & (t <= 20.0)) and 21.0 in t
    np.testing.assert_array_equal(s.outages.mask([9.0, 10.0, 20.0, 20.5]), [0, 1, 1, 0])


def test_camera_pointing(roe3):
    R = roe3.camera.R_rtn_c
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0, -1, 0])  # C3 = boresight = -T
    np.testing.assert_allclose(R[:, 1], [0, 0, 1])  # C2 = image down = +N
    np.testing.assert_allclose(R[:, 0], [1, 0, 0])  # C1 = +R
    s = with_overrides(
        roe3, {"camera.boresight_rtn": [0, 2, 0], "camera.image_down_rtn": [-1, 1, 0]}
    )
    np.testing.assert_allclose(s.camera.R_rtn_c[:, 2], [0, 1, 0])
    np.testing.assert_allclose(s.camera.R_rtn_c[:, 1], [-1, 0, 0])
    assert roe3.camera.load().width == 752


def test_explicit_camera_fields(base):
    base["camera"] = {
        "width": 640,
        "height": 480,
        "focal_length_m": 0.02,
        "pixel_pitch_m": 1e-5,
        "boresight_rtn": [0, -1, 0],
    }
    s = scenario_from_dict(base)
    cam = s.camera.load()
    assert s.camera.preset is None and cam.width == 640 and cam.K[0, 0] == pytest.approx(2000.0)
    base["camera"]["preset"] = "prisma"
    assert "cannot be combined" in _error(base)


# ---- validation errors --------------------------------------------------------------------------
def test_missing_required_fields(base):
    del base["servicer"]["orbit"]["a_m"]
    assert _error(base) == "missing required field 'servicer.orbit.a_m'"


@pytest.mark.parametrize(
    "path, expected",
    [
        ("name", "missing required field 'name'"),
        ("epoch", "missing required field 'epoch'"),
        ("target.attitude", "missing required field 'target.attitude'"),
        ("target.roe_m.dey", "missing required field 'target.roe_m.dey'"),
        ("target.attitude.omega_deg_s", "missing required field 'target.attitude.omega_deg_s'"),
    ],
)
def test_missing_fields_named(base, path, expected):
    *parents, leaf = path.split(".")
    node = base
    for p in parents:
        node = node[p]
    del node[leaf]
    assert _error(base) == expected


def test_misspelled_field_suggests_closest(base):
    base["measurements"]["intervl_s"] = base["measurements"].pop("interval_s")
    assert _error(base) == "unknown field 'measurements.intervl_s' (did you mean 'interval_s'?)"
    base["measurements"]["interval_s"] = base["measurements"].pop("intervl_s")
    base["truth"]["gravity_degre"] = 40
    assert "did you mean 'gravity_degree'" in _error(base)
    base["truth"].pop("gravity_degre")
    base["servicr"] = {}
    assert "unknown field 'servicr' (did you mean 'servicer'?)" == _error(base)


@pytest.mark.parametrize(
    "path, value, fragment",
    [
        ("measurements.lines", "four", "measurements.lines must be an integer, got 'four' (str)"),
        ("measurements.lines", 4.0, "measurements.lines must be an integer"),
        ("measurements.pixel_noise_px", "5", "measurements.pixel_noise_px must be a number"),
        ("measurements.pixel_noise_px", True, "measurements.pixel_noise_px must be a number"),
        ("truth.drag", 1, "truth.drag must be true or false"),
        ("truth.gravity_model", "EGM96", "truth.gravity_model must be one of"),
        ("filter.dynamics", "J2", "did you mean 'j2'"),
        ("filter.position_error_m", [0.1, 0.1], "filter.position_error_m must be a list of 3"),
        ("filter.attitude_error_deg", [1, -1, 10], "must be >= 0 element-wise"),
        ("camera.boresight_rtn", [0, 0, 0], "camera.boresight_rtn must be a non-zero vector"),
        ("camera.image_down_rtn", [0, -2, 0], "must not be parallel to camera.boresight_rtn"),
        ("servicer.orbit.e", 1.2, "servicer.orbit.e must be < 1, got 1.2"),
        ("servicer.orbit.a_m", 6000e3, "inside the Earth"),
        ("servicer.orbit.i_deg", 0.0, "equatorial"),
        ("servicer.spacecraft.mass_kg", 0.0, "servicer.spacecraft.mass_kg must be > 0, got 0.0"),
        ("target.spacecraft.cd", -2.2, "target.spacecraft.cd must be >= 0, got -2.2"),
        ("target.spacecraft.inertia_kg_m2", [1, 1, 3], "triangle inequality"),
        ("target.spacecraft.inertia_kg_m2", [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]], "symmetric"),
        ("target.spacecraft.inertia_kg_m2", [1, 2], "3 principal moments or a 3x3 matrix"),
        ("target.attitude.q_s_t", [0, 0, 0, 0], "target.attitude.q_s_t must be a unit quaternion"),
        ("target.attitude.q_s_t", [1, 1, 0, 0], "got |q| = 1.41421"),
        ("target.attitude.q_s_t", [1, 0, 0], "target.attitude.q_s_t must be a list of 4 numbers"),
        ("target.roe_m.dlambda", float("nan"), "target.roe_m.dlambda must be finite"),
        ("truth.gravity_degree", 1, "truth.gravity_degree must be 0 (point mass) or >= 2"),
        ("truth.gravity_degree", 200, "truth.gravity_degree must be <= 180"),
        ("truth.integrator_step_s", 0.0, "truth.integrator_step_s must be > 0, got 0.0"),
        ("measurements.interval_s", -1, "measurements.interval_s must be > 0, got -1"),
        ("measurements.interval_s", 0.0, "measurements.interval_s must be > 0, got 0.0"),
        ("measurements.interval_s", 1.5, "must be a positive multiple of step_s"),
        ("measurements.seed", -1, "measurements.seed must be >= 0, got -1"),
        ("step_s", 0, "step_s must be > 0, got 0"),
        ("duration_s", -5.0, "duration_s must be > 0, got -5.0"),
        ("duration_s", 0.5, "duration_s must be >= step_s"),
        ("epoch", "yesterday", "epoch must be an ISO 8601 UTC time"),
        ("epoch", "2011-06-01T00:00:00+02:00", "epoch must be in UTC"),
        ("epoch", 2011, "epoch must be a string"),
        ("outages.intervals_s", [[20.0, 10.0]], "outages.intervals_s[0] must satisfy 0 <= t0 < t1"),
        ("outages.intervals_s", [[1.0]], "outages.intervals_s[0] must be a list of 2 numbers"),
        ("outages.intervals_s", 5, "outages.intervals_s must be a list of [t0, t1] pairs"),
        ("servicer.orbit", 3, "servicer.orbit must be a table"),
    ],
)
def test_invalid_values_name_the_field(base, path, value, fragment):
    *parents, leaf = path.split(".")
    node = base
    for p in parents:
        node = node[p]
    node[leaf] = value
    assert fragment in _error(base)


def test_collocated_target_rejected(base):
    base["target"]["roe_m"] = dict.fromkeys(("da", "dlambda", "dex", "dey", "dix", "diy"), 0.0)
    assert "collocated" in _error(base)


def test_unknown_camera_and_model_names(base):
    base["camera"]["preset"] = "hubble"
    msg = _error(base)
    assert "unknown camera 'hubble'" in msg
    base["camera"]["preset"] = "prisma"
    base["target"]["spacecraft"]["model"] = "envisat"
    assert "unknown model 'envisat'" in _error(base)
    # without the asset check the names are kept for later
    assert scenario_from_dict(base, check_assets=False).target.spacecraft.model == "envisat"


def test_epoch_normalised(base):
    base["epoch"] = "2011-06-01T00:00:00.250"
    s = scenario_from_dict(base)
    assert s.epoch == "2011-06-01T00:00:00.25Z"
    assert s.epoch_datetime.microsecond == 250000 and s.epoch_datetime.utcoffset().seconds == 0


def test_scenario_is_frozen(roe3):
    with pytest.raises(AttributeError):
        roe3.step_s = 2.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        roe3.measurements.lines = 5  # type: ignore[misc]


def test_filter_tuning_round_trips_and_euler_options_are_checked(tmp_path, roe3):
    """Every [filter] field survives save/load (iterations and rate_model were once dropped)."""
    from spacepose.analysis.run import settings_from_scenario

    s = with_overrides(
        roe3,
        {
            "filter.iterations": 3,
            "filter.attitude_dynamics": "euler",
            "filter.inertia_kg_m2": [1.3, 1.4, 2.0],
        },
    )
    path = tmp_path / "s.toml"
    save_scenario(s, path)
    s2 = load_scenario(path)
    assert s2 == s and s2.filter.iterations == 3
    np.testing.assert_array_equal(s2.filter.inertia_kg_m2, np.diag([1.3, 1.4, 2.0]))
    # a given inertia is the prior of the estimated one (the default) ...
    st = settings_from_scenario(s2)
    assert st.filter.estimate_inertia and st.filter.inertia_kg_m2 is None
    assert st.inertia_prior.source == "filter.inertia_kg_m2"
    np.testing.assert_array_equal(st.inertia_prior.inertia, np.diag([1.3, 1.4, 2.0]))
    # ... or, with estimate_inertia = false, the fixed value
    fixed = with_overrides(s2, {"filter.estimate_inertia": False})
    np.testing.assert_array_equal(
        settings_from_scenario(fixed).filter.inertia_tensor, np.diag([1.3, 1.4, 2.0])
    )
    # omitted: the prior is the model's own geometry, never the truth's
    e = with_overrides(roe3, {"filter.attitude_dynamics": "euler"})
    prior = settings_from_scenario(e).inertia_prior
    assert prior.source.startswith("model 'tango'")
    assert not np.allclose(
        np.asarray(prior.inertia) / np.trace(prior.inertia),
        roe3.target.spacecraft.inertia / np.trace(roe3.target.spacecraft.inertia),
    )
    with pytest.raises(ConfigError, match="estimate_inertia = false needs"):
        with_overrides(
            roe3, {"filter.attitude_dynamics": "euler", "filter.estimate_inertia": False}
        )
    s3 = with_overrides(
        roe3,
        {
            "filter.adaptive_noise": False,
            "filter.inertia_ratio_sigma": 0.1,
            "filter.inertia_axes_sigma_deg": 5.0,
            "filter.adapt_time_s": 100.0,
        },
    )
    assert scenario_from_dict(s3.to_dict()) == s3
    rel = with_overrides(
        roe3, {"filter.rate_model": "relative", "filter.attitude_dynamics": "constant_rate"}
    )
    assert scenario_from_dict(rel.to_dict()).filter.rate_model == "relative"
    for key, value, word in (
        ("filter.attitude_dynamics", "spin", "attitude_dynamics"),
        ("filter.inertia_kg_m2", [1.0, 0.0, 1.0], "inertia_kg_m2"),
        ("filter.inertia_kg_m2", [1.0, 2.0], "inertia_kg_m2"),
    ):
        with pytest.raises(ConfigError, match=word):
            with_overrides(roe3, {key: value})
    with pytest.raises(ConfigError, match="rate_model"):
        with_overrides(roe3, {"filter.attitude_dynamics": "euler", "filter.rate_model": "relative"})
