"""The ArduPilot flow flown to issue 7's bounds, killed mid-flight, and (optionally) on a real SITL.

* The bundled scenario in lockstep against ``sim-bridge --autopilot ardupilot``, separate processes,
  default noise, over UDP and over TCP (the SITL's way), ``companion run --output rates --set-params``
  with its rate-loop model set to the personality's own loop (the ardupilot profile's
  ``autopilot.rate_loop.first_order``) and otherwise the companion's defaults; judged by the truth
  (roll and pitch within 0.5°, yaw within 1.0°, altitude within 0.1 m of the reference model), LAND
  at the end and the autopilot's own disarm.
* The companion killed (SIGKILL) in the +10° roll step: ArduPilot flies the last body rates until
  GUID_TIMEOUT (1 s, as ``--set-params`` set it), then levels and holds altitude by itself, silently
  and still in GUIDED_NOGPS (sim_bridge.ardupilot; ArduCopter's guided-mode timeout).
* Where ``ARDUPILOT_SITL`` (an ``arducopter`` binary) and ``ARDUPILOT_DEFAULTS`` (its copter.parm) are
  given: the same companion flown on the real SITL with DESIGN §5's parameters, on the wall clock,
  judged from the flight log (companion.log_metrics); skipped, naming the variables, otherwise.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.config import load_config
from companion.metrics import compute_metrics
from companion.runtime.flight_log import log_paths, read_csv
from companion.testing import LoopbackFlight, ManagedProcess
from companion.testing import fly as kit_fly
from test_e2e_runtime import ENV, GUARD, Flown, check_bounds, report, wait_for_scenario_time

pytestmark = pytest.mark.e2e

#: Issue 7's bounds for the ArduPilot personality: roll/pitch deg, yaw deg, z m; then issue 4's
#: rate-estimate RMS bounds (rad/s, m/s) that check_bounds also applies.
ARDUPILOT_BOUNDS = (0.5, 1.0, 0.1, 0.05, 0.15)


#: The first-order fit of the GUIDED_NOGPS path from the angles (DESIGN §5, what the profile answers:
#: tests/test_sim_ardupilot_path.py): k 1/s and τ s per axis.
ANGLE_PATH = ((43.2, 43.7, 9.14), (0.0116, 0.0127, 0.192))
#: The personality flies at once when armed: ArduCopter's late liftoff (its arming delay and spool-up,
#: tests/test_sim_ardupilot_path.py) winds this companion's altitude channel up on the ground as it
#: did on the real SITL (DESIGN §5: 1.8 m); the takeoff that waits for liftoff is issue 16's.
AT_ONCE = ("--set", "autopilot.ardupilot.arming_delay=0.0", "--set", "autopilot.ardupilot.mot_spool_time=0.0")


def personality_model() -> tuple[str, ...]:
    """``companion run`` flags: the rate-loop model equal to what the ardupilot profile's path answers.

    The profile's ``rate_loop`` is ArduCopter's rate controller alone behind its attitude-target path;
    from the angles the whole path is DESIGN §5's first-order fit (:data:`ANGLE_PATH`). The
    companion's compensation, preview and disturbance options stay its defaults.
    """
    def mapping(values) -> str:
        return "{" + ", ".join(f"{a}: {v!r}" for a, v in zip(("roll", "pitch", "yaw"), values, strict=True)) + "}"

    return ("--set", f"controller.rate_loop_model.gain={mapping(ANGLE_PATH[0])}",
            "--set", f"controller.rate_loop_model.delay={mapping(ANGLE_PATH[1])}")


def wait_for_truth_time(truth: Path, t_until: float, sim: ManagedProcess, guard: float = 120.0) -> None:
    """Poll the truth log until its simulated time reaches ``t_until`` (s)."""
    give_up = time.monotonic() + guard
    while time.monotonic() < give_up:
        assert sim.poll() is None, "the simulator exited"
        lines = truth.read_text().splitlines() if truth.exists() else []
        if len(lines) > 2:
            cells = lines[-2].split(",")   # the last line may be half written
            if float(cells[lines[0].split(",").index("t")]) >= t_until:
                return
        time.sleep(0.1)
    raise AssertionError(f"the simulator never reached t={t_until:.1f} s")


def fly_ardupilot(directory: Path, transport: str, *extra: str) -> Flown:
    """One lockstep flight of the bundled scenario on the ArduPilot personality over ``transport`` (the kit's:
    ``--set-params`` for ArduPilot's flow, its patient guards)."""
    result = kit_fly(directory / transport, output="rates", personality="ardupilot", transport=transport,
                     companion_args=[*personality_model(), *extra], sim_args=list(AT_ONCE),
                     time_limit=GUARD)
    return Flown(result, read_csv(result.files["flight"]), read_csv(result.files["truth"]))


@pytest.mark.parametrize("transport", ["udp", "tcp"])
def test_ardupilot_personality_follows_the_reference_model(tmp_path, transport):
    flown = fly_ardupilot(tmp_path, transport)
    controller = load_config(None).controller
    m = compute_metrics(flown.flight, flown.truth, controller)
    report(f"ardupilot {transport}", flown, m)
    check_bounds(flown, m, "rates", bounds=ARDUPILOT_BOUNDS)
    assert flown.fallbacks == 0 and flown.summary["clock"] == "vehicle"
    events = " | ".join(flown.summary["events"])
    assert "GUIDED_NOGPS accepted" in events and "requesting LAND" in events
    assert "vehicle disarmed itself" in events   # not on the companion's request
    assert "altitude from GLOBAL_POSITION_INT" in events   # no LOCAL_POSITION_NED without GPS
    # the end: LAND (the companion's hold on ArduPilot), landed and disarmed by the autopilot itself
    tr = flown.truth
    modes = [md for i, md in enumerate(tr["mode"]) if i == 0 or md != tr["mode"][i - 1]]
    assert modes[-2:] == ["GUIDED_NOGPS", "LAND"], modes
    assert tr["armed"][-1] == 0.0 and tr["z"][-1] > -0.05
    disarmed = next(i for i in range(len(tr["t"])) if i > 0 and tr["armed"][i - 1] == 1.0 and tr["armed"][i] == 0.0)
    assert tr["mode"][disarmed] == "LAND"   # disarmed while in LAND: its land detector, not a command


def test_companion_killed_the_ardupilot_vehicle_levels_after_guid_timeout(tmp_path):
    with LoopbackFlight(tmp_path, output="rates", personality="ardupilot", patient=False, time_limit=GUARD,
                        companion_args=personality_model()) as f:
        log, truth = f.files["flight"], f.files["truth"]
        wait_for_scenario_time(log, 9.0, f.companion)  # in the +10° roll step
        f.companion.kill()
        # 0.5 s of wall time to the real-time fallback, then GUID_TIMEOUT (1 s) and seconds of hold, in
        # simulated time (a busy machine runs the simulator slower than real time)
        wait_for_truth_time(truth, read_csv(log)["t"][-1] + 4.5, f.simulator)
        f.wait()
    sim_err = f.simulator.output()
    flight, tr = read_csv(log), read_csv(truth)
    t_last = flight["t"][-1]  # the last tick the companion answered
    after = [i for i, t in enumerate(tr["t"]) if t > t_last + 1e-9]
    assert tr["t"][-1] > t_last + 3.0, "the simulator did not go on after the companion died"
    # upright throughout: the last rates flown for GUID_TIMEOUT, then its own level-and-hold
    worst = max(max(abs(tr["roll"][i]), abs(tr["pitch"][i])) for i in after)
    print(f"\n[ardupilot SIGKILL] worst tilt after the kill {math.degrees(worst):.2f} deg")
    assert worst < math.radians(15.0)
    # ArduPilot's guided timeout: silent, no mode change, still armed; the simulator counts it once
    assert all(tr["mode"][i] == "GUIDED_NOGPS" and tr["armed"][i] == 1.0 for i in after)
    counters = json.loads(re.search(r"sim-bridge: counters (\{.*\})", sim_err).group(1))
    assert counters["autopilot"]["failsafes"] == 1
    # GUID_TIMEOUT: the last body rates (and thrust) are flown on for 1 s, then it turns to level
    guid_timeout, period = 1.0, 1.0 / load_config(None).controller.loop_rate_hz
    last_p = flight["rate_p"][-1]
    assert abs(last_p) > 0.02, "the kill did not land in the roll step's rise (no rate to carry on)"
    during = [i for i in after if tr["t"][i] < t_last + guid_timeout - period]
    assert max(abs(tr["p"][i] - last_p) for i in during[len(during) // 5:]) < 0.01  # the last rate, held
    # the roll rate leaves the held rate when GUID_TIMEOUT ends (how soon it reverses depends on where
    # the kill left the vehicle; leaving the held rate does not)
    turned = next((i for i in after[len(during) // 5:] if abs(tr["p"][i] - last_p) > 0.01), None)
    assert turned is not None, "the vehicle never left the last rate: no GUID_TIMEOUT"
    t_turn = tr["t"][turned] - t_last
    print(f"[ardupilot SIGKILL] last rate setpoint p {last_p:.3f} rad/s flown on; the roll rate leaves it "
          f"{t_turn:.3f} s (sim) after the last answer (GUID_TIMEOUT {guid_timeout:g} s)")
    # the same 1e-6 of float slack at both ends (times are sums of periods: 1.1 came out 1.1000000000000014)
    assert guid_timeout - period - 1e-6 <= t_turn <= guid_timeout + 0.1 + 1e-6  # + the loop's 18 ms delay
    # then level and holding altitude by itself (ArduPilot's angle P 4.5 1/s levels it within ~1 s)
    level = [i for i in after if tr["t"][i] > t_last + guid_timeout + 2.0]
    assert len(level) > 250, "the truth log ends before the vehicle had time to level"
    tilt = max(max(abs(tr["roll"][i]), abs(tr["pitch"][i])) for i in level)
    climb = max(abs(tr["vz"][i]) for i in level)
    spin = max(abs(tr["yaw_rate"][i]) for i in level)
    z_kill, z_held = tr["z"][after[0]], [tr["z"][i] for i in level]
    print(f"[ardupilot SIGKILL] from GUID_TIMEOUT + 2 s: tilt {math.degrees(tilt):.2f} deg, |vz| {climb:.3f} m/s, "
          f"yaw rate {spin:.3f} rad/s, altitude {-max(z_held):.2f}-{-min(z_held):.2f} m (at the kill {-z_kill:.2f} m)")
    assert tilt < math.radians(1.0) and spin < 0.05 and climb < 0.15
    # it holds the altitude it reached (ArduPilot's z controller, climb rate 0). Which altitude that is
    # depends on the last thrust, flown open loop for GUID_TIMEOUT: the companion's thrust scatters
    # about the hover (std ~0.06 on the 1 cm GLOBAL_POSITION_INT), so the kill's altitude is not asserted.
    assert max(z_held) - min(z_held) < 0.2


# --------------------------------------------------------------------------- a real ArduCopter SITL

SITL_BINARY = os.environ.get("ARDUPILOT_SITL")
SITL_DEFAULTS = os.environ.get("ARDUPILOT_DEFAULTS")
#: DESIGN §5's SITL without GPS: altitude from the barometer only, no arming checks (no RC).
DESIGN5_PARAMS = {"SIM_GPS1_ENABLE": 0, "GPS1_TYPE": 0, "EK3_SRC1_POSXY": 0, "EK3_SRC1_VELXY": 0,
                  "EK3_SRC1_VELZ": 0, "EK3_SRC1_POSZ": 1, "ARMING_CHECK": 0}
SITL_PORT = 5760          # instance 0's SERIAL0 (-I0)
SITL_SETTLE = 60.0        # s after boot before a measured flight (DESIGN §5: flights 10 s after boot were 4x worse)
#: Sanity bounds for the real SITL (deg, deg, m): upright and following; the figures are printed
#: against issue 7's (0.5°, 1.0°, 0.1 m), which the lockstep flights above are held to.
SITL_SANITY = (2.0, 3.0, 0.3)


def sitl_command(binary: str, defaults: str, extra_parm: Path) -> list[str]:
    """ArduCopter's SITL as sim_vehicle.py starts it, without MAVProxy: the quad model, real time.

    ``-S`` synthetic clock, ``-w`` wiped EEPROM (the defaults files apply), ``-I0`` (MAVLink on TCP
    5760), ``--defaults`` a comma-separated list: the vehicle's copter.parm, then §5's parameters.
    """
    return [binary, "-S", "-w", "-I0", "--model", "quad", "--speedup", "1",
            "--home", "-35.363261,149.165230,584,353", "--defaults", f"{defaults},{extra_parm}"]


def settle_sitl(port: int, proc: ManagedProcess, seconds: float) -> None:
    """Connect as a client (the SITL boots only once one has), see its heartbeat, wait ``seconds``.

    The SITL accepts the companion reconnecting afterwards (DESIGN §5).
    """
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    give_up = time.monotonic() + 60.0
    while True:
        assert proc.poll() is None, f"the SITL exited ({proc.returncode}) before serving TCP {port}"
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            assert time.monotonic() < give_up, f"the SITL never served TCP {port}"
            time.sleep(0.5)
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        hb = conn.wait_heartbeat(timeout=60)
        assert hb is not None and hb.autopilot == 3, "no ArduPilot heartbeat from the SITL"
        until = time.monotonic() + seconds
        while time.monotonic() < until:   # keep reading: the estimator settles meanwhile
            conn.recv_match(blocking=True, timeout=0.5)
    finally:
        conn.close()


@pytest.mark.skipif(not (SITL_BINARY and SITL_DEFAULTS),
                    reason="no ArduCopter SITL given: set ARDUPILOT_SITL (path of the arducopter binary) and "
                           "ARDUPILOT_DEFAULTS (its copter.parm) to fly one")
def test_a_real_arducopter_sitl_flies_the_bundled_scenario(tmp_path):
    from companion.log_metrics import figures_table, judge_flight

    assert Path(SITL_BINARY).is_file(), f"ARDUPILOT_SITL={SITL_BINARY} is not a file"
    assert Path(SITL_DEFAULTS).is_file(), f"ARDUPILOT_DEFAULTS={SITL_DEFAULTS} is not a file"
    with socket.socket() as s:
        busy = s.connect_ex(("127.0.0.1", SITL_PORT)) == 0
    assert not busy, f"TCP {SITL_PORT} is already served: another SITL is running"
    parm = tmp_path / "design5.parm"
    parm.write_text("".join(f"{k} {v}\n" for k, v in DESIGN5_PARAMS.items()))
    log = tmp_path / "sitl.csv"
    # its own directory: the SITL writes eeprom.bin and logs/ where it runs
    with ManagedProcess(sitl_command(SITL_BINARY, SITL_DEFAULTS, parm), tmp_path / "sitl.out", cwd=tmp_path) as sitl:
        try:
            settle_sitl(SITL_PORT, sitl, SITL_SETTLE)
            comp = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--connect",
                                   f"tcp:127.0.0.1:{SITL_PORT}", "--arm", "--output", "rates", "--set-params",
                                   "--log", str(log), "--quiet", *personality_model()],
                                  env=ENV, capture_output=True, text=True, timeout=GUARD)
        finally:
            sitl.stop(signal.SIGTERM)
        sitl_text = sitl.output()
    assert comp.returncode == 0, f"{comp.stderr}\n--- SITL:\n{sitl_text[-2000:]}"
    summary = json.loads(log_paths(log)[2].read_text())
    events = " | ".join(summary["events"])
    assert "GUIDED_NOGPS accepted" in events and "requesting LAND" in events
    assert "vehicle disarmed itself" in events   # LAND's own disarm (the companion asks only if it does not come)
    figures = judge_flight(read_csv(log), load_config(None).controller)
    print(f"\n[ArduCopter SITL {SITL_BINARY}] exit {comp.returncode}, {summary['clock']} clock "
          f"(--clock auto: the vehicle's when it runs off real time), hover thrust "
          f"{summary['hover_thrust']:.3f} ({summary['hover_thrust_source']}); issue 7's bounds 0.5° / 1.0° / 0.1 m")
    print(figures_table({"ArduCopter SITL": figures}))
    assert figures.duration > 40.0   # the whole 44 s scenario
    tilt, yaw, z = SITL_SANITY
    dev = figures.max_deviation
    assert math.degrees(max(dev["roll"], dev["pitch"])) < tilt and math.degrees(dev["yaw"]) < yaw and dev["z"] < z
