"""The course bridge: its wire and calls over a real socket (against a recording fake of the
course API and against the emulation), its deadlines, a bridge lost mid-match, and that the
module the lab runs is Python 3.8 code with the standard library only."""

from __future__ import annotations

import ast
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from app.backends.base import BackendUnavailable
from app.backends.course import bridge
from app.backends.course.client import (
    BridgeClient,
    BridgeImageSource,
    BridgeLost,
    CourseCallError,
    RemoteArm,
    RemoteDetector,
    hello,
)
from course_fakes import FakeCourse, served
from states.robot import BackendError, BackendLost

ROOT = Path(__file__).resolve().parents[1]
# what the lab's Python runs: the bridge and the packages Python imports on the way to it
LAB_MODULES = ["app/__init__.py", "app/backends/__init__.py", "app/backends/course/__init__.py",
               "app/backends/course/bridge.py"]
COURSE_MODULES = {"rospy", "core", "sensor_msgs"}  # the course's environment on the lab
CALL_TIMEOUT_S = 5.0  # [s] wall, generous: these calls take microseconds


def _client(port: int, timeout_s: float = CALL_TIMEOUT_S) -> BridgeClient:
    return BridgeClient("127.0.0.1", port, timeout_s, "blue")


def test_calls_go_to_the_course_objects_and_come_back_as_plain_values():
    """hello, time, sleep, an arm call with arguments, the gripper, the detector: each reaches
    the fake course's object and its numpy results arrive as numbers."""
    course = FakeCourse()
    course.detector.detections = [("cube2_static", np.eye(4))]
    with served(course) as port:
        c = _client(port)
        info = hello(c, "blue")
        assert info["protocol"] == bridge.PROTOCOL and info["team_param"] == "blue"
        assert c.call("time") == 100.0
        c.call("sleep", 0.5)
        assert course.now == 100.5
        arm = RemoteArm(c)
        q = np.linspace(-0.5, 0.5, 7)
        arm.safe_set_joint_positions_velocities(q, np.zeros(7))
        np.testing.assert_allclose(arm.get_positions(), q, err_msg="the streamed command")
        assert arm.exec_gripper_cmd(0.05, 20.0) is True
        assert course.arm.calls[-1] == ("gripper", 0.05, 20.0)
        assert arm.get_gripper_state()["position"] == [0.025, 0.025]
        (name, H), = RemoteDetector(c, "").get_detections()
        assert name == "cube2_static" and H.shape == (4, 4)
        c.close()


def test_a_camera_frame_crosses_as_raw_bytes_and_decodes_as_on_the_robot():
    """The newest Image arrives with its intrinsics, decoded by the hardware's code; no frame
    yet is None, not an error."""
    course = FakeCourse()
    course.publishing = False
    with served(course) as port:
        c = _client(port)
        source = BridgeImageSource(c)
        assert source() is None
        course.publishing = True
        image, K = source()
        assert image.shape == (448, 800, 3) and image.dtype == np.uint8 and image[0, 0, 0] == 128
        assert K[0, 0] == 494.0 and source.frames == 1
        c.close()


def test_errors_are_one_line_and_only_course_calls_are_forwarded():
    """A course call that raises comes back as CourseCallError naming it; a call outside the
    allowed list (even one the object has) is refused with the list; the bridge keeps serving
    after both."""
    course = FakeCourse()
    with served(course) as port:
        c = _client(port)
        with pytest.raises(CourseCallError, match=r"arm.boom: BridgeError: unknown call .*"
                                                  r"get_positions"):
            c.call("arm.boom")
        with pytest.raises(CourseCallError, match="sleep: TypeError"):
            c.call("sleep", "soon", "later")
        assert c.call("time") == 100.0  # still serving
        c.close()


def test_a_team_mismatch_is_one_line_naming_both():
    """The ROS parameter `team` differs from ours: hello refuses with both values."""
    with served(FakeCourse(team_param="red")) as port:
        c = _client(port)
        with pytest.raises(BackendError, match=r"team mismatch: --team blue but the ROS "
                                               r"parameter team is 'red'"):
            hello(c, "blue")
        c.close()


def test_no_bridge_is_one_line_naming_the_command_that_starts_it():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(BackendUnavailable) as err:
        BridgeClient("127.0.0.1", port, 1.0, "red")
    assert "python3 -m app.backends.course.bridge --team red" in str(err.value)
    assert "\n" not in str(err.value)


