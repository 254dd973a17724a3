"""The virtual master for inputs without force feedback (services/operator/virtual_master.py):
its response, its dead-man, and Proposition 1 with the F_h it makes from a pilot-like input."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.services.common import coupling
from activeteleop.services.master.device import DeviceParams
from activeteleop.services.master.node import MasterConfig, MasterNode
from activeteleop.services.operator.virtual_master import VirtualMaster, VirtualMasterParams

DT = 1e-3
KAPPA = MasterConfig().velocity_scale


def fly(vm: VirtualMaster, seconds: float, inputs, forces=None) -> tuple[MasterNode, np.ndarray]:
    """Run the master at 1 kHz with the virtual master as operator; inputs(t) gives the
    deflection (or None: no new input), forces(t) an F_a to send (or None). Returns the node
    and v_s per tick."""
    node = MasterNode(MasterConfig())
    v = []
    for k in range(round(seconds / DT)):
        t = k * DT
        u = inputs(t)
        if u is not None:
            vm.set_input(t, np.asarray(u, dtype=float))
        f_a = None if forces is None else forces(t, node.slave_velocity())
        if f_a is not None:
            node.receive_force(f_a, t)
        out = node.step(t, vm.force(t, node.device.x, node.device.xd, np.zeros(2)))
        v.append(out.v_s.copy())
    return node, np.array(v)


def test_a_full_deflection_east_flies_east_at_the_scale_and_a_release_stops_within_0_1_s():
    """Full deflection: x_u = 0.06 m, v_s = kappa K / (K + lambda D) x_u = 2.94 m/s east,
    reached (95 %) in about 0.3 s; released (the input timed out), the centring spring brings
    |v_s| under 1 % of that within 0.1 s (the console's budget is 200 ms)."""
    vm = VirtualMaster()
    _, v = fly(vm, 3.0, lambda t: (1.0, 0.0) if t < 2.0 else None)
    expected = KAPPA * 0.06 * 500.0 / (500.0 + 1000.0 * 0.01)
    assert v[1999] == pytest.approx([expected, 0.0], abs=1e-3)
    assert np.argmax(v[:, 0] > 0.95 * expected) * DT < 0.35
    # no input after 2 s: the dead-man releases at 2.2 s, then the spring brings v_s to zero
    released_at = 2.0 + vm.params.input_timeout_s
    after = np.linalg.norm(v[round(released_at / DT):], axis=1)
    assert np.linalg.norm(v[round(released_at / DT) - 2]) > 0.99 * expected
    assert np.all(after[round(0.1 / DT):] < 0.01 * expected)


def test_an_explicit_release_zeroes_the_input_at_once():
    vm = VirtualMaster()
    vm.set_input(0.0, np.array([0.5, 0.5]))
    assert vm.held(0.01)
    vm.release()
    np.testing.assert_array_equal(vm.deflection(0.01), [0.0, 0.0])
    assert not vm.held(0.01)
    assert vm.set_input(0.02, np.array([0.1, 0.0])) and vm.held(0.02)


def test_a_deflection_outside_the_unit_disc_is_full_deflection_and_a_bad_one_is_refused():
    vm = VirtualMaster()
    assert vm.set_input(0.0, np.array([3.0, 4.0]))
    np.testing.assert_allclose(vm.deflection(0.0), [0.6, 0.8])
    for bad in (np.array([np.nan, 0.0]), np.array([1.0]), np.array([[0.1, 0.2]])):
        assert not vm.set_input(0.05, bad)
    np.testing.assert_allclose(vm.deflection(0.05), [0.6, 0.8])   # unchanged
    assert np.all(vm.deflection(0.3) == 0.0)                        # dead-man


def test_the_cue_bends_the_command_without_force_feedback_on_the_device():
    """Flying east at full deflection with the device's peak cue (3.3 N) north: v_s turns
    north by kappa F_a / (K + lambda D) = 0.32 m/s and keeps most of its speed east."""
    vm = VirtualMaster()
    _, v = fly(vm, 3.0, lambda t: (1.0, 0.0),
               lambda t, v_s: np.array([0.0, 3.3]) if round(t / DT) % 33 == 0 else None)
    assert v[-1][1] == pytest.approx(KAPPA * 3.3 / 510.0, rel=0.05)
    assert v[-1][0] > 2.85


@pytest.mark.parametrize("field", ["stiffness", "full_deflection_m", "input_timeout_s"])
def test_a_bad_parameter_is_refused_by_name(field):
    with pytest.raises(ValueError, match=field):
        VirtualMasterParams(**{field: 0.0})
    with pytest.raises(ValueError, match="damping"):
        VirtualMasterParams(damping=-1.0)


def pilot_input(rng: np.random.Generator):
    """A pilot-like stick: smooth random deflections (sums of sinusoids, 1-6 s periods), let go
    for 0.5 s now and then (the dead-man), and the occasional full throw."""
    periods = rng.uniform(1.0, 6.0, (2, 3))
    phases = rng.uniform(0.0, 2 * np.pi, (2, 3))
    releases = rng.uniform(0.0, 8.0, 3)

    def inputs(t: float):
        if np.any((t >= releases) & (t < releases + 0.5)):
            return None
        u = np.sin(2 * np.pi * t / periods + phases).mean(axis=1) * 1.4
        return u
    return inputs


def prop1_margins(seed: int, law: str = "assistive",
                  reproject: bool = True) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """8 s of the master at 1 kHz with the virtual master's F_h from a pilot-like stick and,
    every 33 ms, F_a from a random gradient (law "assistive"), or the device's peak force along
    v_s (law "parallel", an energy-injecting coupling). Returns the margins of (15),
    E_h - (H(t) - H(0)) + tol(t), and of the coupling port, tol(t) - |E_c(t)|, with the largest
    |F_m|, the largest planar |F_h| and the largest |H(t) - H(0)|. tol(t) = dt rho F_max
    (F_max + F_h,max) / m t + 1e-7 is the zero-order-hold bound of tests/test_propositions.py
    with F_h,max the largest planar |F_h| of the run."""
    rng = np.random.default_rng(seed)
    vm = VirtualMaster()
    params = DeviceParams()
    node = MasterNode(MasterConfig(reproject=reproject))
    inputs = pilot_input(rng)
    h0 = node.storage()
    e_h, e_c, h, f_h_max, f_m_max = [], [], [], 0.0, 0.0
    for k in range(8000):
        t = k * DT
        u = inputs(t)
        if u is not None:
            vm.set_input(t, u)
        if k % 33 == 0:
            v_s = node.slave_velocity()
            if law == "assistive":
                f_a = coupling.assistive_force(rng.normal(size=2), v_s, 3.0, params.max_force)
            else:
                speed = float(np.linalg.norm(v_s))
                f_a = params.max_force * v_s / speed if speed > 0 else np.zeros(2)
            node.receive_force(f_a, t)
        f_h = vm.force(t, node.device.x, node.device.xd, np.zeros(2))
        f_h_max = max(f_h_max, float(np.hypot(*f_h[:2])))
        out = node.step(t, f_h)
        f_m_max = max(f_m_max, float(np.linalg.norm(out.f_m)))
        e_h.append(node.energy.human)
        e_c.append(node.energy.coupling)
        h.append(node.storage() - h0)
    t = (np.arange(8000) + 1) * DT
    rate = DT * params.rho * params.max_force * (params.max_force + f_h_max) / params.mass[0]
    tol = rate * t + 1e-7
    e_h, e_c, h = np.array(e_h), np.array(e_c), np.array(h)
    return e_h - h + tol, tol - np.abs(e_c), f_m_max, f_h_max, float(np.abs(h).max())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_proposition1_holds_with_the_virtual_masters_f_h(seed):
    """At every tick E_h >= H(t) - H(0) - tol(t) and the coupling port does no work beyond
    tol(t) (seed 0: the smallest margin of (15) is 61 % of tol, |E_c| at most 39 % of it)."""
    prop1, port, f_m_max, f_h_max, h_max = prop1_margins(seed)
    assert f_m_max > 0.5 * DeviceParams().max_force and f_h_max > 1.0   # both ports acted
    assert h_max > 1e-4
    assert np.all(prop1 >= 0.0), prop1.min()
    assert np.all(port >= 0.0), port.min()


def test_the_proposition1_check_catches_an_injecting_coupling_under_the_virtual_master():
    """Negative control: the peak force along v_s, not re-projected at the master."""
    _, port, _, _, _ = prop1_margins(0, law="parallel", reproject=False)
    assert port.min() < 0.0


def test_its_own_parameters_and_the_time_out_boundary():
    params = VirtualMasterParams(input_timeout_s=0.25, stiffness=800.0)
    vm = VirtualMaster(params)
    assert vm.params is params
    vm.set_input(1.0, np.array([0.2, 0.0]))
    assert vm.held(1.25) and not vm.held(1.2501)                 # exactly the time-out
