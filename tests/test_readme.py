"""Every Python snippet of README.md runs (in order, in one namespace, like a reader's
session); bash blocks are left to the CLI tests. Inline ``help(...)`` snippets run too."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
TEXT = README.read_text(encoding="utf-8")
BLOCKS = re.findall(r"^```python\n(.*?)^```", TEXT, re.S | re.M)
INLINE_HELP = re.findall(r"`(help\([\w.]+\))`", TEXT)


def test_the_readme_has_python_snippets():
    assert len(BLOCKS) >= 3 and INLINE_HELP


@pytest.mark.slow
def test_every_python_snippet_runs_in_order(capsys):
    namespace = {"__name__": "__readme__"}
    for k, code in enumerate(BLOCKS):
        try:
            exec(compile(code, f"README.md python block {k + 1}", "exec"), namespace)
        except Exception as e:  # report which block failed
            pytest.fail(f"README.md python block {k + 1} raised {type(e).__name__}: {e}\n{code}")


@pytest.mark.parametrize("snippet", INLINE_HELP)
def test_inline_help_snippets_run_after_import_quad_gym(snippet, capsys):
    namespace = {}
    exec("import quad_gym", namespace)
    exec(snippet, namespace)
    assert capsys.readouterr().out.strip()  # the docstring was printed
