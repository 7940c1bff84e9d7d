"""The emulated controller's parts on their own (no sockets, no ur_rtde):
the RTDE codec, the arm's ramps, the control script's register protocol,
the watchdog and the safety system on the controller's clock."""
import struct

import numpy as np
import pytest

from cohaptics.robot.kinematics import UR10
from cohaptics.robot.sim import HOME_Q
from cohaptics.uremu import ControllerConfig, EmulatedRobot
from cohaptics.uremu.arm import JointArm
from cohaptics.uremu.dashboard import answer
from cohaptics.uremu.program import COMMANDS
from cohaptics.uremu.wire import MessageReader, Recipe, frame, variable_type

NEEDS_UR_RTDE = False
SCRIPT = "def rtde_control():\n    global reg_offset_int = 0\n    textmsg(\"RTDE Control Script Loaded\")\nend\n"


def test_guide_types_and_not_found():
    assert variable_type("actual_q", "output") == "VECTOR6D"
    assert variable_type("safety_status_bits", "output") == "UINT32"
    assert variable_type("output_int_register_47", "output") == "INT32"
    assert variable_type("output_int_register_48", "output") == "NOT_FOUND"
    assert variable_type("input_double_register_3", "input") == "DOUBLE"
    assert variable_type("output_int_register_0", "input") == "NOT_FOUND"  # outputs cannot be written
    assert variable_type("actual_qq", "output") == "NOT_FOUND"
    r = Recipe(1, ["timestamp", "nope"], "output", 500.0)
    assert not r.valid and r.reply() == b"\x00DOUBLE,NOT_FOUND"


def test_recipe_packs_the_guide_layout():
    r = Recipe(3, ["timestamp", "actual_q", "robot_mode", "runtime_state", "actual_digital_input_bits"], "output")
    payload = r.pack({"timestamp": 1.5, "actual_q": tuple(range(6)), "robot_mode": -1, "runtime_state": 2})
    assert payload == struct.pack(">Bd6diIQ", 3, 1.5, *range(6), -1, 2, 0)
    inp = Recipe(2, ["input_int_register_0", "input_double_register_0"], "input")
    assert inp.unpack(struct.pack(">Bid", 2, 9, 0.25)) == {"input_int_register_0": 9, "input_double_register_0": 0.25}


def test_reader_splits_a_stream_and_refuses_absurd_sizes():
    rd = MessageReader()
    data = frame(86, b"\x00\x02") + frame(83)
    got = list(rd.feed(data[:4])) + list(rd.feed(data[4:]))
    assert got == [(86, b"\x00\x02"), (83, b"")]
    with pytest.raises(ValueError):
        list(MessageReader().feed(struct.pack(">HB", 2, 85)))


def test_speedj_ramps_the_leading_joint_at_the_given_acceleration():
    arm = JointArm(UR10, HOME_Q, accel_max=15.0)
    arm.speed([0.4, -0.2, 0, 0, 0, 0], 2.0)  # leading joint 0 at 2 rad/s^2, joint 1 in proportion
    for _ in range(50):  # 0.1 s at 2 ms
        arm.step(0.002)
    np.testing.assert_allclose(arm.qd[:2], [0.2, -0.1], atol=1e-9)
    for _ in range(100):
        arm.step(0.002)
    np.testing.assert_allclose(arm.qd[:2], [0.4, -0.2], atol=1e-9)
    arm.stop(4.0)
    for _ in range(50):
        arm.step(0.002)
    np.testing.assert_allclose(arm.qd[:2], [0.0, 0.0], atol=1e-9)  # 0.4 rad/s at 4 rad/s^2: 0.1 s
    assert arm.mode == "hold"


def test_speed_limits_slider_and_acceleration_cap():
    arm = JointArm(UR10, HOME_Q, accel_max=15.0)
    arm.speed([50.0, 0, 0, 0, 0, 0], 1000.0)
    arm.speed_fraction = 0.5
    arm.step(0.002)
    assert arm.qd[0] == pytest.approx(15.0 * 0.002)  # the emulator's joint acceleration limit
    for _ in range(2000):
        arm.step(0.002)
    assert arm.qd[0] == pytest.approx(UR10.qd_max[0] * 0.5)


