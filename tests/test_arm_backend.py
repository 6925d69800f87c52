"""The dobot backend through the simulator: connection, exclusivity, Ctrl-C, pump off at exit;
the dry-run and sim backends; safety refusals that send nothing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from cardbot.arm import Unreachable, make_arm
from cardbot.arm import protocol as p
from cardbot.arm.base import ArmError, ArmNotConnected, PortUnavailable
from cardbot.arm.dobot import DobotArm
from cardbot.arm.dryrun import DryRunArm
from cardbot.arm.safety import SafetyLimits
from cardbot.sim.dobot_sim import DobotSimulator

ROOT = Path(__file__).resolve().parents[1]


WATCHDOG_S = 40  # a hang fails the test after this long (see conftest.py)


@pytest.fixture
def sim():
    with DobotSimulator(time_scale=10) as s:
        yield s


def test_connect_prepares_the_arm_and_clears_stale_alarms(sim):
    sim.faults.alarm_mid_move = None
    with sim._lock:
        sim._alarms.add(p.Alarm.RESET)  # as after a power cycle
    with DobotArm(sim.port) as arm:
        assert arm.serial_number == "SIM-DOBOT-0001" and arm.alarms_at_connect == {p.Alarm.RESET}
        assert not sim.alarms and not sim.pump_on
        names = [f.name() for f in sim.commands()]
        assert names.index("QUEUED_CMD_CLEAR") < names.index("QUEUED_CMD_START_EXEC")  # nothing stale runs
        assert p.unpack_floats(sim.commands(p.Cmd.PTP_COORDINATE_PARAMS)[-1].params, 4)[0] == 100.0


def test_every_arm_method_needs_a_connection(sim):
    arm = DobotArm(sim.port)
    for call in (arm.pose, arm.home, arm.suction_on, arm.stop, arm.alarms, lambda: arm.move_to(220, 0, 30)):
        with pytest.raises(ArmNotConnected):
            call()
    assert not sim.commands()  # construction did no I/O


def test_port_not_found_and_not_a_dobot(tmp_path):
    with pytest.raises(PortUnavailable, match="not found"):
        DobotArm(str(tmp_path / "ttyUSB9")).connect()
    master, slave = os.openpty()  # a serial device where nothing answers
    try:
        with pytest.raises(PortUnavailable, match="no Dobot answered"):
            DobotArm(os.ttyname(slave), reply_timeout_s=0.1, retries=0).connect()
    finally:
        os.close(master)
        os.close(slave)


def test_a_second_cardbot_cannot_drive_the_same_arm(sim, tmp_path):
    with DobotArm(sim.port) as first:
        with pytest.raises(PortUnavailable, match="another cardbot"):
            DobotArm(sim.port).connect()  # same data dir: the lock file
        with pytest.raises(PortUnavailable, match="busy"):
            DobotArm(sim.port, lock_dir=tmp_path / "elsewhere").connect()  # pyserial's exclusive flock
        assert first.pose().x_mm == 200.0
    with DobotArm(sim.port) as again:  # released on disconnect
        assert again.pose().x_mm == 200.0


def test_second_process_is_refused_while_the_first_holds_the_port(sim):
    with DobotArm(sim.port):
        code = f"from cardbot.arm.dobot import DobotArm\nDobotArm({sim.port!r}).connect()"
        run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert run.returncode != 0 and "PortUnavailable" in run.stderr


def test_safety_refusal_sends_nothing(sim):
    with DobotArm(sim.port) as arm:
        before = len(sim.commands(p.Cmd.PTP_CMD))
        with pytest.raises(Unreachable, match="farther than 320"):
            arm.move_to(400.0, 0.0, 30.0)
        arm.move_to(200.0, 0.0, -40.0)  # straight down: fine
        with pytest.raises(Unreachable, match="travel height"):
            arm.move_to(200.0, 120.0, -40.0)  # across the table at card height: refused
        assert len(sim.commands(p.Cmd.PTP_CMD)) == before + 1  # only the first, legal, descent


def test_task_area_limits_the_descent(sim):
    area = SafetyLimits(task_area_mm=((180.0, -60.0), (280.0, -60.0), (280.0, 60.0), (180.0, 60.0)))
    with DobotArm(sim.port, limits=area) as arm:
        arm.move_to(250.0, 0.0, -30.0, mode="jump")
        with pytest.raises(Unreachable, match="task area"):
            arm.move_to(250.0, 100.0, -30.0, mode="jump")


def test_jump_home_and_modes(sim):
    with DobotArm(sim.port) as arm:
        arm.move_to(220.0, -60.0, -40.0, mode="jump")
        jump = sim.commands(p.Cmd.PTP_JUMP_PARAMS)[-1]
        assert p.unpack_floats(jump.params, 2)[1] >= 20.0  # lifts to at least the travel height
        assert arm.move_to(225.0, -60.0, -40.0, mode="movl").x_mm == pytest.approx(225.0)
        assert arm.home().xyz_mm() == pytest.approx((200.0, 0.0, 50.0), abs=1e-3)
        with pytest.raises(ArmError, match="unknown move mode"):
            arm.move_to(220, 0, 30, mode="fly")


def test_ctrl_c_during_motion_stops_at_once_and_leaves_the_arm_usable():
    with DobotSimulator(time_scale=0.5) as sim, DobotArm(sim.port) as arm:
        arm.suction_on()

        def interrupt():
            end = time.monotonic() + 10
            while not sim.moving and time.monotonic() < end:
                time.sleep(0.002)
            time.sleep(0.05)
            os.kill(os.getpid(), signal.SIGINT)

        threading.Thread(target=interrupt, daemon=True).start()
        with pytest.raises(KeyboardInterrupt):
            arm.move_to(200.0, 150.0, 50.0, mode="movl")
        assert not sim.moving and sim.queue_length == 0 and not sim.pump_on
        assert 0 < sim.pose_mm[1] < 150.0  # stopped part way
        assert sim.commands()[-1].name() == "QUEUED_CMD_START_EXEC"  # force-stop, clear, pump off, restart
        assert arm.move_to(200.0, 10.0, 50.0, mode="movl").y_mm == pytest.approx(10.0)


EXIT_SCRIPT = textwrap.dedent("""
    import os, signal, sys, time
    from cardbot.arm.dobot import DobotArm, exit_on_sigterm
    exit_on_sigterm()
    how = sys.argv[2]
    arm = DobotArm(sys.argv[1])
    if how == "no-disconnect":
        arm.connect(); arm.suction_on(); sys.exit(0)       # forgot disconnect: atexit turns it off
    with arm:
        arm.suction_on()
        if how == "exception":
            raise RuntimeError("a bug in the caller")
        if how == "sigterm":
            print("ready", flush=True); time.sleep(30)
        if how == "ctrl-c":
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(30)
""")


@pytest.mark.parametrize("how", ["no-disconnect", "exception", "sigterm", "ctrl-c"])
def test_pump_is_off_however_the_program_exits(sim, how, tmp_path):
    script = tmp_path / "drive.py"
    script.write_text(EXIT_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script), sim.port, how], cwd=ROOT, env=os.environ | {
        "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if how == "sigterm":
        assert proc.stdout.readline().strip() == "ready"
        assert sim.pump_on
        proc.terminate()
    proc.wait(timeout=30)
    assert any(e.holding for e in sim.suction_events)  # the pump was on ...
    assert not sim.pump_on  # ... and is off after the process ended
    assert proc.returncode != 0 or how == "no-disconnect"


def test_dry_run_records_checks_and_moves_nothing():
    lines = []
    with DryRunArm(echo=lines.append) as arm:
        arm.home()
        arm.move_to(230.0, 20.0, 30.0)
        arm.suction_on()
        with pytest.raises(Unreachable):
            arm.move_to(0.0, 0.0, 0.0)
        assert arm.pose().xyz_mm() == (230.0, 20.0, 30.0) and arm.pump_on
    assert not arm.pump_on and arm.commands[-2:] == ["suction off (pump off)", "disconnect"]
    assert "move movj to x=230.0 y=20.0 z=30.0 r=0.0" in arm.commands
    assert all(line.startswith("[dry-run] ") for line in lines) and len(lines) == len(arm.commands)


def test_make_arm_sim_backend_is_the_dobot_code_over_a_pty():
    arm = make_arm("sim", time_scale=10)
    assert isinstance(arm, DobotArm) and arm.name == "sim"
    with arm:
        assert arm.port.startswith("/dev/")
        assert arm.move_to(230.0, 0.0, 40.0).x_mm == pytest.approx(230.0)
        arm.suction_on()
        assert arm.simulator.holding
    assert not arm.simulator.pump_on and not arm.connected
    with pytest.raises(ArmError, match="unknown arm backend"):
        make_arm("teleport")


def test_pydobot_version_pin_is_checked(monkeypatch):
    import importlib.metadata as md

    from cardbot.arm import dobot

    monkeypatch.setattr(md, "version", lambda name: "1.3.3")
    with pytest.raises(ArmError, match="written against 1.3.2"):
        dobot.check_pydobot_version()


def test_importing_the_arm_package_imports_no_serial_code():
    code = "import sys, cardbot.arm, cardbot.arm.safety; print('serial' in sys.modules, 'pydobot' in sys.modules)"
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert run.stdout.strip() == "False False"
