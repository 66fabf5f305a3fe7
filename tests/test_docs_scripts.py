"""The docs' code blocks run as a user runs them: saved as files, ``python FILE``, outside the repository.

Every ```python block of README.md and docs/*.md is saved as a script and run with ``python`` from a
scratch directory (the blocks of one page in order, in one directory, since later blocks use what
earlier ones wrote). Catches an example that only works pasted into a notebook: an unguarded script
whose worker processes re-import it (issue 21.1), a budget the library refuses, a run directory a
second block may not write into. A block marked ``<!-- fragment: why -->`` (it needs hosts, hardware or
names the page defines elsewhere) is only compiled.
"""
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
# a fence may be indented (inside a list item): its code is dedented by the fence's indent
BLOCK = re.compile(r"(?:^[ \t]*<!-- fragment: (?P<why>[^>]*?) -->\n)?^(?P<indent>[ \t]*)```python\n(?P<code>.*?)^(?P=indent)```",
                   re.S | re.M)
POOL_CALLS = re.compile(r"\b(learn|resume|run_study|resume_study|evaluate_on_terrains|run_fidelity)\(")


def blocks(page: Path) -> list[tuple[str | None, str]]:
    return [(m["why"], textwrap.dedent(m["code"])) for m in BLOCK.finditer(page.read_text())]


def runnable_pages():
    return [p for p in PAGES if any(why is None for why, _ in blocks(p))]


def test_the_pages_have_examples_and_fragments_say_why():
    assert {p.name for p in runnable_pages()} >= {"README.md", "api.md"}
    for page in PAGES:
        for why, code in blocks(page):
            compile(code, f"{page.name} block", "exec")          # every block is valid Python
            assert why is None or why.strip(), f"{page.name}: a fragment must say why it does not run"


def test_examples_that_start_worker_processes_are_guarded():
    """A block calling learn & co. with the default (all cores) workers keeps its calls under the
    main guard: the spawned workers import the script again."""
    for page in PAGES:
        for why, code in blocks(page):
            if POOL_CALLS.search(code) and "workers=1" not in code:
                assert 'if __name__ == "__main__":' in code, f"{page.name}: an unguarded block starts workers"


@pytest.mark.timeout(3600)
@pytest.mark.parametrize("page", runnable_pages(), ids=lambda p: p.name)
def test_the_examples_run_as_saved_scripts(page, tmp_path):
    assert not tmp_path.resolve().is_relative_to(REPO)           # a user's directory, not the checkout
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}   # what this process imports
    env.pop("PYTHONSTARTUP", None)
    for k, (why, code) in enumerate(blocks(page), 1):
        if why is not None:
            continue
        script = tmp_path / f"{page.stem}-{k}.py"
        script.write_text(code)
        proc = subprocess.run([sys.executable, script.name], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=3000)
        assert proc.returncode == 0, f"{page.name} block {k} failed:\n{proc.stderr[-3000:]}"
        assert "Traceback" not in proc.stderr, f"{page.name} block {k}:\n{proc.stderr[-3000:]}"
