"""The README's first Python block is the public API's example: it runs as written."""
import re
import subprocess
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_readmes_first_python_block_runs_as_written(tmp_path):
    block = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)[0]
    r = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    run = tmp_path / "runs" / "pendulum"
    assert (run / "run.json").exists() and (run / "checkpoint.msgpack").exists() and (run / "summary.json").exists()