def test_a_bridge_that_does_not_answer_is_lost_at_the_call_deadline():
    """A peer that accepts and never answers: the call raises BridgeLost after the deadline
    (no hang), and every later call fails at once."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    held = []
    threading.Thread(target=lambda: held.append(server.accept()), daemon=True).start()
    c = _client(server.getsockname()[1], timeout_s=0.3)
    t = time.monotonic()
    with pytest.raises(BridgeLost, match="did not answer time within 0.3 s"):
        c.call("time")
    assert time.monotonic() - t < 2.0
    with pytest.raises(BackendLost, match="closed"):
        c.call("time")
    server.close()


def test_a_bridge_that_closes_mid_call_is_lost_with_one_message():
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)

    def close_on_first_request():
        conn, _ = server.accept()
        conn.recv(16)
        conn.close()

    threading.Thread(target=close_on_first_request, daemon=True).start()
    c = _client(server.getsockname()[1])
    with pytest.raises(BridgeLost, match="went away during arm.get_positions"):
        RemoteArm(c).get_positions()
    server.close()


def test_the_wire_refuses_an_oversized_message():
    a, b = socket.socketpair()
    a.sendall(bridge.HEADER.pack(bridge.MAX_MESSAGE + 1))
    with pytest.raises(bridge.BridgeError, match="not a bridge peer"):
        bridge.receive(b)
    a.close()
    b.close()


# -- the client's own contract ------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_no_bridge_names_the_address_the_reason_and_a_team_placeholder():
    """No bridge listening: the one line names host:port, the OS's reason for the refusal (its
    text, not the errno's repr), and without a team the start command's --team TEAM."""
    import errno

    port = _free_port()
    with pytest.raises(BackendUnavailable) as err:
        BridgeClient("127.0.0.1", port, 1.0)
    text = str(err.value)
    assert text.startswith(f"no course bridge at 127.0.0.1:{port} "
                           f"({os.strerror(errno.ECONNREFUSED)}): ")
    assert text.endswith(f"`{bridge.START_COMMAND.format(team='TEAM')}`")


def test_the_connect_deadline_is_two_seconds_unless_given(monkeypatch):
    """The connection attempt gets connect_timeout_s (2 s by default) as its deadline; one that
    times out (no errno, no strerror) is named by its message."""
    from app.backends.course import client as client_module

    asked = []

    def create_connection(address, timeout=None):
        asked.append(timeout)
        raise socket.timeout("timed out")

    monkeypatch.setattr(client_module.socket, "create_connection", create_connection)
    with pytest.raises(BackendUnavailable, match=r"at 10\.0\.0\.9:5200 \(timed out\): "):
        BridgeClient("10.0.0.9", 5200, 1.0, "red")
    with pytest.raises(BackendUnavailable):
        BridgeClient("10.0.0.9", 5200, 1.0, "red", connect_timeout_s=0.5)
    assert asked == [2.0, 0.5]


def test_the_client_counts_the_calls_the_bridge_answered():
    """`calls` (in the match report) is the number of answered calls: 0 on connecting, one per
    call after."""
    with served(FakeCourse()) as port:
        c = _client(port)
        assert c.calls == 0
        hello(c, "blue")
        c.call("time")
        c.call("sleep", 0.1)
        assert c.calls == 3
        c.close()


def test_close_tells_the_bridge_and_later_calls_fail_at_once():
    """close() sends the bridge the close call (on which a franka-sim bridge exits), and the
    client is closed after: a call raises BridgeLost naming it closed, a second close is a
    no-op."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    got = []

    def peer():
        conn, _ = server.accept()
        with conn:
            message, _ = bridge.receive(conn)
            got.append(message)
            bridge.send(conn, {"ok": True, "value": None})

    thread = threading.Thread(target=peer, daemon=True)
    thread.start()
    c = _client(server.getsockname()[1])
    c.close()
    thread.join(CALL_TIMEOUT_S)
    assert got == [{"call": "close", "args": []}]
    with pytest.raises(BridgeLost, match="is closed"):
        c.call("time")
    c.close()
    server.close()


