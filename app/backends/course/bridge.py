"""The course bridge: serves the course's robot API to our controller over a local socket.

The lab machine runs Ubuntu 20.04 with ROS Noetic, i.e. Python 3.8, and the course's
`core.interfaces` imports C extensions built for it (`tf`, `cv_bridge`); the controller needs
Python 3.11. So this one module runs beside ROS, owns the course's `ArmController` and
`ObjectDetector` and the wrist camera's topics, and answers the controller's calls
(`app.backends.course.client`). It needs the standard library only, plus the course's
environment on the lab (`rospy`, `core.interfaces`, `sensor_msgs`). Start it on the lab machine,
with this project on PYTHONPATH:

    PYTHONPATH=/path/to/panda-stacker python3 -m app.backends.course.bridge --team red

`--backend franka-sim` runs this same module in a child process over the course API EMULATION
(`--emulate FILE`, the match settings as JSON), so every franka-sim match goes through the code
the lab runs.

The wire: each message is a 4-byte big-endian length, that many bytes of UTF-8 JSON, and, when
the JSON has `"blob": n`, n raw bytes (a camera image). A request is
`{"call": "arm.get_positions", "args": [...]}`; the answer `{"ok": true, "value": ...}` or
`{"ok": false, "error": "KeyError: 'team'"}`. One client at a time; calls are answered in order.
"""

from __future__ import annotations

import argparse
import json
import socket
import struct
import sys
import threading
import time

PROTOCOL = 1  # [1] bumped when a call or its arguments change
DEFAULT_PORT = 5200
HEADER = struct.Struct(">I")
MAX_MESSAGE = 64 * 1024 * 1024  # [bytes] a header or an image; more is a broken peer
START_COMMAND = ("PYTHONPATH=/path/to/panda-stacker python3 -m app.backends.course.bridge "
                 "--team {team}")

# The course API's calls the bridge forwards, by object (core.interfaces's names).
ARM_CALLS = (
    "get_positions", "get_velocities", "safe_set_joint_positions_velocities",
    "safe_move_to_position", "exec_gripper_cmd", "get_gripper_state", "enable_robot",
    "set_gripper_speed", "neutral_position",
)
DETECTOR_CALLS = ("get_detections", "get_H_ee_camera")


class BridgeError(RuntimeError):
    """The bridge or its peer broke the protocol, or the course API could not be set up."""


# -- the wire ----------------------------------------------------------------------------------


def jsonable(value):
    """Plain JSON values from what the course API returns (numpy arrays and scalars, tuples),
    without importing numpy."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars
    if tolist is not None:
        return jsonable(tolist())
    raise TypeError("cannot send a {} over the bridge".format(type(value).__name__))


def send(sock, message, blob=None):
    """Write one message (a dict) and its optional raw bytes."""
    if blob is not None:
        message = dict(message, blob=len(blob))
    data = json.dumps(message, separators=(",", ":")).encode("utf-8")
    sock.sendall(HEADER.pack(len(data)) + data + (bytes(blob) if blob is not None else b""))


def _read_exactly(sock, n):
    chunks, left = [], n
    while left:
        chunk = sock.recv(min(left, 1 << 20))
        if not chunk:
            raise EOFError("the peer closed the connection")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def receive(sock):
    """(message, blob or None) of the next message; EOFError when the peer has gone."""
    (n,) = HEADER.unpack(_read_exactly(sock, HEADER.size))
    if n > MAX_MESSAGE:
        raise BridgeError("a message of {} bytes: not a bridge peer".format(n))
    message = json.loads(_read_exactly(sock, n).decode("utf-8"))
    if not isinstance(message, dict):
        raise BridgeError("a message that is not a JSON object")
    size = message.get("blob")
    if size is None:
        return message, None
    if not isinstance(size, int) or not 0 <= size <= MAX_MESSAGE:
        raise BridgeError("a blob of {!r} bytes".format(size))
    return message, _read_exactly(sock, size)


# -- what the bridge serves --------------------------------------------------------------------


class CameraTopics:
    """The newest wrist-camera Image and CameraInfo, as the topic callbacks deliver them."""

    def __init__(self):
        self._lock = threading.Lock()
        self.image = None  # (header dict, bytes)
        self.K = None  # 9 numbers
        self.D = None  # the distortion coefficients (plumb_bob: k1, k2, p1, p2, k3)
        self.images = 0  # [1] received

    def on_image(self, msg):
        header = {"encoding": msg.encoding, "height": int(msg.height), "width": int(msg.width),
                  "step": int(msg.step), "stamp": message_stamp(msg), "seq": self.images + 1}
        with self._lock:
            self.image = (header, bytes(msg.data))
            self.images += 1

    def on_info(self, msg):
        with self._lock:
            self.K = [float(v) for v in msg.K]
            self.D = [float(v) for v in getattr(msg, "D", ()) or ()]

    def latest(self):
        with self._lock:
            return self.image, self.K, self.D


def message_stamp(msg):
    """[s] a ROS message's header stamp (a rospy Time, or seconds), None without one."""
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    if stamp is None:
        return None
    to_sec = getattr(stamp, "to_sec", None)
    return float(to_sec()) if to_sec is not None else float(stamp)


