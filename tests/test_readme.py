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


def _markdown_files():
    root = Path(__file__).resolve().parents[1]
    return [root / "README.md", *sorted((root / "docs").rglob("*.md")), *sorted((root / "experiments").glob("*.md"))]


def test_the_docs_hold_no_control_characters_and_their_relative_links_resolve():
    """A `\\b` or `\\f` written through an unescaped Python string turns `\\big` and `\\frac` into
    control characters; a page moved or never written leaves a dead link."""
    import re

    bad, dead = [], []
    for md in _markdown_files():
        text = md.read_text()
        if re.search(r"[\x00-\x08\x0b\x0c\x0e-\x1f]", text):
            bad.append(str(md))
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            path = target.split("#")[0]
            if path and "://" not in path and not path.startswith("mailto:") and not (md.parent / path).exists():
                dead.append(f"{md.name}: {target}")
    assert not bad, f"control characters in {bad}"
    assert not dead, f"dead relative links: {dead}"
