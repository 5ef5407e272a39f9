"""`python -m app preflight`: one line per check, each failing case named with what to do, the
checks after a failed one skipped, exit 1 on any failure; all pass over the emulated lab."""

from __future__ import annotations

import socket

from app import cli
from app.commands import preflight
from course_fakes import FakeCourse, served
from settings import load_settings

SHORT_WAIT = ["franka.startup_timeout_s=0.2"]


def _settings(port: int, *overrides: str, team: str = "blue"):
    return load_settings(None, [f"franka.bridge_port={port}", *SHORT_WAIT, *overrides],
                         cli={"team": team, "backend": "franka"})


def _run(course: FakeCourse, team: str = "blue") -> dict[str, preflight.Check]:
    with served(course, team=team) as port:
        checks = preflight.preflight(_settings(port, team=team))
    assert [c.name for c in checks] == list(preflight.CHECKS)
    return {c.name: c for c in checks}


def _first_failure(checks: dict[str, preflight.Check]) -> str:
    failed = [n for n, c in checks.items() if c.ok is False]
    later = list(checks)[list(checks).index(failed[0]) + 1:]
    assert all(checks[n].ok is None for n in later), "checks after a failure are skipped"
    assert all(checks[n].ok for n in list(checks)[:list(checks).index(failed[0])])
    return failed[0]


def test_no_bridge_fails_the_first_check_with_its_start_command(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = cli.main(["preflight", "--team", "red", "--set", f"franka.bridge_port={port}"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert code == 1 and len(lines) == len(preflight.CHECKS)
    assert lines[0].startswith("preflight: FAIL bridge")
    assert "python3 -m app.backends.course.bridge --team red" in lines[0]
    assert all(" SKIP " in line for line in lines[1:])


def test_a_team_parameter_that_is_not_ours_fails_naming_both():
    checks = _run(FakeCourse(team_param="red"))
    assert _first_failure(checks) == "team parameter"
    assert "'red'" in checks["team parameter"].detail
    assert "rosparam set team blue" in checks["team parameter"].fix


def test_no_joint_states_fails_the_joint_check():
    course = FakeCourse()
    course.arm.states_available = False
    assert _first_failure(_run(course)) == "joint states"


def test_no_gripper_fails_the_gripper_check():
    course = FakeCourse()
    course.arm.gripper_connected = False
    assert _first_failure(_run(course)) == "gripper"


def test_no_camera_frames_fails_within_the_start_up_timeout_naming_the_topics():
    course = FakeCourse()
    course.publishing = False
    checks = _run(course)
    assert _first_failure(checks) == "camera frames"
    assert "/camera/image_raw" in checks["camera frames"].fix
    assert course.now >= 100.0 + 0.2  # it waited the timeout in backend time, no more


def test_no_camera_mount_fails_the_mount_check():
    course = FakeCourse()
    course.detector.mount = None
    assert _first_failure(_run(course)) == "camera mount"


def test_a_mount_far_from_ours_fails_as_another_teams_camera():
    course = FakeCourse()
    course.detector.mount[0, 3] += 0.2
    checks = _run(course)
    assert _first_failure(checks) == "camera mount"
    assert "other team" in checks["camera mount"].fix


def test_blocks_not_seen_from_the_scan_pose_fail_the_last_check():
    """The fake's camera shows a grey frame: the arm goes to the scan poses (the streamed
    commands reach the fake) and 0 of 4 blocks are seen."""
    course = FakeCourse()
    checks = _run(course)
    assert _first_failure(checks) == "static blocks"
    assert checks["static blocks"].detail.startswith("0 of 4 seen")
    assert ("stream",) in course.arm.calls


def test_every_check_passes_over_the_emulated_lab(capsys):
    """franka-sim: the same checks over the course API emulation, through the bridge's child
    process; exit 0. Compute is not charged: charged, a starved test process (a loaded machine)
    holds the emulated arm while the scan's stream waits, and the stream's next sample is then
    refused as too far from the measured pose, which is the machine, not the checks."""
    code = cli.main(["preflight", "--team", "red", "--backend", "franka-sim",
                     "--set", "sim.charge_compute=false"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert code == 0, "\n".join(lines)
    assert [line.split()[1] for line in lines] == ["PASS"] * len(preflight.CHECKS)
    assert "4 of 4 seen" in lines[-1] and "emulated lab" in lines[0]


def test_preflight_is_for_the_lab_backends_only(capsys):
    assert cli.main(["preflight", "--team", "red", "--backend", "pybullet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--backend franka or franka-sim" in err[0]

