"""Every `>>>` example in jaxtouch's docstrings runs and gives the output it shows.

The modules are found with pkgutil over the package (subpackages included), so a new
module's examples are covered without touching this file. Each module's examples run with
doctest's ELLIPSIS and NORMALIZE_WHITESPACE, with the working directory and tempfile's
directory both set to pytest's tmp_path, so an example that writes a file (to a relative
path or under `tempfile.mkdtemp()`) writes neither into the checkout nor into /tmp for good.
`# doctest: +SKIP` is kept for the few lines that need hours (a full training run, the
whole reproduction); a docstring whose examples are all skipped fails here, because it
would no longer check anything.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil
import tempfile

import pytest

import jaxtouch

OPTIONS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def module_names() -> list[str]:
    """jaxtouch and every module below it, except `__main__` (importing it runs the CLI)."""
    names = [jaxtouch.__name__]
    for info in pkgutil.walk_packages(jaxtouch.__path__, prefix=f"{jaxtouch.__name__}."):
        if info.name.rsplit(".", 1)[-1] != "__main__":
            names.append(info.name)
    return sorted(names)


MODULES = module_names()


def docstring_tests(name: str) -> list[doctest.DocTest]:
    """The docstrings of module `name` (its own functions and classes too) that hold examples."""
    module = importlib.import_module(name)
    return [t for t in doctest.DocTestFinder(exclude_empty=True).find(module, name) if t.examples]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_pass(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the examples' tempfile.mkdtemp() land here
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    report: list[str] = []
    all_skipped = []
    for test in docstring_tests(name):
        result = runner.run(test, out=report.append)
        if result.attempted == 0:
            all_skipped.append(test.name)
    assert runner.failures == 0, f"{runner.failures} failing example(s) in {name}:\n" + "".join(report)
    assert not all_skipped, f"every example of {', '.join(all_skipped)} is skipped; make at least one run"


def test_examples_are_found():
    """Guards the discovery itself: no modules or no examples would make the test above vacuous."""
    counts = {name: sum(len(t.examples) for t in docstring_tests(name)) for name in MODULES}
    assert sum(counts.values()) > 0, f"no docstring examples found in {len(MODULES)} modules"
    assert counts.get(jaxtouch.__name__, 0) > 0, "the package docstring's example was not found"
