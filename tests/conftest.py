"""Shared test set-up: offscreen MuJoCo must be chosen before mujoco is imported anywhere."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
