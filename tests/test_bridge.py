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


def test_a_franka_sim_match_whose_bridge_dies_ends_with_one_error_and_a_report(monkeypatch):
    """The bridge's child process is killed mid-match: the match ends there (no Recover loop,
    no hang), the report says what was lost, and nothing more is asked of the dead bridge."""
    from app.backends.course import session
    from app.match import play
    from settings import load_settings

    children = []
    original = session.BridgeProcess.__init__

    def spawn(self, settings):
        original(self, settings)
        children.append(self)

    monkeypatch.setattr(session.BridgeProcess, "__init__", spawn)
    settings = load_settings(None, ["sim.charge_compute=false"], cli={
        "team": "blue", "backend": "franka-sim", "duration": 60.0})
    killer = threading.Timer(4.0, lambda: children[0].proc.kill())
    killer.start()
    try:
        report = play(settings)
    finally:
        killer.cancel()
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