def _running(**cfg):
    robot = EmulatedRobot(ControllerConfig(**cfg))
    robot.upload(SCRIPT)
    assert robot.program is not None
    robot.tick()
    return robot


def _send(robot, cmd, *floats):
    vals = {"input_int_register_0": cmd}
    vals.update({"input_double_register_%d" % i: v for i, v in enumerate(floats)})
    robot.write_inputs(vals)
    robot.tick()
    return robot.outputs()["output_int_register_0"]


def test_register_protocol_ready_done_and_realtime():
    robot = _running()
    assert robot.outputs()["output_int_register_0"] == 1  # ready
    assert _send(robot, 9, 0.1, 0, 0, 0, 0, 0, 1.5, 0.01) == 1  # speedJ: realtime, ready again at once
    assert robot.arm.mode == "speed"
    assert _send(robot, 15, 4.0) == 2  # speedStop: done
    assert _send(robot, 15, 4.0) == 2  # the same command is not run twice
    assert _send(robot, 0) == 1
    assert robot.program.commands == 2
    assert _send(robot, 255) == 0 and robot.program is None  # stopScript ends the program
    assert robot.outputs()["runtime_state"] == 1


def test_a_command_not_emulated_stops_the_program_naming_it():
    robot = _running()
    _send(robot, 3)  # moveL
    assert robot.program is None
    ev = robot.events_since(0)[-1]
    assert ev.kind == "program_stopped" and "command 3 is not emulated" in ev.text
    assert all(name in ev.text for name, _ in COMMANDS.values())


def test_other_urscript_is_not_run():
    robot = EmulatedRobot(ControllerConfig())
    robot.upload("def prog():\n  movej([0,0,0,0,0,0])\nend\n")
    assert robot.program is None and robot.events_since(0)[-1].kind == "script_rejected"


def test_watchdog_stops_the_program_within_its_period_of_controller_time():
    robot = _running()
    _send(robot, 35, 10.0)  # setWatchdog 10 Hz: 100 ms
    _send(robot, 0)
    _send(robot, 9, 0.3, 0, 0, 0, 0, 0, 5.0, 0.01)
    for _ in range(40):  # kicks every 40 ms keep it alive
        for _ in range(20):
            robot.tick()
        robot.write_inputs({"input_int_register_0": 9})
    assert robot.program is not None and robot.arm.qd[0] == pytest.approx(0.3)
    kicked = robot.time
    while robot.program is not None:
        robot.tick()
    assert 0.100 < robot.time - kicked <= 0.100 + 2 * robot.period
    assert robot.arm.mode == "stopping"
    while robot.arm.moving:
        robot.tick()
    assert robot.time - kicked == pytest.approx(0.1 + 0.3 / 10.0, abs=3 * robot.period)  # program-stop decel


def test_protective_stop_bits_decel_and_unlock_delay():
    robot = _running(unlock_delay_s=0.5)
    _send(robot, 9, 0.5, 0, 0, 0, 0, 0, 10.0, 0.01)
    for _ in range(100):
        robot.tick()
    robot.protective_stop("test")
    out = robot.outputs()
    assert out["safety_status_bits"] == (1 << 2) | (1 << 10) and out["safety_mode"] == 3
    assert out["robot_status_bits"] == 1  # powered, no program
    n = 0
    while robot.arm.moving:
        robot.tick()
        n += 1
    assert n * robot.period == pytest.approx(0.5 / 15.0, abs=2 * robot.period)
    assert answer(robot, "unlock protective stop").startswith("Cannot unlock")
    for _ in range(int(0.5 / robot.period)):
        robot.tick()
    assert answer(robot, "unlock protective stop") == "Protective stop releasing"
    assert robot.outputs()["safety_status_bits"] == 1


