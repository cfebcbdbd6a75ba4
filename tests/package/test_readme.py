"""The README's ```python blocks run, in order, as one script in a fresh interpreter; the quickstart comes early,
and the README tells what the software is and does, not how it came to be."""

import re
import subprocess
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
HISTORY = re.compile(r"session|issue [0-9]|round one", re.IGNORECASE)
TIMEOUT_S = 600


def python_blocks(text: str) -> list[str]:
    return FENCE.findall(text)


def test_the_readme_python_blocks_run_in_order(tmp_path):
    blocks = python_blocks(README.read_text())
    assert blocks, "README.md has no ```python block"
    script = tmp_path / "readme_blocks.py"
    script.write_text("\n\n".join(blocks))
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=TIMEOUT_S)
    assert done.returncode == 0, f"README.md's python blocks exited {done.returncode}:\n{done.stderr}"


def test_the_quickstart_comes_early_and_the_readme_has_no_work_history():
    lines = README.read_text().splitlines()
    first = next((i for i, line in enumerate(lines, 1) if line.strip().startswith("```python")), None)
    assert first is not None and first <= 60, f"the first ```python block starts on line {first}, not within 60"
    history = [f"{i}: {line}" for i, line in enumerate(lines, 1) if HISTORY.search(line)]
    assert not history, "work history in README.md:\n" + "\n".join(history)