class LabCourse:
    """The lab's course API: rospy, the course's ArmController and ObjectDetector, the wrist
    camera's topics. Every constructor that can wait runs under a deadline."""

    emulated = False

    def __init__(self, team, image_topic, info_topic, timeout_s, log=sys.stderr):
        try:
            import rospy
            from core.interfaces import ArmController, ObjectDetector
            from sensor_msgs.msg import CameraInfo, Image
        except ImportError as exc:
            raise BridgeError("the course's ROS environment is not importable here ({}): run the "
                              "bridge on the lab machine with ROS sourced".format(exc))
        self.rospy = rospy
        rospy.init_node("panda_stacker_bridge", disable_signals=True)
        param = rospy.get_param("team", None)
        if param != team:
            raise BridgeError("ROS parameter team is {!r}, the bridge was started with --team {}: "
                              "set it (rosparam set team {}) or start the bridge for {!r}"
                              .format(param, team, team, param))
        self.camera = CameraTopics()
        rospy.Subscriber(image_topic, Image, self.camera.on_image, queue_size=1)
        rospy.Subscriber(info_topic, CameraInfo, self.camera.on_info, queue_size=1)
        # ArmController raises after 5 s without joint states; its GripperInterface waits for
        # the gripper's action server with no timeout: both run under our deadline.
        self.arm = _with_deadline(ArmController, timeout_s,
                                  "ArmController() (joint states and the gripper's action "
                                  "server: is the robot's driver running?)")
        self.detector = _with_deadline(ObjectDetector, timeout_s, "ObjectDetector()")
        self.team_param = param

    def time(self):
        return self.rospy.get_time()

    def sleep(self, seconds):
        self.rospy.sleep(max(0.0, float(seconds)))

    def param(self, name):
        return self.rospy.get_param(name, None)

    def poll_camera(self):
        pass  # frames arrive on their own

    def extra(self, name, args):
        raise BridgeError("no call {!r} on the lab".format(name))


