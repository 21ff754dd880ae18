"""The maths' docstrings: numpydoc form, parameters named as in the code, the paper cited.

Every public function of the listed ``pcm_lib`` modules, and every public
method of their classes, must have a docstring that
``numpydoc.docscrape.FunctionDoc`` parses without a warning, with a one-line
summary, a Parameters section naming exactly the function's parameters (so a
renamed or added argument fails here), a Returns section unless it returns
None, and a reference to the paper (a section, appendix, equation, table,
algorithm or situation) or to docs/model.md for an open choice.
"""

from __future__ import annotations

import importlib
import inspect
import re
import warnings

import pytest
from numpydoc import docscrape

MODULES = (
    "appraisal",
    "emotion",
    "inference",
    "influence",
    "metrics",
    "geometry",
    "moves",
    "visibility",
    "beliefs",
    "volume",
    "perspective",
)

# "Section 4.2.2", "Appendix B.3", "eq. (FE)", "Table 2", "Algorithm 3", "Situation 4", "docs/model.md"
CITATION = re.compile(
    r"\bSection \d|\bAppendix [A-E]\b|\beq\. \(|\bequation\b|\bTable \d|\bAlgorithm \d|\bSituation \d|docs/model\.md"
)


def public_functions(module_name: str) -> list[tuple[str, object]]:
    """The module's public functions and the public methods of its classes, by qualified name."""
    module = importlib.import_module(f"pcm_lib.{module_name}")
    out = []
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isfunction(obj):
            out.append((f"{module_name}.{name}", obj))
        elif inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if isinstance(member, (classmethod, staticmethod)):
                    member = member.__func__
                if not attr.startswith("_") and inspect.isfunction(member):
                    out.append((f"{module_name}.{name}.{attr}", member))
    return out


def docstring_problems(func) -> list[str]:
    """What is wrong with ``func``'s docstring, one line each (empty if nothing)."""
    text = inspect.getdoc(func)
    if not text:
        return ["no docstring"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            doc = docscrape.FunctionDoc(func)
        except Exception as exc:  # numpydoc raises ParseError (a ValueError) on malformed sections
            return [f"numpydoc cannot parse it: {exc}"]
    problems = [f"numpydoc warns: {w.message}" for w in caught]
    summary = doc["Summary"]
    if len(summary) != 1 or not summary[0].strip():
        problems.append(f"the summary is not one line: {summary!r}")
    expected = [p for p in inspect.signature(func).parameters if p not in ("self", "cls")]
    documented = [p.name for p in doc["Parameters"]]
    if documented != expected:
        problems.append(f"Parameters document {documented}, the signature has {expected}")
    returns_none = inspect.signature(func).return_annotation in (None, "None")
    if not doc["Returns"] and not returns_none:
        problems.append("no Returns section")
    if not CITATION.search(text):
        problems.append("cites neither the paper (section, appendix, equation, table, algorithm) nor docs/model.md")
    return problems


FUNCTIONS = [item for m in MODULES for item in public_functions(m)]


@pytest.mark.parametrize("qualname, func", FUNCTIONS, ids=[q for q, _ in FUNCTIONS])
def test_public_function_has_a_numpydoc_docstring_citing_the_paper(qualname, func):
    assert docstring_problems(func) == []


def test_every_listed_module_has_public_functions():
    for m in MODULES:
        assert public_functions(m), m


def _renamed(x, scale):
    """Scale a value (Section 4.3).

    Parameters
    ----------
    x : float
        The value.
    factor : float
        The factor.

    Returns
    -------
    float
        ``x * scale``.
    """
    return x * scale


def _bare(x):
    """Return x."""
    return x


def test_the_check_catches_a_renamed_parameter_and_a_bare_docstring():
    assert any("Parameters document ['x', 'factor']" in p for p in docstring_problems(_renamed))
    bare = docstring_problems(_bare)
    assert any("Parameters" in p for p in bare)
    assert any("Returns" in p for p in bare)
    assert any("cites" in p for p in bare)
