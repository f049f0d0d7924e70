"""The README's library example runs as written (doctest), and the README links only files in the repository."""

from __future__ import annotations

import doctest
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_python_example_runs(monkeypatch):
    monkeypatch.chdir(ROOT)  # the example names configs/circle.yaml relative to the clone
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    examples = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    doctests = [e for e in examples if e.lstrip().startswith(">>>")]
    assert doctests, "the README's API section has a doctest example"
    parser = doctest.DocTestParser()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for i, source in enumerate(doctests):
        test = parser.get_doctest(source, {}, f"README example {i}", "README.md", 0)
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0 and result.attempted >= 5


def test_readme_links_stay_inside_the_repository():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "../shared" not in text
    for target in re.findall(r"\]\(([^)#]+)\)", text):
        if re.match(r"^[a-z]+://", target):
            continue
        assert (ROOT / target).exists(), target
        assert os.path.commonpath([ROOT, (ROOT / target).resolve()]) == str(ROOT)
