"""The MuJoCo arena (`--backend mujoco`): DESIGN section 1 in a second physics engine behind the
same seam and robot interface as PyBullet's (`app.backends.sim`), so that the unchanged
controller plays a match in both.

What does not depend on the engine comes from `app.backends.sim`: the layout, the tag
textures, the realism draws and image effects, the clocks, the referee's and the safety
monitor's rules. What does: the model (`model`, parameters mapped from PyBullet's in
`params`), the world and its clock (`world`), the robot (`robot`), the wrist camera (`camera`),
and the readers the monitor and the referee need (`monitor`, `referee`).

MuJoCo is an optional extra (`pip install -e '.[mujoco]'`): importing this package without it
raises `BackendUnavailable` with that line.
"""

import os

from app.backends.base import BackendUnavailable

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering (Mesa's EGL, llvmpipe)

try:
    import mujoco  # noqa: F401
except ImportError as exc:
    raise BackendUnavailable(
        "MuJoCo is not installed: pip install -e '.[mujoco]' (the mujoco extra)") from exc
