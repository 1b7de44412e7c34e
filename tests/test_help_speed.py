"""`reil --help` answers at once: building the parser imports no JAX, MuJoCo or pygame (only the
commands that need them do, when they run)."""
import subprocess
import sys


def test_building_the_parser_imports_no_jax_mujoco_or_pygame():
    code = ("import sys, reil.cli.main as m; m.build_parser(); "
            "print(sorted(k for k in ('jax', 'mujoco', 'pygame', 'flax', 'optax') if k in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", f"imported while building the parser: {r.stdout.strip()}"
