import os

# Tests run on the CPU with the default float32; a GPU, if present, is not used.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")