def test_a_bridge_gone_after_a_request_is_lost_with_the_error_and_later_calls_fail_at_once():
    """The peer reads the whole request and closes: BridgeLost names the call and the error
    (EOFError: the peer closed the connection); the next call fails at once as closed, without
    touching the dead socket."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)

    def read_one_then_close():
        conn, _ = server.accept()
        bridge.receive(conn)
        conn.close()

    threading.Thread(target=read_one_then_close, daemon=True).start()
    c = _client(server.getsockname()[1])
    with pytest.raises(BridgeLost, match=r"went away during arm\.get_velocities \(EOFError: "
                                         r"the peer closed the connection\)"):
        RemoteArm(c).get_velocities()
    with pytest.raises(BridgeLost, match="is closed"):
        c.call("time")
    server.close()


class ArgsArm:
    """A course arm that records each call's name and exact arguments; get_positions adds the
    two fingers when include_gripper is true, as the course's ArmController does."""

    def __init__(self):
        self.seen: list[tuple] = []

    def __getattr__(self, name):
        def call(*args):
            self.seen.append((name, args))
            if name in ("get_positions", "get_velocities"):
                fingers = [0.04, 0.04] if args and args[0] else []
                return [0.1] * 7 + fingers
            if name == "neutral_position":
                return list(range(7))
            return None
        return call


def test_every_arm_call_reaches_the_course_with_its_arguments():
    """Each RemoteArm method calls the course's method of its name with the arguments given (or
    the course's defaults: no gripper joints, a 10 s move with a 0.00085 threshold, a gripper
    command without a force for a move), numbers as floats even when given as whole numbers;
    the arm's replies arrive as float arrays, with the fingers only when asked for."""
    course = FakeCourse()
    course.arm = ArgsArm()
    with served(course) as port:
        c = _client(port)
        arm = RemoteArm(c)
        assert arm.get_positions().shape == (7,) and arm.get_positions(True).shape == (9,)
        assert arm.get_velocities().shape == (7,) and arm.get_velocities(True).shape == (9,)
        arm.safe_set_joint_positions_velocities([0] * 7, np.zeros(7, dtype=int))
        arm.safe_move_to_position([0] * 7)
        arm.safe_move_to_position(np.ones(7), 5.0, 0.001)
        arm.exec_gripper_cmd(0.08)
        arm.exec_gripper_cmd(0, 20)
        arm.enable_robot()
        arm.set_gripper_speed(1)
        neutral = arm.neutral_position()
        c.close()
    np.testing.assert_array_equal(neutral, np.arange(7.0))
    assert neutral.dtype == np.float64
    assert course.arm.seen == [
        ("get_positions", (False,)), ("get_positions", (True,)),
        ("get_velocities", (False,)), ("get_velocities", (True,)),
        ("safe_set_joint_positions_velocities", ([0.0] * 7, [0.0] * 7)),
        ("safe_move_to_position", ([0.0] * 7, 10.0, 0.00085)),
        ("safe_move_to_position", ([1.0] * 7, 5.0, 0.001)),
        ("exec_gripper_cmd", (0.08, None)), ("exec_gripper_cmd", (0.0, 20.0)),
        ("enable_robot", ()), ("set_gripper_speed", (1.0,)), ("neutral_position", ())]
    stream, move, _, _, grasp, _, speed, _ = course.arm.seen[4:]
    crossed = stream[1][0] + stream[1][1] + move[1][0] + list(grasp[1] + speed[1])
    assert {type(v) for v in crossed} == {float}, "whole numbers cross as floats"


def test_missing_readings_stay_none_and_whole_numbers_arrive_as_floats():
    """A course reply of None (no joint state yet, no camera mount) is None, not an array of
    nan; a mount or a detection pose given in whole numbers (an integer identity) arrives as a
    float array, as every reading does."""
    course = FakeCourse()
    course.arm.states_available = False
    course.detector.mount = np.eye(4, dtype=int)
    course.detector.detections = [("cube1_static", np.eye(4, dtype=int))]
    with served(course) as port:
        c = _client(port)
        arm = RemoteArm(c)
        assert arm.get_positions() is None and arm.get_velocities() is None
        detector = RemoteDetector(c, "")
        mount = detector.get_H_ee_camera()
        (_, H), = detector.get_detections()
        course.detector.mount = None
        assert detector.get_H_ee_camera() is None
        c.close()
    for value in (mount, H):
        assert value.dtype == np.float64
        np.testing.assert_array_equal(value, np.eye(4))


def test_the_detector_keeps_the_feed_it_is_given():
    """The feed (what produces the detections; the match report names it) is the one given."""
    with served(FakeCourse()) as port:
        c = _client(port)
        assert RemoteDetector(c, "the lab's AprilTag pipeline").feed == (
            "the lab's AprilTag pipeline")
        c.close()


