"""uav-sim's settings: the start position of its UAV (services/uav_sim/service.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from activeteleop.services.runtime.settings import SettingsError, load_checked
from activeteleop.services.uav_sim import service as uav_sim
from activeteleop.services.uav_sim.kinematics import UAVConfig


def test_by_default_the_uav_starts_at_rest_over_the_origin():
    s = uav_sim.UavSimSettings()
    assert (s.start_x, s.start_y) == (0.0, 0.0)
    uav = uav_sim.make_uav(uav_sim.check_settings(s))
    assert np.array_equal(uav.xy, [0.0, 0.0]) and not uav.velocity.any()


def test_the_uav_starts_where_the_settings_say_and_flies_from_there(tmp_path):
    path = tmp_path / "uav2.toml"
    path.write_text("[uav-sim]\nstart_x = 12.5\nstart_y = -4\n")
    s = load_checked(path, uav_sim.SERVICE, uav_sim.UavSimSettings(), uav_sim.check_settings)
    assert (s.start_x, s.start_y) == (12.5, -4.0)
    uav = uav_sim.make_uav(s)
    assert np.array_equal(uav.xy, [12.5, -4.0])
    assert np.array_equal(uav.position, [12.5, -4.0, UAVConfig().altitude])
    uav.command(np.array([1.0, 0.0]), 0.0)
    uav.step(0.0, 0.5)
    assert uav.xy == pytest.approx([13.0, -4.0])
    # the sensors measure around the start, with the noise of the same seed as at the origin
    gps = uav.measure_gps() - uav.position
    at_origin = uav_sim.make_uav(uav_sim.UavSimSettings())
    at_origin.command(np.array([1.0, 0.0]), 0.0)
    at_origin.step(0.0, 0.5)
    assert gps == pytest.approx(at_origin.measure_gps() - at_origin.position)


@pytest.mark.parametrize("field", ["start_x", "start_y"])
@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_a_start_that_is_not_finite_is_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"^uav-sim\.{field} must be a finite number, got "):
        uav_sim.check_settings(uav_sim.UavSimSettings(**{field: value}))


@pytest.mark.parametrize("field", ["start_x", "start_y"])
def test_a_start_in_a_file_that_is_not_a_finite_number_is_refused_naming_the_field(tmp_path,
                                                                                     field):
    path = tmp_path / "bad.toml"
    for value, message in (("inf", "must be a finite number, got inf"),
                           ("nan", "must be a finite number, got nan"),
                           ('"east"', "expected a number")):
        path.write_text(f"[uav-sim]\n{field} = {value}\n")
        with pytest.raises(SettingsError, match=rf"bad\.toml: uav-sim\.{field}: {message}"):
            load_checked(path, uav_sim.SERVICE, uav_sim.UavSimSettings(),
                         uav_sim.check_settings)


@pytest.mark.parametrize("hfov", [0.0, 180.0, 200.0])
def test_a_field_of_view_a_pinhole_cannot_have_is_refused(hfov):
    with pytest.raises(ValueError, match=r"uav-sim.hfov_deg must be in \(0, 180\) degrees"):
        uav_sim.check_settings(uav_sim.UavSimSettings(hfov_deg=hfov))