def test_emergency_stop_bits_and_brakes():
    robot = _running()
    robot.emergency_stop()
    robot.tick()
    out = robot.outputs()
    assert out["safety_status_bits"] == (1 << 6) | (1 << 7) | (1 << 10) and out["robot_mode"] == 5
    robot.upload(SCRIPT)
    assert robot.program is None  # no program runs in an emergency stop
    robot.release_emergency_stop()
    assert answer(robot, "brake release") == "Brake releasing" and robot.robot_mode == 7


def test_teach_mode_follows_a_push_and_only_in_teach_mode():
    robot = _running()
    robot.push([0.2, 0, 0, 0, 0, 0])
    for _ in range(50):
        robot.tick()
    assert robot.arm.q[0] == HOME_Q[0]  # not in teach mode: the arm holds
    _send(robot, 18)
    for _ in range(100):
        robot.tick()
    assert robot.arm.q[0] > HOME_Q[0] + 0.01
    assert _send(robot, 19) == 2 and robot.arm.mode == "teach"  # no 0 in between: not a new command
    _send(robot, 0)
    _send(robot, 19)
    for _ in range(100):
        robot.tick()
    q = robot.arm.q[0]
    robot.push([0.2, 0, 0, 0, 0, 0])
    for _ in range(50):
        robot.tick()
    assert robot.arm.q[0] == q


def test_dashboard_answers_as_a_controller():
    robot = _running()
    assert answer(robot, "PolyscopeVersion").startswith("URSoftware 5.11")
    assert answer(robot, "is in remote control") == "true"
    assert answer(robot, "robotmode") == "Robotmode: RUNNING"
    assert answer(robot, "safetystatus") == "Safetystatus: NORMAL"
    assert answer(robot, "programState") == "PLAYING rtde_control"
    assert answer(robot, "stop") == "Stopped" and answer(robot, "stop") == "Failed to execute: stop"
    assert answer(robot, "power off") == "Powering off" and answer(robot, "robotmode") == "Robotmode: POWER_OFF"
    assert answer(robot, "fly") == "could not understand: 'fly'"


def test_config_is_validated():
    with pytest.raises(ValueError, match="series"):
        ControllerConfig(series="cb2")
    with pytest.raises(ValueError, match="frequency"):
        ControllerConfig(frequency=0.0)
    assert ControllerConfig(series="cb3").rate_hz == 125.0


def _rtde_client(host):
    import socket

    s = socket.create_connection((host, 30004), timeout=10)

    def ask(t, payload=b""):
        s.sendall(frame(t, payload))
        head = s.recv(3)
        size, typ = struct.unpack(">HB", head)
        body = b""
        while len(body) < size - 3:
            body += s.recv(size - 3 - len(body))
        return typ, body
    return s, ask


def test_a_malformed_client_is_dropped_and_changes_nothing_else():
    from ur_fixtures import free_address

    from cohaptics.uremu import URController

    host = free_address()
    with URController(host) as ctl:
        good, ask = _rtde_client(host)
        assert ask(86, struct.pack(">H", 2)) == (86, b"\x01")
        assert ask(79, struct.pack(">d", 125.0) + b"timestamp,actual_q,")[1] == b"\x01DOUBLE,VECTOR6D"
        assert ask(73, b"input_int_register_0,")[1] == b"\x01INT32"
        assert ask(83) == (83, b"\x01")
        bad, _ = _rtde_client(host)
        bad.sendall(struct.pack(">HB", 1, 85))  # a size smaller than its own header
        assert bad.recv(10) == b""  # that client is dropped
        good.sendall(frame(85, struct.pack(">Bi", 7, 99)))  # an input package for a recipe never set up
        good.sendall(frame(85, struct.pack(">Bi", 1, 5)))  # and a good one
        t_before = None
        for _ in range(5):  # the good client keeps getting fresh packages
            size, typ = struct.unpack(">HB", good.recv(3))
            body = b""
            while len(body) < size - 3:
                body += good.recv(size - 3 - len(body))
            t = struct.unpack(">Bd", body[:9])[1]
            assert typ == 85 and (t_before is None or t > t_before)
            t_before = t
        good.close()
        bad.close()
        assert ctl.rejected_packages == 1 and ctl.robot.registers.get("input_int_register_0") == 5
        assert ctl.error is None