def test_the_same_camera_frame_is_not_delivered_twice():
    """The bridge's newest frame read again (no new image since) is not a new frame: the image
    source counts one; a new image is the second."""
    course = FakeCourse()
    with served(course) as port:
        c = _client(port)
        source = BridgeImageSource(c)
        assert source() is not None and source.frames == 1
        course.publishing = False  # the topics keep the last image
        assert source() is not None and source.frames == 1
        course.publishing = True
        source()
        assert source.frames == 2
        c.close()


def test_a_protocol_or_team_mismatch_names_both_sides(monkeypatch):
    """hello refuses a bridge of another protocol, naming both protocol numbers, and one started
    for the other team, naming both teams and the fix."""
    with served(FakeCourse(team_param="red"), team="red") as port:
        c = _client(port)
        with pytest.raises(BackendError) as err:
            hello(c, "blue")
        assert str(err.value) == ("team mismatch: this controller plays blue, the bridge was "
                                  "started with --team red: restart it with --team blue")
        c.close()
    real_hello = bridge.Bridge.hello
    monkeypatch.setattr(bridge.Bridge, "hello",
                        lambda self: dict(real_hello(self), protocol=bridge.PROTOCOL + 1))
    with served(FakeCourse()) as port:
        c = _client(port)
        with pytest.raises(BackendError) as err:
            hello(c, "blue")
        assert str(err.value).startswith(
            f"the course bridge at 127.0.0.1:{port} speaks protocol {bridge.PROTOCOL + 1}, "
            f"this controller {bridge.PROTOCOL}: ")
        c.close()


# -- the lab's Python -------------------------------------------------------------------------


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            out.add(node.module.split(".")[0] if node.module.split(".")[0] != "app"
                    else node.module)
    return out


@pytest.mark.parametrize("name", LAB_MODULES)
def test_the_lab_modules_parse_as_python_3_8(name):
    """Each module the lab's Python 3.8 runs parses with the 3.8 grammar."""
    ast.parse((ROOT / name).read_text(), filename=name, feature_version=(3, 8))


@pytest.mark.parametrize("name", LAB_MODULES)
def test_the_lab_modules_import_the_standard_library_and_the_course_only(name):
    """No numpy, no pydantic, nothing of ours but the franka-sim emulation (imported only under
    --emulate, on our Python)."""
    allowed = set(sys.stdlib_module_names) | COURSE_MODULES | {
        "app.backends.course.emulated_lab", "__future__"}
    assert _imports(ROOT / name) - allowed == set()