def _with_deadline(make, timeout_s, what):
    """make() in a thread; BridgeError if it has not returned within timeout_s [s] of wall
    time (the thread is left behind: the bridge process then exits)."""
    out = {}

    def run():
        try:
            out["value"] = make()
        except BaseException as exc:  # noqa: BLE001 - reported below, in one line
            out["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise BridgeError("{} did not return within {:g} s".format(what, timeout_s))
    if "error" in out:
        exc = out["error"]
        raise BridgeError("{} failed: {}: {}".format(what, type(exc).__name__, exc))
    return out["value"]


class Bridge:
    """Answers the controller's calls on one course API (`course`: LabCourse, or the emulation's
    stand-in with the same attributes)."""

    def __init__(self, course, team):
        self.course = course
        self.team = team
        self.calls = 0
        self._detections_list = None  # the detector's last list object (see _detections)
        self._detections_seq = 0

    def _detections(self):
        """The detector's detections and a message count: the course's vision callback
        replaces its `detections` list on every message and drops the stamp, so a new list
        object is the only sign of a new message (`seq` None where the detector has no such
        attribute, or its own `seq` where it counts messages itself)."""
        d = self.course.detector
        value = d.get_detections()
        seq = getattr(d, "seq", None)
        if seq is None and hasattr(d, "detections"):
            current = d.detections
            if current is not self._detections_list:
                self._detections_list = current
                self._detections_seq += 1
            seq = self._detections_seq
        return {"detections": value, "seq": seq}

    def hello(self):
        return {"protocol": PROTOCOL, "python": "{}.{}.{}".format(*sys.version_info[:3]),
                "team": self.team, "team_param": self.course.param("team"),
                "emulated": bool(self.course.emulated),
                "feed": getattr(self.course.detector, "feed", "the lab's AprilTag pipeline")}

    def handle(self, message):
        """(answer, blob or None) for one request."""
        call = message.get("call")
        args = message.get("args") or []
        if not isinstance(call, str) or not isinstance(args, list):
            return {"ok": False, "error": "BridgeError: a request needs 'call' and 'args'"}, None
        try:
            value, blob = self._dispatch(call, args)
        except Exception as exc:  # noqa: BLE001 - the controller gets the error, in one line
            return {"ok": False, "error": "{}: {}".format(type(exc).__name__, exc)}, None
        self.calls += 1
        return {"ok": True, "value": jsonable(value)}, blob

    def _dispatch(self, call, args):
        obj, _, name = call.partition(".")
        c = self.course
        if obj == "arm" and name in ARM_CALLS:
            return getattr(c.arm, name)(*args), None
        if obj == "detector" and name in DETECTOR_CALLS:
            return getattr(c.detector, name)(*args), None
        if call == "hello":
            return self.hello(), None
        if call == "detections":
            return self._detections(), None
        if call == "time":
            return c.time(), None
        if call == "sleep":
            return c.sleep(*args), None
        if call == "param":
            return c.param(*args), None
        if call == "camera":
            c.poll_camera()
            image, K, D = c.camera.latest()
            if image is None or K is None:
                return None, None
            header, data = image
            return dict(header, K=K, D=D), data
        if obj == "emulation" and c.emulated:
            return c.extra(name, args), None
        raise BridgeError("unknown call {!r}: arm.{{{}}}, detector.{{{}}}, hello, time, sleep, "
                          "param, camera, detections".format(call, ",".join(ARM_CALLS),
                                                 ",".join(DETECTOR_CALLS)))

    def serve_connection(self, conn):
        """Answer one client until it leaves or asks to close; True when it asked."""
        with conn:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            while True:
                try:
                    message, _ = receive(conn)
                except (EOFError, ConnectionError):
                    return False
                if message.get("call") == "close":
                    send(conn, {"ok": True, "value": None})
                    return True
                answer, blob = self.handle(message)
                send(conn, answer, blob)


def serve(bridge, host, port, once, announce=sys.stdout):
    """Listen on host:port (0: any free port) and answer clients, one at a time; with `once`,
    stop after the first client leaves."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind((host, port))
    server.listen(1)
    with server:
        bound = server.getsockname()[1]
        announce.write("bridge: serving the course API for team {} on {}:{}\n"
                       .format(bridge.team, host, bound))
        announce.flush()
        while True:
            conn, _ = server.accept()
            asked = bridge.serve_connection(conn)
            if once or (asked and bridge.course.emulated):
                return


def main(argv=None):
    p = argparse.ArgumentParser(prog="python3 -m app.backends.course.bridge",
                                description="Serve the course's robot API to panda-stacker.")
    p.add_argument("--team", required=True, choices=("red", "blue"))
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default local)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="0: any free port")
    p.add_argument("--image-topic", default="/camera/image_raw")
    p.add_argument("--info-topic", default="/camera/camera_info")
    p.add_argument("--timeout", type=float, default=15.0,
                   help="[s] longest wait for the course API's constructors")
    p.add_argument("--once", action="store_true", help="exit when the first client leaves")
    p.add_argument("--emulate", metavar="SETTINGS.json",
                   help="franka-sim: serve the course API EMULATION built from these settings "
                        "(Python 3.11 and this project's packages)")
    args = p.parse_args(argv)
    started = time.time()
    course = None
    try:
        if args.emulate:
            from app.backends.course.emulated_lab import EmulatedCourse

            course = EmulatedCourse.from_file(args.emulate, CameraTopics())
        else:
            course = LabCourse(args.team, args.image_topic, args.info_topic, args.timeout)
        bridge = Bridge(course, args.team)
        serve(bridge, args.host, args.port, args.once or bool(args.emulate))
    except BridgeError as exc:
        sys.stderr.write("bridge: error: {}\n".format(exc))
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("bridge: stopped after {:.0f} s\n".format(time.time() - started))
        return 130
    finally:
        if course is not None and hasattr(course, "close"):
            course.close()
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    import os

    os._exit(code)  # a course constructor's thread left behind must not keep the process
