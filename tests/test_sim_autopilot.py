"""Unit tests without sockets: the autopilot state machine, the clocks and the in-process Simulator."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import load_config
from sim_bridge import autopilot as ap
from sim_bridge.autopilot import Airframe, Demand
from sim_bridge.clock import LockstepGate, RealTimePacer
from sim_bridge.px4 import MODE_NAMES, Mode, Px4Autopilot
from sim_bridge.simulator import Simulator

CONFIG = load_config(None, sections=("vehicle", "autopilot"))
CFG = CONFIG.autopilot
AIRFRAME = Airframe.of(CONFIG.vehicle)


def Autopilot(cfg: object = CFG) -> Px4Autopilot:
    """The PX4 personality on the bundled airframe."""
    return Px4Autopilot(cfg, AIRFRAME)  # type: ignore[arg-type]

LOSS = CFG.offboard_loss_timeout
MOTOR_LOSS = CFG.motor_setpoint_timeout


def armed_offboard(t: float = 0.0, kind: str = "rates") -> Autopilot:
    a = Autopilot(CFG)
    assert a.arm_disarm(t, True, force=False, landed=True) == ap.MAV_RESULT_ACCEPTED
    if kind == "rates":
        assert a.on_rate_setpoint(t, (0.0, 0.0, 0.0), 0.5)
    else:
        assert a.on_motor_setpoint(t, (0.6, 0.6, 0.6, 0.6))
    assert a.set_mode(t, 1, 6, 0) == ap.MAV_RESULT_ACCEPTED
    return a


def test_mode_encoding_is_px4s() -> None:
    assert Mode.OFFBOARD.custom_mode == 6 << 16
    assert Mode.LOITER.custom_mode == (4 << 16) | (3 << 24)
    assert Mode.LAND.custom_mode == (4 << 16) | (6 << 24)
    assert [m.label for m in Mode] == ["MANUAL", "OFFBOARD", "AUTO.LOITER", "AUTO.LAND"]
    a = Autopilot(CFG)
    assert a.base_mode() == ap.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert a.base_mode(lockstep=True) == 1 | 32
    a.arm_disarm(0.0, True, force=False, landed=True)
    assert a.base_mode() == 1 | 128


def test_boots_disarmed_in_hold_and_idle() -> None:
    a = Autopilot(CFG)
    assert not a.armed and a.mode is Mode.LOITER and a.demand is Demand.IDLE
    assert a.landed_state(True) == ap.LANDED_STATE_ON_GROUND
    assert a.landed_state(False) == ap.LANDED_STATE_IN_AIR


def test_offboard_needs_a_fresh_setpoint_one_is_enough() -> None:
    a = Autopilot(CFG)
    assert a.set_mode(0.0, 1, 6, 0) == ap.MAV_RESULT_TEMPORARILY_REJECTED
    assert a.mode is Mode.LOITER
    a.on_rate_setpoint(1.0, (0.0, 0.0, 0.0), 0.3)
    # The armed bit ORed into param1 (129) is accepted as PX4 does.
    assert a.set_mode(1.0 + LOSS * 0.99, 129, 6, 0) == ap.MAV_RESULT_ACCEPTED
    assert a.mode is Mode.OFFBOARD
    b = Autopilot(CFG)
    b.on_rate_setpoint(1.0, (0.0, 0.0, 0.0), 0.3)
    assert b.set_mode(1.0 + LOSS, 1, 6, 0) == ap.MAV_RESULT_TEMPORARILY_REJECTED


def test_unknown_and_manual_modes_refused() -> None:
    a = Autopilot(CFG)
    assert a.set_mode(0.0, 1, 1, 0) == ap.MAV_RESULT_DENIED          # MANUAL: no stick input
    assert a.set_mode(0.0, 1, 4, 4) == ap.MAV_RESULT_UNSUPPORTED     # AUTO.MISSION
    assert a.set_mode(0.0, 0, 6, 0) == ap.MAV_RESULT_UNSUPPORTED     # no custom-mode flag
    assert a.set_mode(0.0, 1, 4, 6) == ap.MAV_RESULT_DENIED          # land while disarmed


def test_arming_and_in_air_disarm() -> None:
    a = Autopilot(CFG)
    assert a.arm_disarm(0.0, True, force=False, landed=True) == ap.MAV_RESULT_ACCEPTED
    assert a.armed and a.demand is Demand.HOLD
    assert a.arm_disarm(1.0, False, force=False, landed=False) == ap.MAV_RESULT_DENIED
    assert a.armed
    assert a.arm_disarm(1.0, False, force=True, landed=False) == ap.MAV_RESULT_ACCEPTED
    assert not a.armed and a.demand is Demand.IDLE
    a.arm_disarm(2.0, True, force=False, landed=True)
    assert a.arm_disarm(2.0, False, force=False, landed=True) == ap.MAV_RESULT_ACCEPTED
    assert any("denied" in text.lower() for _, text in a.messages)


def test_arming_in_offboard_needs_the_stream() -> None:
    a = Autopilot(CFG)
    a.on_rate_setpoint(0.0, (0.0, 0.0, 0.0), 0.3)
    a.set_mode(0.0, 1, 6, 0)
    assert a.arm_disarm(5.0, True, force=False, landed=True) == ap.MAV_RESULT_DENIED
    a.on_rate_setpoint(5.0, (0.0, 0.0, 0.0), 0.3)
    assert a.arm_disarm(5.0, True, force=False, landed=True) == ap.MAV_RESULT_ACCEPTED
    assert a.demand is Demand.RATES


def test_rate_setpoint_loss_flies_last_setpoint_then_holds() -> None:
    a = armed_offboard(0.0)
    a.on_rate_setpoint(2.0, (0.1, 0.0, 0.0), 0.45)
    assert a.next_deadline() == pytest.approx(2.0 + LOSS)
    a.update(2.0 + LOSS * 0.999, landed=False)
    assert a.mode is Mode.OFFBOARD and a.demand is Demand.RATES
    assert a.rate_setpoint == (0.1, 0.0, 0.0) and a.thrust_setpoint == 0.45
    a.update(2.0 + LOSS, landed=False)
    assert a.mode is Mode.LOITER and a.demand is Demand.HOLD
    assert a.counters.failsafes == 1
    assert any("Failsafe" in text and "AUTO.LOITER" in text for _, text in a.messages)


def test_motor_setpoint_loss_holds_at_once() -> None:
    a = armed_offboard(0.0, kind="motors")
    assert a.demand is Demand.MOTORS
    a.on_motor_setpoint(1.0, (0.6, 0.6, 0.6, 0.6))
    assert a.next_deadline() == pytest.approx(1.0 + MOTOR_LOSS)
    a.update(1.0 + MOTOR_LOSS * 0.99, landed=False)
    assert a.mode is Mode.OFFBOARD
    a.update(1.0 + MOTOR_LOSS, landed=False)
    assert a.mode is Mode.LOITER and a.demand is Demand.HOLD
    assert any("motor" in text for _, text in a.messages)


def test_offboard_with_a_stale_motor_setpoint_holds_immediately() -> None:
    a = Autopilot(CFG)
    a.arm_disarm(0.0, True, force=False, landed=True)
    a.on_motor_setpoint(0.0, (0.6, 0.6, 0.6, 0.6))
    assert a.set_mode(0.5, 1, 6, 0) == ap.MAV_RESULT_ACCEPTED   # stream alive by COM_OF_LOSS_T …
    assert a.mode is Mode.LOITER                                # … but motors are never held open-loop


def test_land_then_auto_disarm_after_delay() -> None:
    a = armed_offboard(0.0)
    assert a.land(1.0) == ap.MAV_RESULT_ACCEPTED
    assert a.mode is Mode.LAND and a.demand is Demand.LAND
    assert a.landed_state(False) == ap.LANDED_STATE_LANDING
    a.update(3.0, landed=False)
    a.update(4.0, landed=True)                       # touchdown
    assert a.next_deadline() == pytest.approx(4.0 + CFG.land_disarm_delay)
    a.update(4.0 + CFG.land_disarm_delay * 0.99, landed=True)
    assert a.armed
    a.update(4.0 + CFG.land_disarm_delay, landed=True)
    assert not a.armed and a.demand is Demand.IDLE and a.counters.auto_disarms == 1


def test_bounce_restarts_touchdown_timer() -> None:
    a = armed_offboard(0.0)
    a.land(0.0)
    a.update(1.0, landed=True)
    a.update(2.0, landed=False)
    a.update(2.5, landed=True)
    a.update(1.0 + CFG.land_disarm_delay, landed=True)
    assert a.armed
    a.update(2.5 + CFG.land_disarm_delay, landed=True)
    assert not a.armed


def test_setpoints_outside_offboard_do_not_fly() -> None:
    a = Autopilot(CFG)
    a.arm_disarm(0.0, True, force=False, landed=True)
    v = a.demand_version
    a.on_rate_setpoint(0.0, (0.0, 0.0, 0.0), 0.9)
    assert a.demand is Demand.HOLD and a.demand_version == v


def test_hold_is_not_recommanded_by_setpoints_but_rates_are() -> None:
    a = armed_offboard(0.0)
    v = a.demand_version
    a.on_rate_setpoint(0.01, (0.0, 0.0, 0.0), 0.4)
    assert a.demand_version == v + 1


@pytest.mark.parametrize("rates, thrust", [
    ((math.nan, 0.0, 0.0), 0.5), ((0.0, math.inf, 0.0), 0.5), ((0.0, 0.0, 0.0), math.nan),
    ((0.0, 0.0, 0.0), 1.5), ((0.0, 0.0, 0.0), -0.1), ((100.0, 0.0, 0.0), 0.5)])
def test_bad_rate_setpoints_rejected_and_counted(rates: tuple[float, float, float], thrust: float) -> None:
    a = armed_offboard(0.0)
    before = (a.rate_setpoint, a.thrust_setpoint, a.last_rate_t)
    assert not a.on_rate_setpoint(0.5, rates, thrust)
    assert a.counters.rejected_setpoints == 1
    assert (a.rate_setpoint, a.thrust_setpoint, a.last_rate_t) == before
    a.update(LOSS, landed=False)   # a rejected setpoint does not keep the stream alive
    assert a.mode is Mode.LOITER


@pytest.mark.parametrize("u", [(0.5, 0.5, math.nan, 0.5), (0.5, 0.5, 0.5, 1.2), (-0.3, 0.5, 0.5, 0.5)])
def test_bad_motor_setpoints_rejected(u: tuple[float, ...]) -> None:
    a = armed_offboard(0.0, kind="motors")
    assert not a.on_motor_setpoint(0.01, u)
    assert a.counters.rejected_setpoints == 1
    assert a.motor_setpoint == (0.6, 0.6, 0.6, 0.6)


def test_rates_limited_to_max_rate() -> None:
    a = armed_offboard(0.0)
    lim = CFG.rate_loop.max_rate
    assert a.on_rate_setpoint(0.1, (lim.roll * 1.5, -lim.pitch * 1.2, 0.0), 0.5)
    assert a.rate_setpoint == (lim.roll, -lim.pitch, 0.0)


@given(st.lists(st.tuples(st.sampled_from(["rate", "motor", "arm", "disarm", "offboard", "hold", "land",
                                            "update"]),
                          st.floats(0.0, 0.3), st.booleans()), max_size=40))
def test_invariants_under_any_sequence(ops: list[tuple[str, float, bool]]) -> None:
    """Whatever arrives: disarmed means idle; OFFBOARD flying motors means a motor setpoint < timeout old."""
    a = Autopilot(CFG)
    t = 0.0
    for op, dt, landed in ops:
        t += dt
        if op == "rate":
            a.on_rate_setpoint(t, (0.0, 0.1, 0.0), 0.4)
        elif op == "motor":
            a.on_motor_setpoint(t, (0.6, 0.6, 0.6, 0.6))
        elif op == "arm":
            a.arm_disarm(t, True, force=False, landed=landed)
        elif op == "disarm":
            a.arm_disarm(t, False, force=False, landed=landed)
        elif op == "offboard":
            a.set_mode(t, 1, 6, 0)
        elif op == "hold":
            a.set_mode(t, 1, 4, 3)
        elif op == "land":
            a.land(t)
        else:
            a.update(t, landed)
        a.update(t, landed)
        if not a.armed:
            assert a.demand is Demand.IDLE
        if a.demand is Demand.MOTORS:
            assert a.mode is Mode.OFFBOARD and t - a.last_motor_t < MOTOR_LOSS
        if a.demand is Demand.RATES:
            assert a.mode is Mode.OFFBOARD and t - a.newest_setpoint_t() < LOSS
        assert a.mode_name in MODE_NAMES


# ------------------------------------------------------------------ clocks


def test_pacer_absolute_deadlines_do_not_drift() -> None:
    p = RealTimePacer(0.004, speed=2.0)
    p.start(100.0)
    for k in range(1, 1001):
        assert p.deadline() == pytest.approx(100.0 + k * 0.002)
        p.consume(p.deadline() + 0.0007)   # always a bit late: the schedule must not slide
    assert p.overruns == 0 and p.slips == 0


def test_pacer_reanchors_when_far_behind() -> None:
    p = RealTimePacer(0.01)
    p.start(0.0)
    p.consume(5.0)
    assert p.slips == 1 and p.deadline() == pytest.approx(5.01)


def test_lockstep_gate() -> None:
    g = LockstepGate(0.1, 0.5)
    g.tick_sent(40, now=10.0)
    assert not g.resend_due(10.05) and g.resend_due(10.1)
    assert not g.fallback_due(11.0, armed=False)          # disarmed: wait forever
    assert g.fallback_due(10.5, armed=True)
    g.activity(10.4)                                       # a command was handled
    assert not g.fallback_due(10.8, armed=True)
    assert not g.answer(36) and not g.answered             # an old tick's answer
    assert g.answer(40) and g.answered
    assert not g.resend_due(20.0) and not g.fallback_due(20.0, armed=True)


def test_lockstep_gate_resends_when_the_companion_repeats_its_answer() -> None:
    """The answer to tick k arriving again while k+1 waits asks for k+1 at once (at most once per
    prompt interval); nothing else does."""
    g = LockstepGate(0.1, 0.5, prompt_interval=0.01)
    g.tick_sent(40, now=10.0)
    assert not g.is_repeat_of_previous(36)                 # the first tick has no previous one
    assert g.answer(40)
    g.tick_sent(44, now=10.001)
    assert g.is_repeat_of_previous(40) and not g.is_repeat_of_previous(36) and not g.is_repeat_of_previous(44)
    assert not g.prompt_due(10.005)                        # just sent: a repeat crossing it on the way
    assert g.prompt_due(10.011)
    g.prompted(10.011)
    assert g.prompted_resends == 1 and not g.prompt_due(10.015) and g.prompt_due(10.021)
    assert not g.resend_due(10.101) and g.resend_due(10.111)  # the 0.1 s resend counts from the last send
    assert g.fallback_due(10.501, armed=True)              # the fallback counts from the first send
    assert g.answer(44) and not g.is_repeat_of_previous(40)  # answered: no more prompts
    g.tick_sent(0, now=11.0)                               # a restart: the clock went back
    assert not g.is_repeat_of_previous(44)


# ------------------------------------------------------------------ the in-process simulator


def make_sim(seed: int = 1, profile: str | None = None) -> Simulator:
    return Simulator(load_config(None, sections=("vehicle", "autopilot", "sim"), autopilot_profile=profile),
                     seed=seed)


def test_simulator_failsafe_fires_on_the_physics_step() -> None:
    """Motor-setpoint loss with a 4 ms tick: hold is commanded at t_last + 0.05 s to one physics step,
    inside a control period, not at the next tick."""
    sim = make_sim()
    assert sim.set_message_interval(30, 4000) == ap.MAV_RESULT_ACCEPTED
    assert sim.control_period == pytest.approx(0.004)
    held_at: list[float] = []
    original = sim.vehicle.command_hold

    def spy() -> None:
        held_at.append(sim.t)
        original()

    sim.vehicle.command_hold = spy
    u = math.sqrt(sim.hover_thrust)
    sim.command(400, [1])
    held_at.clear()                        # arming in hold commands hold once
    sim.motor_setpoint([u] * 4)
    assert sim.command(176, [1, 6, 0])[0] == ap.MAV_RESULT_ACCEPTED
    while sim.t < 0.5 - 1e-9:
        sim.sample_tick()
        sim.motor_setpoint([u] * 4)
        sim.advance_period()
    last = sim.t                           # no more setpoints from here on
    sim.motor_setpoint([u] * 4)
    modes = []
    for _ in range(20):
        sim.advance_period()
        modes.append(sim.sample_tick().truth["mode"])
    assert held_at == [pytest.approx(last + MOTOR_LOSS, abs=1e-9)]
    # 0.5 + 0.05 = 0.55 s is not a tick time (4 ms ticks): the first tick after it shows the hold.
    assert modes.index("AUTO.LOITER") == math.ceil(MOTOR_LOSS / 0.004) - 1


def test_simulator_ticks_and_streams() -> None:
    # streams at exactly the asked rates: the idealized PX4 (the calibrated one delivers as PX4 SITL does,
    # tests/test_sim_px4_calibrated.py)
    sim = make_sim(profile="px4_ideal")
    ticks = []
    for _ in range(100):
        ticks.append(sim.sample_tick())
        sim.advance_period()
    assert [t.time_boot_ms for t in ticks[:3]] == [0, 10, 20]
    assert all(t.attitude is not None for t in ticks)
    assert sum(t.send_local_position for t in ticks) == 30           # 30 Hz over 1 s
    assert sum(t.send_altitude for t in ticks) == 10
    assert ticks[0].truth["mode"] == "AUTO.LOITER" and ticks[0].truth["armed"] == 0
    assert sim.set_message_interval(30, 4500) == ap.MAV_RESULT_DENIED     # 4.5 physics steps
    assert sim.set_message_interval(30, 2_000_000) == ap.MAV_RESULT_DENIED
    assert sim.set_message_interval(30, math.nan) == ap.MAV_RESULT_DENIED
    assert sim.control_period == pytest.approx(0.01)


def test_simulator_commands() -> None:
    sim = make_sim()
    assert sim.command(512, [148]) == (ap.MAV_RESULT_ACCEPTED, [148])
    assert sim.command(512, [2])[0] == ap.MAV_RESULT_DENIED      # SYSTEM_TIME only ends ticks
    assert sim.command(4242, [])[0] == ap.MAV_RESULT_UNSUPPORTED
    assert sim.command(400, [math.nan])[0] == ap.MAV_RESULT_DENIED
    assert sim.command(400, [1, math.nan])[0] == ap.MAV_RESULT_ACCEPTED
    assert sim.command(21, [])[0] == ap.MAV_RESULT_ACCEPTED
    assert sim.autopilot.mode is Mode.LAND


def test_offboard_loss_action_land() -> None:
    import dataclasses
    a = Autopilot(dataclasses.replace(CFG, offboard_loss_action="land"))
    a.arm_disarm(0.0, True, force=False, landed=True)
    a.on_rate_setpoint(0.0, (0.0, 0.0, 0.0), 0.5)
    a.set_mode(0.0, 1, 6, 0)
    a.update(LOSS, landed=False)
    assert a.mode is Mode.LAND and a.demand is Demand.LAND
    assert any("AUTO.LAND" in text for _, text in a.messages)


def test_simulator_started_in_the_air_holds() -> None:
    cfg = load_config(None, sections=("vehicle", "autopilot", "sim"),
                      overrides={"sim.initial": {"altitude": 5.0, "yaw": 0.0}})
    sim = Simulator(cfg, seed=1)
    assert sim.autopilot.armed and sim.autopilot.mode is Mode.LOITER
    for _ in range(200):
        sim.sample_tick()
        sim.advance_period()
    assert -sim.vehicle.truth()["z"] == pytest.approx(5.0, abs=0.2)


def test_restart_as_px4_does_it() -> None:
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: denied while armed unless forced; time_boot_ms from 0,
    disarmed, the boot mode, default stream rates; the airframe (and simulation time) goes on."""
    sim = make_sim()
    assert sim.set_message_interval(30, 4000) == ap.MAV_RESULT_ACCEPTED
    sim.command(400, [1])
    for _ in range(30):
        sim.sample_tick()
        sim.advance_period()
    assert sim.command(246, [1])[0] == ap.MAV_RESULT_DENIED and sim.autopilot.armed
    assert sim.command(246, [2])[0] == ap.MAV_RESULT_UNSUPPORTED       # shutdown: not simulated
    assert sim.command(246, [0])[0] == ap.MAV_RESULT_ACCEPTED          # nothing for the autopilot
    t = sim.t
    assert sim.command(246, [1, 0, 0, 0, 0, 20190226])[0] == ap.MAV_RESULT_ACCEPTED
    assert sim.boots == 1 and not sim.autopilot.armed and sim.autopilot.mode is Mode.LOITER
    assert sim.autopilot.demand is Demand.IDLE and sim.control_period == pytest.approx(0.01)
    tick = sim.sample_tick()
    assert tick.time_boot_ms == 0 and tick.truth["t"] == pytest.approx(t)   # truth keeps simulation time
    sim.advance_period()
    assert sim.sample_tick().time_boot_ms == 10
    assert any("Rebooted" in text for _, text in sim.autopilot.messages)


def test_home_position_on_request() -> None:
    assert make_sim().command(512, [242]) == (ap.MAV_RESULT_ACCEPTED, [242])
    cfg = load_config(None, sections=("vehicle", "autopilot", "sim"), autopilot_profile="ardupilot")
    # An ArduPilot without GPS has no home: accepted, nothing sent (as ArduPilot answers).
    assert Simulator(cfg, seed=1).command(512, [242]) == (ap.MAV_RESULT_ACCEPTED, [])
