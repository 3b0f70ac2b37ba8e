"""Motors output with the rotors' acceleration reaction counted in the yaw allocation.

Unit checks of the allocation, then the controller flying the simulator's nonlinear airframe
in process (no sockets): a 10° yaw step follows the reference model far more closely with the
compensation than without (DESIGN §1: about 0.5° of deviation uncompensated).
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from companion.config import load_config
from companion.core.controller import AttitudeController, Measurement
from companion.core.mixer import Mixer
from companion.core.reference import ReferenceModel
from companion.core.yaw_reaction import RotorReactionCompensation
from sim_bridge.vehicle import SimulatedVehicle

DT = 0.004


@pytest.fixture(scope="module")
def cfg():
    return load_config(None, overrides={"sim.initial.altitude": 2.0})


def test_total_yaw_torque_is_the_demand(cfg):
    v = cfg.vehicle
    comp = RotorReactionCompensation(v, Mixer(v))
    weight = v.mass * v.gravity
    hover = math.sqrt(weight / (4 * v.thrust_coefficient))
    comp.omega = [hover] * 4
    mix, speeds, total = comp.allocate((weight, 0.0, 0.0, 0.1), DT)
    assert total == pytest.approx(0.1, rel=1e-6)
    # most of the torque comes from accelerating the rotors: the drag torque asked of the mixer is small
    assert abs(mix.applied[3]) < 0.02
    assert mix.applied[0] == pytest.approx(weight, rel=1e-9)
    # held long enough, the rotors settle and the drag alone gives the torque
    for _ in range(2000):
        mix, speeds, total = comp.allocate((weight, 0.0, 0.0, 0.1), DT)
        comp.advance(speeds, DT)
    assert total == pytest.approx(0.1, rel=1e-6)
    assert mix.applied[3] == pytest.approx(0.1, rel=1e-3)


def _fly_yaw_step(cfg, compensate: bool) -> float:
    """Max |ψ − ψ_ref| (rad) over 6 s after a 10° yaw step at 1 s, flying the simulator's airframe."""
    c = dataclasses.replace(cfg.controller, output="motors", rotor_reaction_compensation=compensate)
    ctrl = AttitudeController(cfg.vehicle, c)
    vehicle = SimulatedVehicle(cfg, seed=3)
    ref = ReferenceModel(c)
    steps_per_tick = round(DT / vehicle.physics_dt)
    base = [0.0, 0.0, 0.0, -2.0]
    stepped = [0.0, 0.0, math.radians(10.0), -2.0]
    worst = 0.0
    for k in range(round(7.0 / DT)):
        att, pos = vehicle.sample_attitude(), vehicle.sample_position()
        meas = Measurement((att.roll, att.pitch, att.yaw) if att else None, pos.z if pos else None)
        command = stepped if k * DT >= 1.0 else base
        truth = vehicle.truth()
        if k == round(1.0 / DT):
            ref.reset([truth["roll"], truth["roll_rate"], truth["pitch"], truth["pitch_rate"],
                       truth["yaw"], truth["yaw_rate"], truth["z"], truth["vz"]])
        if k > round(1.0 / DT):
            worst = max(worst, abs(truth["yaw"] - ref.x[4]))
        out = ctrl.step(meas, command, DT, active=True)
        vehicle.command_motors(out.motors.tolist())
        vehicle.advance(steps_per_tick)
        if k >= round(1.0 / DT):
            ref.step(command, DT)
    return worst


def test_compensation_keeps_the_yaw_step_on_the_reference(cfg):
    without = math.degrees(_fly_yaw_step(cfg, False))
    with_comp = math.degrees(_fly_yaw_step(cfg, True))
    print(f"10° yaw step on the nonlinear airframe: {without:.3f}° uncompensated, {with_comp:.3f}° compensated")
    assert without > 0.3
    assert with_comp < 0.15
    assert with_comp < without / 3


def test_compensation_is_off_in_rates_output(cfg):
    c = dataclasses.replace(cfg.controller, output="rates", rotor_reaction_compensation=True)
    assert AttitudeController(cfg.vehicle, c).stage.reaction is None
