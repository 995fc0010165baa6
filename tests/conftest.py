import os
import signal
import sys
from pathlib import Path

# Tests live in one folder per subpackage (tests/core, tests/sim, ...); their shared helpers
# (robot_models.py) sit here.
sys.path.insert(0, str(Path(__file__).resolve().parent))

# A suite started in the background of a shell without job control (`nohup ... &`, some CI
# runners) inherits SIGINT ignored, and every process it starts would too: the interrupt tests
# need Ctrl-C to arrive. A Python handler (unlike SIG_IGN) is reset to the default at exec.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# Tests run on the CPU with the default float32; a GPU, if present, is not used.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")

# The suite is bound by XLA compilation, not by running the (tiny) programs. Two settings, both
# inherited by the CLI subprocesses the tests start:
# - LLVM's backend optimisation off (the HLO passes still run, fast-math stays off, so the
#   programs compute the same float32 math; compiling the tiny reproduce pipeline drops from
#   about 290 s to about 155 s on the 2-core dev CPU). JAXTOUCH_TEST_XLA_OPT=1 keeps XLA's defaults.
# - JAX's persistent compilation cache, one directory for both xdist workers, so a program that
#   several tests compile is compiled once (entries are keyed by the program, the flags, the jax
#   version and the backend; a fresh clone starts empty). A JAX_COMPILATION_CACHE_DIR set outside
#   wins; set it empty to turn the cache off.
if os.environ.get("JAXTOUCH_TEST_XLA_OPT") != "1":
    os.environ["XLA_FLAGS"] = " ".join(filter(None, [
        os.environ.get("XLA_FLAGS", ""),
        "--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true"]))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax-compilation"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
