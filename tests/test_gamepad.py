"""A gamepad as the virtual master's input, from a synthetic evdev event source (this machine has
no /dev/uinput, so no virtual device can be made; the mapping is tested behind the same
interface the input service feeds from python-evdev), and its force-feedback encoding."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.services.operator.gamepad import (
    ABS_RX,
    ABS_X,
    ABS_Y,
    BTN_SOUTH,
    BTN_TL,
    EV_ABS,
    EV_KEY,
    EV_REL,
    EV_SYN,
    MAPPINGS,
    REL_X,
    REL_Y,
    AxisRange,
    Gamepad,
    RelativeAxis,
    StickMapping,
    constant_effect,
    rumble_magnitude,
)
from activeteleop.services.operator.virtual_master import VirtualMaster


def report(pad: Gamepad, *events: tuple[int, int, int]) -> bool:
    """Feed one report (the events, then EV_SYN); True if the report completed."""
    for event in events:
        assert not pad.on_event(*event)
    return pad.on_event(EV_SYN, 0, 0)


def test_the_axis_range_has_a_dead_zone_and_full_scale_at_its_ends():
    axis = AxisRange(minimum=0, maximum=1000, flat=100)
    assert axis.normalise(500) == 0.0 and axis.normalise(590) == 0.0
    assert axis.normalise(1000) == 1.0 and axis.normalise(0) == -1.0
    assert axis.normalise(5000) == 1.0                         # beyond the range: clamped
    assert axis.normalise(800) == pytest.approx((300 - 100) / (500 - 100))


@pytest.mark.parametrize("bad", [dict(minimum=5, maximum=5), dict(flat=-1),
                                 dict(minimum=0, maximum=10, flat=5)])
def test_a_bad_axis_range_is_refused(bad):
    with pytest.raises(ValueError, match="AxisRange"):
        AxisRange(**bad)


def test_a_stick_pushed_up_and_right_with_the_dead_man_held_deflects_north_east():
    pad = Gamepad()
    assert report(pad, (EV_KEY, BTN_TL, 1), (EV_ABS, ABS_X, 32767), (EV_ABS, ABS_Y, -32768))
    np.testing.assert_allclose(pad.deflection(), np.array([1.0, 1.0]) / np.sqrt(2))


def test_nothing_counts_before_the_report_is_complete_and_the_dead_man_released_is_zero():
    pad = Gamepad()
    report(pad, (EV_KEY, BTN_TL, 1))
    assert not pad.on_event(EV_ABS, ABS_X, 20000)
    np.testing.assert_array_equal(pad.deflection(), [0.0, 0.0])   # no EV_SYN yet
    pad.on_event(EV_SYN, 0, 0)
    assert pad.deflection()[0] > 0.5
    report(pad, (EV_KEY, BTN_TL, 0))
    np.testing.assert_array_equal(pad.deflection(), [0.0, 0.0])


def test_other_axes_and_buttons_are_counted_and_ignored():
    pad = Gamepad(StickMapping(deadman_code=None))
    report(pad, (EV_ABS, ABS_RX, 30000), (EV_KEY, BTN_SOUTH, 1), (EV_ABS, ABS_X, -32768))
    assert pad.ignored == 2
    np.testing.assert_allclose(pad.deflection(), [-1.0, 0.0])


def test_a_synthetic_pilot_flies_the_virtual_master_east():
    """The events of a stick held east (with the dead-man) at 100 Hz drive the virtual master's
    F_h toward a stylus point east; letting go of the dead-man zeroes it."""
    pad, vm = Gamepad(), VirtualMaster()
    for k in range(10):
        report(pad, (EV_KEY, BTN_TL, 1), (EV_ABS, ABS_X, 32767), (EV_ABS, ABS_Y, 0))
        vm.set_input(0.01 * k, pad.deflection())
    f_h = vm.force(0.1, np.zeros(6), np.zeros(6), np.zeros(2))
    assert f_h[0] > 0 and f_h[1] == 0.0
    report(pad, (EV_KEY, BTN_TL, 0))
    vm.set_input(0.11, pad.deflection())
    assert np.all(vm.force(0.11, np.zeros(6), np.zeros(6), np.zeros(2)) == 0.0)


@pytest.mark.parametrize(("force", "direction"), [
    ((0.0, -1.0), 0x0000),     # south: the kernel's "down"
    ((-1.0, 0.0), 0x4000),     # west: "left"
    ((0.0, 1.0), 0x8000),      # north: "up"
    ((1.0, 0.0), 0xC000),      # east: "right"
])
def test_the_constant_effect_points_where_the_force_does(force, direction):
    d, level = constant_effect(np.array(force), 3.3)
    assert d == direction
    assert level == round(0x7FFF / 3.3)


def test_the_constant_effect_is_full_scale_at_the_peak_force_and_silent_at_zero():
    assert constant_effect(np.array([10.0, 0.0]), 3.3)[1] == 0x7FFF
    assert constant_effect(np.zeros(2), 3.3) == (0, 0)
    assert constant_effect(np.array([np.nan, 0.0]), 3.3) == (0, 0)
    assert rumble_magnitude(np.array([3.3, 0.0]), 3.3) == 0xFFFF
    assert rumble_magnitude(np.array([1.65, 0.0]), 3.3) == round(0.5 * 0xFFFF)
    assert rumble_magnitude(np.array([np.inf, 0.0]), 3.3) == 0


def test_a_3d_mouse_puck_pushed_forward_and_right_deflects_north_east():
    pad = Gamepad(MAPPINGS["spacemouse"])
    assert report(pad, (EV_REL, REL_X, 185), (EV_REL, REL_Y, -185))
    np.testing.assert_allclose(pad.deflection(), [0.5, 0.5], atol=1e-12)
    assert report(pad, (EV_REL, REL_X, 10), (EV_REL, REL_Y, 0))   # inside its flat zone
    np.testing.assert_array_equal(pad.deflection(), [0.0, 0.0])
    assert RelativeAxis().normalise(-1000) == -1.0


@pytest.mark.parametrize("bad", [dict(full_scale=10, flat=10), dict(full_scale=10, flat=-1)])
def test_a_bad_relative_axis_is_refused(bad):
    with pytest.raises(ValueError, match="RelativeAxis"):
        RelativeAxis(**bad)
    with pytest.raises(ValueError, match="axis_type"):
        StickMapping(axis_type=EV_KEY)


def test_absolute_events_do_not_steer_a_relative_mapping():
    pad = Gamepad(MAPPINGS["spacemouse"])
    assert report(pad, (EV_ABS, ABS_X, 30000)) and pad.ignored == 1
    np.testing.assert_array_equal(pad.deflection(), [0.0, 0.0])


def test_the_edges_of_the_axis_range_and_of_the_effects():
    AxisRange(-100, 100, 0)                     # no dead zone
    AxisRange(-100, 100, 50)
    AxisRange(0, 600, 250)                      # a wide dead zone, under half the range
    with pytest.raises(ValueError, match="must exceed"):
        AxisRange(5, 5, 0)
    # a force pointing down a hair east of south wraps to direction 0, not 0x10000
    assert constant_effect(np.array([1e-9, -1.0]), 3.3)[0] == 0
    assert rumble_magnitude(np.array([0.0, 3.3]), 3.3) == 0xFFFF
    assert rumble_magnitude(np.array([10.0, 0.0]), 3.3) == 0xFFFF
    assert rumble_magnitude(np.array([np.inf, 0.0]), 3.3) == 0


def test_a_report_without_the_dead_man_counts_as_released():
    pad = Gamepad()
    assert report(pad, (EV_ABS, ABS_X, 32767))
    assert not pad.held()
    np.testing.assert_array_equal(pad.deflection(), [0.0, 0.0])
    free = Gamepad(StickMapping(deadman_code=None))
    assert not free.held()
    assert report(free, (EV_ABS, ABS_X, 32767)) and free.held()


def test_each_axis_uses_its_own_range_and_y_need_not_be_inverted():
    mapping = StickMapping(invert_y=False, deadman_code=None, x_range=AxisRange(0, 100, 0),
                           y_range=AxisRange(-1000, 1000, 0))
    pad = Gamepad(mapping)
    np.testing.assert_array_equal(pad.deflection(), [0.0, 0.0])        # before any report
    assert report(pad, (EV_ABS, ABS_X, 75), (EV_ABS, ABS_Y, 500))
    np.testing.assert_allclose(pad.deflection(), [0.5, 0.5])


def test_only_the_dead_man_button_holds_the_dead_man():
    pad = Gamepad()
    assert not pad.held()
    assert report(pad, (EV_KEY, BTN_SOUTH, 1), (EV_ABS, ABS_X, 32767))
    assert not pad.held()
    RelativeAxis(full_scale=10, flat=0)                                 # no flat zone
