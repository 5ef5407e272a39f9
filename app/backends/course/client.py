"""The controller's end of the course bridge (`app.backends.course.bridge`): a connection with
a deadline on every call, and stand-ins for the course's `ArmController` and `ObjectDetector`
whose methods are calls over it, so that the Franka adapter drives them as it would the
course's own objects.

A bridge that is not running is one line naming the command that starts it; a bridge that dies
mid-match raises `BridgeLost` (a `states.robot.BackendLost`): the controller ends the match
there, and the match still writes its report.
"""

from __future__ import annotations

import socket
from types import SimpleNamespace
from typing import Any

import numpy as np

from app.backends.base import BackendUnavailable
from app.backends.course import bridge
from app.backends.course.adapter import ImageSource, check_team
from states.robot import BackendError, BackendLost


class BridgeLost(BackendLost):
    """The bridge stopped answering (closed, crashed or past the call deadline)."""


class CourseCallError(BackendError):
    """A course API call raised on the bridge's side; the text is its one-line error."""


class BridgeClient:
    """One connection to a bridge; `call(name, *args)` -> its value (numpy arrays as lists)."""

    def __init__(self, host: str, port: int, timeout_s: float, team: str | None = None,
                 connect_timeout_s: float = 2.0):
        self.address = f"{host}:{port}"
        self.timeout_s = timeout_s
        self.calls = 0
        try:
            self.sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            start = bridge.START_COMMAND.format(team=team or "TEAM")
            raise BackendUnavailable(
                f"no course bridge at {self.address} ({exc.strerror or exc}): on the lab "
                f"machine start it with `{start}`") from None
        self.sock.settimeout(timeout_s)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.closed = False

    def call_with_blob(self, name: str, *args) -> tuple[Any, bytes | None]:
        if self.closed:
            raise BridgeLost(f"the course bridge at {self.address} is closed")
        try:
            bridge.send(self.sock, {"call": name, "args": list(args)})
            answer, blob = bridge.receive(self.sock)
        except socket.timeout:
            self.closed = True
            raise BridgeLost(f"the course bridge at {self.address} did not answer {name} within "
                             f"{self.timeout_s:g} s") from None
        except (EOFError, OSError, bridge.BridgeError) as exc:
            self.closed = True
            raise BridgeLost(f"the course bridge at {self.address} went away during {name} "
                             f"({type(exc).__name__}: {exc})") from None
        self.calls += 1
        if not answer.get("ok"):
            raise CourseCallError(f"{name}: {answer.get('error')}")
        return answer.get("value"), blob

    def call(self, name: str, *args) -> Any:
        return self.call_with_blob(name, *args)[0]

    def time(self) -> float:
        """[s] the course's clock (rospy.get_time on the lab, the plant's in franka-sim)."""
        return float(self.call("time"))

    def sleep(self, seconds: float) -> None:
        """That much of the course's clock (rospy.sleep; the emulation steps its physics)."""
        self.call("sleep", float(seconds))

    def close(self) -> None:
        if self.closed:
            return
        try:
            bridge.send(self.sock, {"call": "close", "args": []})
            bridge.receive(self.sock)
        except (OSError, EOFError, bridge.BridgeError):
            pass
        finally:
            self.closed = True
            self.sock.close()


def _array(value):
    return None if value is None else np.asarray(value, dtype=float)


class RemoteArm:
    """The course's ArmController, over the bridge (its method names and return values)."""

    def __init__(self, client: BridgeClient):
        self._c = client

    def get_positions(self, include_gripper: bool = False):
        return _array(self._c.call("arm.get_positions", include_gripper))

    def get_velocities(self, include_gripper: bool = False):
        return _array(self._c.call("arm.get_velocities", include_gripper))

    def safe_set_joint_positions_velocities(self, positions, velocities) -> None:
        self._c.call("arm.safe_set_joint_positions_velocities",
                     np.asarray(positions, float).tolist(), np.asarray(velocities, float).tolist())

    def safe_move_to_position(self, q, timeout: float = 10.0, threshold: float = 0.00085):
        return self._c.call("arm.safe_move_to_position", np.asarray(q, float).tolist(),
                            timeout, threshold)

    def exec_gripper_cmd(self, pos: float, force: float | None = None):
        return self._c.call("arm.exec_gripper_cmd", float(pos),
                            None if force is None else float(force))

    def get_gripper_state(self):
        return self._c.call("arm.get_gripper_state")

    def enable_robot(self) -> None:
        self._c.call("arm.enable_robot")

    def set_gripper_speed(self, speed: float) -> None:
        self._c.call("arm.set_gripper_speed", float(speed))

    def neutral_position(self):
        return _array(self._c.call("arm.neutral_position"))


class RemoteDetector:
    """The course's ObjectDetector, over the bridge."""

    def __init__(self, client: BridgeClient, feed: str):
        self._c = client
        self.feed = feed
        self.seq: int | None = None  # the course's detection messages so far, when known

    def get_detections(self) -> list[tuple[str, np.ndarray]]:
        got = self._c.call("detections")
        self.seq = got["seq"]
        return [(str(name), np.asarray(H, dtype=float)) for name, H in got["detections"]]

    def get_H_ee_camera(self):
        return _array(self._c.call("detector.get_H_ee_camera"))


class BridgeImageSource(ImageSource):
    """The adapter's image source fed by the bridge's newest Image and CameraInfo (decoded
    here, with the hardware's code)."""

    def __init__(self, client: BridgeClient):
        super().__init__(poll=self._fetch)
        self._c = client
        self._seq = None

    def _fetch(self) -> None:
        header, data = self._c.call_with_blob("camera")
        if header is None or data is None:
            return
        if header.get("seq") != self._seq:
            self._seq = header.get("seq")
            self.on_info(SimpleNamespace(K=header["K"], D=header.get("D") or ()))
            self.on_image(SimpleNamespace(encoding=header["encoding"], height=header["height"],
                                          width=header["width"], step=header["step"],
                                          data=data,
                                          header=SimpleNamespace(stamp=header.get("stamp"))))


def hello(client: BridgeClient, team: str) -> dict[str, Any]:
    """The bridge's greeting, checked: protocol and team (one line naming both on a
    mismatch)."""
    info = client.call("hello")
    if info.get("protocol") != bridge.PROTOCOL:
        raise BackendError(f"the course bridge at {client.address} speaks protocol "
                           f"{info.get('protocol')}, this controller {bridge.PROTOCOL}: run the "
                           f"same version of panda-stacker on both sides")
    if info.get("team") != team:
        raise BackendError(f"team mismatch: this controller plays {team}, the bridge was "
                           f"started with --team {info.get('team')}: restart it with --team "
                           f"{team}")
    check_team(team, info.get("team_param"))
    return info

