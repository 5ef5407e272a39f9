"""The backends: peers behind one seam (`app.backends.base`), each building from the settings
what a match needs. `pybullet`: the simulated arena (`sim/`); `franka`: the lab's Panda through
the bridge to the course's API (`course/`); `franka-sim`: the same bridge over the course API
emulation in the simulated arena; `mujoco`: the same arena in MuJoCo (`mj/`, an optional
extra).

This package's `__init__` stays importable on the lab's Python 3.8 with the standard library
only: the bridge (`app.backends.course.bridge`) is imported through it.
"""

import importlib

# backend name -> the module that holds its BACKEND
MODULES = {
    "pybullet": "app.backends.pybullet",
    "franka": "app.backends.franka",
    "franka-sim": "app.backends.franka_sim",
    "mujoco": "app.backends.mujoco",
}


def load(name: str):
    """The `Backend` named `name` (imported only now: a backend's packages load only when it
    is chosen)."""
    if name not in MODULES:
        raise ValueError(f"backend {name!r}: expected one of {', '.join(MODULES)}")
    return importlib.import_module(MODULES[name]).BACKEND