def test_vermin_finds_nothing_newer_than_python_3_8_in_the_lab_modules():
    """vermin (a minimum-version detector: syntax, library functions, annotations) says every
    lab module runs on Python 3.8."""
    vermin = shutil.which("vermin", path=os.path.dirname(sys.executable))
    if vermin is None:
        pytest.skip("vermin is in the test extra")
    done = subprocess.run([vermin, "--no-tips", "--violations", "-t=3.8-", "--eval-annotations",
                           "--backport", "typing", *LAB_MODULES], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr


def _python38() -> str | None:
    """A Python 3.8 interpreter that runs (pyenv's shim may name one it will not run)."""
    import glob

    found = [shutil.which("python3.8")] + sorted(
        glob.glob(os.path.expanduser("~/.pyenv/versions/3.8*/bin/python3.8")))
    for exe in filter(None, found):
        try:
            done = subprocess.run([exe, "-c", "import sys; print(sys.version_info[:2])"],
                                  capture_output=True, text=True, timeout=20)
        except OSError:
            continue
        if done.returncode == 0 and done.stdout.strip() == "(3, 8)":
            return exe
    return None


PY38 = _python38()
FAKE_ROS = {
    # a recording fake of the lab's environment: rospy, core.interfaces, sensor_msgs (the test
    # states each behaviour); Python 3.8 only needs to run the bridge over it
    "rospy/__init__.py": """
        import time
        _params = {"team": "red"}
        subscribers = []
        def init_node(name, disable_signals=False): pass
        def get_param(name, default=None): return _params.get(name, default)
        def get_time(): return 42.0
        def sleep(s): pass
        class Subscriber:
            def __init__(self, topic, kind, cb, queue_size=1): subscribers.append(topic)
    """,
    "core/__init__.py": "",
    "core/interfaces.py": """
        class ArmController:
            def get_positions(self, include_gripper=False): return [0.1] * 7
            def get_velocities(self, include_gripper=False): return [0.0] * 7
        class ObjectDetector:
            def get_detections(self): return []
            def get_H_ee_camera(self): return [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],
                                               [0, 0, 0, 1]]
    """,
    "sensor_msgs/__init__.py": "",
    "sensor_msgs/msg.py": "class Image: pass\nclass CameraInfo: pass\n",
}


@pytest.mark.skipif(PY38 is None, reason="no python3.8 on this machine (the lab's Python)")
def test_the_bridge_runs_on_python_3_8_over_a_fake_lab_environment(tmp_path):
    """The real Python 3.8 runs the bridge (its LabCourse) over a recording fake of rospy and
    core.interfaces; this controller talks to it: protocol, team, joint states."""
    for name, text in FAKE_ROS.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(textwrap.dedent(text))
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{tmp_path}")
    proc = subprocess.Popen([PY38, "-m", "app.backends.course.bridge", "--team", "red",
                             "--port", "0", "--once"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("bridge: serving the course API for team red"), (
            line + proc.stderr.read())
        c = BridgeClient("127.0.0.1", int(line.rsplit(":", 1)[1]), CALL_TIMEOUT_S, "red")
        info = hello(c, "red")
        assert info["python"].startswith("3.8.")
        np.testing.assert_allclose(RemoteArm(c).get_positions(), [0.1] * 7)
        assert c.call("time") == 42.0
        c.close()
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()
        proc.wait()


@pytest.mark.skipif(PY38 is None, reason="no python3.8 on this machine (the lab's Python)")
def test_the_bridge_on_python_3_8_refuses_a_team_parameter_that_is_not_ours(tmp_path):
    """Started for blue where the ROS parameter says red: one line naming both, exit 2."""
    for name, text in FAKE_ROS.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(textwrap.dedent(text))
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{tmp_path}")
    done = subprocess.run([PY38, "-m", "app.backends.course.bridge", "--team", "blue",
                           "--port", "0"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=30)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "bridge: error: ROS parameter team is 'red', the bridge was started with --team blue: "
        "set it (rosparam set team blue) or start the bridge for 'red'"]


# -- over the emulation ------------------------------------------------------------------------


KILL_AFTER_STREAMED = 200  # [commands] streamed to the arm before the test kills the bridge


def test_a_franka_sim_match_whose_bridge_dies_ends_with_one_error_and_a_report(monkeypatch):
    """The bridge's child process is killed mid-match: the match ends there (no Recover loop,
    no hang), the report says what was lost, and nothing more is asked of the dead bridge."""
    from app.backends.course import client, session
    from app.match import play
    from settings import load_settings

    children = []
    original = session.BridgeProcess.__init__

    def spawn(self, settings):
        original(self, settings)
        children.append(self)

    # killed once the match is under way (the arm has been streamed KILL_AFTER_STREAMED
    # commands, a second or so of the calibration's first move), not after a wall-clock time:
    # on a loaded machine the child may not even be serving yet after any fixed time
    answered = client.BridgeClient.call_with_blob
    streamed = []

    def call_then_kill(self, name, *args):
        out = answered(self, name, *args)
        if name == "arm.safe_set_joint_positions_velocities":
            streamed.append(name)
            if len(streamed) == KILL_AFTER_STREAMED:
                children[0].proc.kill()
                children[0].proc.wait(timeout=CALL_TIMEOUT_S)
        return out

    monkeypatch.setattr(session.BridgeProcess, "__init__", spawn)
    monkeypatch.setattr(client.BridgeClient, "call_with_blob", call_then_kill)
    settings = load_settings(None, ["sim.charge_compute=false"], cli={
        "team": "blue", "backend": "franka-sim", "duration": 60.0})
    report = play(settings)
    assert children and children[0].proc.poll() is not None, "the bridge was killed"
    assert report["transitions"][0]["trigger"] == "start", "killed mid-match, after the start"
    assert report["failures"][-1]["state"] == "Calibrate", "in the calibration's first move"
    # ended where the bridge died, in match time (a Recover loop would play on to the end; the
    # wall time is not asserted: it measures the machine, and the test's timeout bounds a hang)
    assert report["elapsed_s"] < settings.match.duration_s / 2
    assert "BridgeLost" in report["error"] and "went away" in report["error"]
    assert report["score"] is None and report["stop_reason"].startswith("backend lost")
    assert report["failures"][-1]["reason"] == report["error"]
    assert report["safety"]["monitor"].startswith("unavailable")


def test_a_new_detection_message_is_told_from_a_stale_repeat_by_the_list_it_replaces():
    """The course's vision callback replaces its `detections` list per message and drops the
    stamp: the bridge counts new list objects, so the same message read twice keeps its count
    and a new message with equal poses (a still scene) gets a new one."""
    course = FakeCourse()
    course.detector.detections = [("cube1_static", np.eye(4))]
    with served(course) as port:
        c = _client(port)
        detector = RemoteDetector(c, "")
        detector.get_detections()
        first = detector.seq
        detector.get_detections()
        assert detector.seq == first, "a stale repeat is the same message"
        course.detector.detections = [("cube1_static", np.eye(4))]  # a new message, same pose
        assert detector.get_detections()[0][0] == "cube1_static"
        assert detector.seq == first + 1
        c.close()


def test_the_labs_published_lens_distortion_reaches_the_frames():
    """CameraInfo's D crosses the bridge and every frame of the adapter carries it (perception
    undistorts with it); all zeros is a pinhole (None)."""
    from app.backends.course.adapter import FrankaRobot

    course = FakeCourse()
    course.D = [-0.08, 0.05, 0.0008, -0.0006, 0.0]
    with served(course) as port:
        c = _client(port)
        source = BridgeImageSource(c)
        robot = FrankaRobot(RemoteArm(c), lambda: float(c.call("time")),
                            lambda s: c.call("sleep", s), source)
        np.testing.assert_allclose(robot.camera().dist, course.D)
        course.D = [0.0] * 5
        assert robot.camera().dist is None
        c.close()


def test_an_images_header_stamp_crosses_the_bridge_as_the_frames_time():
    """The lab's Image header stamp (capture time, ROS clock) is the adapter's frame time."""
    from app.backends.course.adapter import FrankaRobot

    course = FakeCourse()
    with served(course) as port:
        c = _client(port)
        robot = FrankaRobot(RemoteArm(c), lambda: float(c.call("time")),
                            lambda s: c.call("sleep", s), BridgeImageSource(c))
        robot.start()
        course.now += 3.0
        course.latency = 0.05
        assert robot.camera().t == pytest.approx(2.95)
        c.close()


# -- the bridge's own contract (in this process, against the recording fake) -------------------


def test_a_value_the_wire_cannot_carry_is_named():
    """jsonable refuses what JSON cannot carry with a TypeError naming its type."""
    with pytest.raises(TypeError) as err:
        bridge.jsonable({"x": [1, object()]})
    assert str(err.value) == "cannot send a object over the bridge"


def test_a_message_of_several_megabytes_crosses_byte_exact():
    """A blob longer than one read (2.5 MiB, not uniform) arrives byte for byte, with its
    message; a blob of 0 bytes is b'' (not None)."""
    blob = np.random.default_rng(0).integers(0, 256, 5 << 19, dtype=np.uint8).tobytes()
    a, b = socket.socketpair()
    writer = threading.Thread(target=lambda: (bridge.send(a, {"k": 1}, blob),
                                              bridge.send(a, {"k": 2}, b"")), daemon=True)
    writer.start()
    message, got = bridge.receive(b)
    assert message == {"k": 1, "blob": len(blob)} and got == blob
    assert bridge.receive(b) == ({"k": 2, "blob": 0}, b"")
    writer.join(CALL_TIMEOUT_S)
    a.close()
    b.close()


def test_the_wire_refuses_what_is_not_a_bridge_message_with_one_line_each():
    """The refusals, each one line: an oversized header, a message that is not a JSON object,
    a blob size that is negative or not an int. Exactly MAX_MESSAGE bytes (a message or a blob)
    is allowed: the reader waits for them (here the peer then closes: EOFError)."""
    def refusal(raw: bytes) -> str:
        a, b = socket.socketpair()
        a.sendall(raw)
        a.close()
        try:
            with pytest.raises(bridge.BridgeError) as err:
                bridge.receive(b)
        finally:
            b.close()
        return str(err.value)

    def framed(text: str) -> bytes:
        return bridge.HEADER.pack(len(text)) + text.encode()

    big = bridge.MAX_MESSAGE + 1
    assert refusal(bridge.HEADER.pack(big)) == f"a message of {big} bytes: not a bridge peer"
    assert refusal(framed("[1, 2]")) == "a message that is not a JSON object"
    assert refusal(framed('{"blob": -1}')) == "a blob of -1 bytes"
    assert refusal(framed('{"blob": "3"}')) == "a blob of '3' bytes"
    for raw in (bridge.HEADER.pack(bridge.MAX_MESSAGE),
                framed('{"blob": %d}' % bridge.MAX_MESSAGE)):
        a, b = socket.socketpair()
        a.sendall(raw)
        a.close()
        with pytest.raises(EOFError):
            bridge.receive(b)
        b.close()


def test_the_camera_answers_none_until_both_topics_delivered():
    """Only CameraInfo so far, or only an Image: the camera call is None (no frame yet), not an
    error; a CameraInfo without D is a pinhole (no distortion)."""
    from types import SimpleNamespace

    from course_fakes import K

    for only in ("info", "image"):
        course = FakeCourse()
        course.publishing = False
        if only == "info":
            course.camera.on_info(SimpleNamespace(K=K))  # no D attribute at all
            assert course.camera.D == []
        else:
            course.camera.on_image(SimpleNamespace(
                encoding="rgb8", height=1, width=1, step=3, data=b"\x00\x00\x00"))
        with served(course) as port:
            c = _client(port)
            assert c.call_with_blob("camera") == (None, None), only
            c.close()


def test_a_new_image_always_gets_a_new_number():
    """The topics number each image as it arrives: three images, three different seq."""
    from types import SimpleNamespace

    topics = bridge.CameraTopics()
    seqs = []
    for _ in range(3):
        topics.on_image(SimpleNamespace(encoding="rgb8", height=1, width=1, step=3,
                                        data=b"\x00\x00\x00"))
        seqs.append(topics.latest()[0][0]["seq"])
    assert len(set(seqs)) == 3, seqs


def test_an_image_stamp_is_read_from_a_ros_time_or_a_number_or_is_none():
    """message_stamp: a header stamp with to_sec() (rospy.Time) is its seconds, a plain number is
    itself, a message without a header or a header without a stamp has none."""
    from types import SimpleNamespace as NS

    class Time:  # rospy.Time: to_sec(), and no float()
        def to_sec(self):
            return 12.5

    assert bridge.message_stamp(NS(header=NS(stamp=Time()))) == 12.5
    assert bridge.message_stamp(NS(header=NS(stamp=3))) == 3.0
    assert bridge.message_stamp(NS()) is None
    assert bridge.message_stamp(NS(header=NS())) is None


def test_the_detection_count_is_the_detectors_own_or_the_messages_seen():
    """A detector that counts its messages (`seq`, as the emulation's) is taken at its word,
    whether or not it has a `detections` list; one without counts the lists it replaced, from 0
    before any message (detections None) to 1 at the first; one with neither has no count."""
    from types import SimpleNamespace as NS

    def seq_of(detector, times=1):
        course = FakeCourse()
        course.detector = detector
        b = bridge.Bridge(course, "blue")
        return [b._detections()["seq"] for _ in range(times)]

    counting = NS(seq=7, get_detections=lambda: [])
    assert seq_of(counting) == [7]
    assert seq_of(NS(seq=7, detections=[], get_detections=lambda: [])) == [7]
    assert seq_of(NS(get_detections=lambda: [])) == [None]
    waiting = NS(detections=None, get_detections=lambda: [])
    course = FakeCourse()
    course.detector = waiting
    b = bridge.Bridge(course, "blue")
    assert b._detections()["seq"] == 0
    waiting.detections = []
    assert b._detections()["seq"] == 1


def test_hello_says_who_serves():
    """hello: the protocol, the bridge's Python version, its team, the ROS team parameter,
    whether the course is emulated, and the detector's feed (the lab's pipeline when the
    detector names none)."""
    import platform

    course = FakeCourse()
    b = bridge.Bridge(course, "blue")
    assert b.hello() == {"protocol": bridge.PROTOCOL, "python": platform.python_version(),
                         "team": "blue", "team_param": "blue", "emulated": False,
                         "feed": course.detector.feed}
    course.emulated = True
    course.detector = object()  # no feed attribute
    info = b.hello()
    assert info["emulated"] is True and info["feed"] == "the lab's AprilTag pipeline"


class EmulatedFake(FakeCourse):
    """The fake as an emulated course: `emulation.*` calls reach extra(name, args)."""

    emulated = True

    def extra(self, name, args):
        return {"name": name, "args": args}


def test_requests_are_answered_as_the_protocol_says():
    """A request without a str call or a list of args, a call that raises, an unknown call (the
    answer names the allowed ones), the param call, emulation calls (only on an emulated
    course, with their name and arguments), and a detector call asked of the arm."""
    bad = ({"ok": False, "error": "BridgeError: a request needs 'call' and 'args'"}, None)
    b = bridge.Bridge(FakeCourse(), "blue")
    assert b.handle({"call": 3, "args": []}) == bad
    assert b.handle({"call": "time", "args": "now"}) == bad
    allowed = ("arm.{" + ",".join(bridge.ARM_CALLS) + "}, detector.{"
               + ",".join(bridge.DETECTOR_CALLS) + "}, hello, time, sleep, param, camera, "
               "detections")
    assert b.handle({"call": "arm.boom", "args": []}) == (
        {"ok": False, "error": f"BridgeError: unknown call 'arm.boom': {allowed}"}, None)
    assert b.handle({"call": "arm.get_H_ee_camera", "args": []})[0]["ok"] is False
    assert b.handle({"call": "emulation.truth", "args": []})[0] == {
        "ok": False, "error": f"BridgeError: unknown call 'emulation.truth': {allowed}"}
    assert b.handle({"call": "param", "args": ["team"]}) == ({"ok": True, "value": "blue"}, None)
    e = bridge.Bridge(EmulatedFake(), "blue")
    assert e.handle({"call": "emulation.score", "args": ["red"]}) == (
        {"ok": True, "value": {"name": "score", "args": ["red"]}}, None)
    assert e.handle({"call": "arm.boom", "args": []})[0]["ok"] is False


def _connected(bridge_obj):
    """A TCP connection served by bridge_obj.serve_connection in a thread; (client socket,
    thread, result list)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    out = []

    def run():
        conn, _ = server.accept()
        server.close()
        out.append(bridge_obj.serve_connection(conn))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    client = socket.create_connection(server.getsockname(), timeout=CALL_TIMEOUT_S)
    return client, thread, out


def test_a_connection_ends_on_close_or_when_the_client_leaves_and_says_which():
    """serve_connection answers the close call with ok and returns True (asked); a client that
    just leaves ends it with False."""
    b = bridge.Bridge(FakeCourse(), "blue")
    client, thread, out = _connected(b)
    bridge.send(client, {"call": "close", "args": []})
    assert bridge.receive(client) == ({"ok": True, "value": None}, None)
    thread.join(CALL_TIMEOUT_S)
    assert out == [True]
    client.close()
    client, thread, out = _connected(b)
    bridge.send(client, {"call": "time", "args": []})
    assert bridge.receive(client)[0] == {"ok": True, "value": 100.0}
    client.close()
    thread.join(CALL_TIMEOUT_S)
    assert out == [False]


def _client_once_listening(port: int, team: str) -> BridgeClient:
    """A client of a bridge started in a thread, once it listens (up to 500 tries)."""
    for _attempt in range(500):
        try:
            return BridgeClient("127.0.0.1", port, CALL_TIMEOUT_S, team)
        except BackendUnavailable:
            time.sleep(0.01)
    raise AssertionError(f"no bridge listening on port {port}")


def test_the_lab_bridge_announces_itself_and_keeps_serving_after_a_client_closes():
    """serve() prints one line naming the team, host and port; on the lab (not emulated, not
    --once) a client that closes leaves the bridge serving the next."""
    import io

    announce = io.StringIO()
    b = bridge.Bridge(FakeCourse(), "red")
    port = _free_port()
    thread = threading.Thread(target=bridge.serve, args=(b, "127.0.0.1", port, False, announce),
                              daemon=True)
    thread.start()
    for _ in range(2):
        c = _client_once_listening(port, "red")
        assert c.call("time") == 100.0
        c.close()
    assert thread.is_alive()
    assert announce.getvalue() == (f"bridge: serving the course API for team red on "
                                   f"127.0.0.1:{port}\n")
    b.course.emulated = True  # an emulated bridge ends when its client closes: stop this one
    b.course.extra = lambda name, args: None
    BridgeClient("127.0.0.1", port, CALL_TIMEOUT_S, "red").close()
    thread.join(CALL_TIMEOUT_S)
    assert not thread.is_alive()


def test_a_once_bridge_stops_after_its_first_client():
    """--once (and served() here): the bridge stops when its first client leaves."""
    import io

    b = bridge.Bridge(FakeCourse(), "blue")
    port = _free_port()
    thread = threading.Thread(target=bridge.serve, args=(b, "127.0.0.1", port, True, io.StringIO()),
                              daemon=True)
    thread.start()
    c = _client_once_listening(port, "blue")
    assert c.call("time") == 100.0
    c.close()
    thread.join(CALL_TIMEOUT_S)
    assert not thread.is_alive()
