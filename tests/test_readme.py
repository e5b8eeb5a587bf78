"""Every Python snippet of README.md runs on its own as a script (``runpy`` with ``__name__ ==
"__main__"``, in a scratch working folder, as a reader pasting it into a file would run it); bash
blocks are left to the CLI tests. Inline ``help(...)`` snippets run too."""

import re
import runpy
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
TEXT = README.read_text(encoding="utf-8")
BLOCKS = re.findall(r"^```python\n(.*?)^```", TEXT, re.S | re.M)
INLINE_HELP = re.findall(r"`(help\([\w.]+\))`", TEXT)


def test_the_readme_has_python_snippets():
    assert len(BLOCKS) >= 4 and INLINE_HELP


@pytest.mark.slow  # each snippet is a whole script (a 1024-env batch, flights, training, a bench)
@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_every_python_snippet_runs_as_a_script(k, tmp_path, monkeypatch, capsys):
    script = tmp_path / f"readme_block_{k + 1}.py"
    script.write_text(BLOCKS[k], encoding="utf-8")
    monkeypatch.chdir(tmp_path)  # the snippets write runs/ and results/ under the working folder
    try:
        runpy.run_path(str(script), run_name="__main__")
    except Exception as e:  # report which block failed
        pytest.fail(f"README.md python block {k + 1} raised {type(e).__name__}: {e}\n{BLOCKS[k]}")
    assert capsys.readouterr().out.strip()  # every snippet shows its reader something


@pytest.mark.parametrize("snippet", INLINE_HELP)
def test_inline_help_snippets_run_after_import_quad_gym(snippet, capsys):
    namespace = {}
    exec("import quad_gym", namespace)
    exec(snippet, namespace)
    assert capsys.readouterr().out.strip()  # the docstring was printed
