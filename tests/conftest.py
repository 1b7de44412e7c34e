import atexit
import os
import shutil
import tempfile

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MUJOCO_GL", "egl")

# CI must stay under 20 minutes, and much of the suite's time is XLA compiling the same programs
# again: every `reil ...` subprocess and every fresh learner compiles its update anew. A
# persistent compilation cache for the test run (inherited by every subprocess) compiles each
# program once. Each xdist worker gets its own: JAX writes an entry in place, and a `reil`
# subprocess that read one still being written would print a warning that the one-line-error
# tests count. Measured on the 2-core machine, back to back on 2026-12-14: test_cli, test_runs,
# test_offline and test_nav_protocol took 388 s without the cache, 313 s with it.
if "REIL_TESTS_JAX_CACHE" not in os.environ and "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["REIL_TESTS_JAX_CACHE"] = tempfile.mkdtemp(prefix="reil-tests-jax-cache-")  # the workers inherit it
    atexit.register(shutil.rmtree, os.environ["REIL_TESTS_JAX_CACHE"], ignore_errors=True)
if "REIL_TESTS_JAX_CACHE" in os.environ:  # else the user's own cache, left alone
    os.environ.update(JAX_COMPILATION_CACHE_DIR=os.path.join(os.environ["REIL_TESTS_JAX_CACHE"],
                                                             os.environ.get("PYTEST_XDIST_WORKER", "serial")),
                      JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")

# Under pytest-xdist (scripts/test.sh runs two workers), each worker's XLA would split its kernels
# over a thread pool as wide as the machine, and the two pools contend for the same cores: the
# whole suite (no cache) took 919 s on two workers with Eigen's threads (1,629 s of CPU time) and
# 776 s without them (1,407 s); serially, with the cache, 928 s the same day.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["XLA_FLAGS"] = " ".join(filter(None, [os.environ.get("XLA_FLAGS"), "--xla_cpu_multi_thread_eigen=false"]))
