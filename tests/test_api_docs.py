"""Every public function (``packmj.__all__``) has a numpydoc docstring with Parameters, Returns and Raises sections.

Rules checked (``problems``):

- Sections are numpydoc headings: a line at column 0 underlined by a line of dashes of the same length.
- ``Parameters`` lists every parameter of the signature, in order, and nothing else (``self``/``cls`` skipped):
  entries ``name : type`` or ``name1, name2 : type`` at column 0, descriptions indented. ``*args`` / ``**kw``
  catch-alls are listed by their name, with or without the stars. A function without parameters says ``None``.
- ``Returns`` is always there. It is exactly ``None`` if and only if the return annotation is ``None``.
- ``Raises`` lists at least one exception class (a name that resolves to an exception: builtin, packmj or the
  function's module), each entry with an indented description saying when.
"""

from __future__ import annotations

import builtins
import inspect
import re

import pytest

import packmj

# The identify functions (packmj.workflows.identify) get their docstrings with the split of that module, which
# is in progress; they are checked once they leave this set.
PENDING: set[str] = set()

_NAME = r"\*{0,2}[A-Za-z_]\w*"
_PARAM_ENTRY = re.compile(rf"^({_NAME}(?:\s*,\s*{_NAME})*)(?:\s+:\s+\S.*|\s*:)?$")
_EXC_ENTRY = re.compile(r"^([A-Za-z_][\w.]*)(?:\s*,\s*[A-Za-z_][\w.]*)*$")
_UNDERLINE = re.compile(r"^-{3,}\s*$")


def parse_sections(doc: str) -> tuple[dict[str, list[str]], list[str]]:
    """({heading: body lines, blank lines trimmed at both ends}, problems) of a dedented docstring."""
    lines = doc.splitlines()
    secs: dict[str, list[str]] = {}
    errs: list[str] = []
    cur = None
    i = 0
    while i < len(lines):
        line = lines[i]
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line.strip() and not line[0].isspace() and _UNDERLINE.match(nxt):
            head = line.rstrip()
            if len(nxt.rstrip()) != len(head):
                errs.append(f"heading {head!r}: underline of {len(nxt.rstrip())} dashes, expected {len(head)}")
            if head in secs:
                errs.append(f"section {head!r} appears twice")
            cur = head
            secs[cur] = []
            i += 2
            continue
        if cur is not None:
            secs[cur].append(line)
        i += 1
    for k, body in secs.items():
        while body and not body[0].strip():
            body.pop(0)
        while body and not body[-1].strip():
            body.pop()
    return secs, errs


def _entries(body: list[str]) -> list[tuple[str, list[str]]]:
    """(entry line, its indented description lines) for the column-0 lines of a section body."""
    out: list[tuple[str, list[str]]] = []
    for line in body:
        if not line.strip():
            continue
        if line[0].isspace():
            if out:
                out[-1][1].append(line)
            else:
                out.append(("", [line]))  # description without an entry: reported by the callers
        else:
            out.append((line.rstrip(), []))
    return out


def _is_exception(name: str, func) -> bool:
    obj = None
    for space in (vars(builtins), vars(packmj), getattr(func, "__globals__", {})):
        if name.split(".")[0] in space:
            obj = space[name.split(".")[0]]
            for part in name.split(".")[1:]:
                obj = getattr(obj, part, None)
            break
    return isinstance(obj, type) and issubclass(obj, BaseException)


def problems(func) -> list[str]:
    """What the docstring of ``func`` lacks against the rules of the module docstring; [] if nothing."""
    doc = inspect.getdoc(func)
    if not doc:
        return ["no docstring"]
    secs, errs = parse_sections(doc)
    sig = inspect.signature(func)
    params = [p.name for p in sig.parameters.values() if p.name not in ("self", "cls")]

    if "Parameters" not in secs:
        errs.append("no Parameters section")
    elif not params:
        if secs["Parameters"] != ["None"]:
            errs.append("no parameters: the Parameters section must say None")
    else:
        documented: list[str] = []
        for entry, _ in _entries(secs["Parameters"]):
            m = _PARAM_ENTRY.match(entry)
            if not m:
                errs.append(f"Parameters: {entry!r} is not 'name : type'")
                continue
            documented += [n.strip().lstrip("*") for n in m.group(1).split(",")]
        for n in params:
            if n not in documented:
                errs.append(f"Parameters: {n!r} is not documented")
        for n in documented:
            if n not in params:
                errs.append(f"Parameters: {n!r} is documented but not in the signature")
        shared = [n for n in documented if n in params]
        if shared != [n for n in params if n in shared]:
            errs.append(f"Parameters: documented in the order {shared}, the signature's is {params}")

    ann = sig.return_annotation
    returns_none = ann is None or ann == "None"
    if "Returns" not in secs:
        errs.append("no Returns section")
    else:
        body = secs["Returns"]
        says_none = body == ["None"]
        if not body:
            errs.append("Returns section is empty")
        elif returns_none and not says_none:
            errs.append("annotated -> None: the Returns section must say None")
        elif says_none and not returns_none:
            errs.append("the Returns section says None but the function is not annotated -> None")
        elif body[0][0].isspace():
            errs.append("Returns: the first line must be the type, at column 0")

    if "Raises" not in secs:
        errs.append("no Raises section")
    else:
        entries = _entries(secs["Raises"])
        if not entries:
            errs.append("Raises section is empty")
        for entry, desc in entries:
            m = _EXC_ENTRY.match(entry)
            if not m:
                errs.append(f"Raises: {entry!r} is not an exception name")
                continue
            for name in (n.strip() for n in entry.split(",")):
                if not _is_exception(name, func):
                    errs.append(f"Raises: {name!r} is not an exception class")
            if not desc:
                errs.append(f"Raises: {entry!r} has no description of when")
    return errs


def _public_functions() -> list[str]:
    return [n for n in packmj.__all__ if inspect.isfunction(getattr(packmj, n))]


CHECKED = [n for n in _public_functions() if n not in PENDING]


@pytest.mark.parametrize("name", CHECKED)
def test_public_function_docstring(name):
    assert problems(getattr(packmj, name)) == []


def test_the_check_covers_the_public_api():
    assert len(CHECKED) >= 20
    assert PENDING <= set(_public_functions()), "PENDING lists a name that is not a public function"


# ---------------------------------------------------------------------------------------- the parser itself
def _sample(a: int, b: str = "", *rest, c: float = 1.0, **kw) -> int:
    """Add things.

    Parameters
    ----------
    a : int
        First.
    b : str, optional
        Second.
    *rest
        More.
    c : float, optional
        Third.
    **kw
        Anything else.

    Returns
    -------
    int
        The sum.

    Raises
    ------
    PackmjError
        If a < 0.
    """
    return a


def _with_doc(doc: str, func=_sample):
    def f(*args, **kwargs):
        return func(*args, **kwargs)

    f.__signature__ = inspect.signature(func)
    f.__doc__ = doc
    return f


def test_parser_accepts_a_complete_docstring():
    assert problems(_sample) == []


def test_parser_flags_a_missing_parameter():
    doc = _sample.__doc__.replace("    c : float, optional\n        Third.\n", "")
    assert problems(_with_doc(doc)) == ["Parameters: 'c' is not documented"]


def test_parser_flags_a_stale_parameter_and_the_order():
    doc = _sample.__doc__.replace("    a : int\n", "    x : int\n")
    assert "Parameters: 'a' is not documented" in problems(_with_doc(doc))
    assert "Parameters: 'x' is documented but not in the signature" in problems(_with_doc(doc))
    swapped = _sample.__doc__.replace("    a : int\n        First.\n    b : str, optional\n        Second.\n",
                                      "    b : str, optional\n        Second.\n    a : int\n        First.\n")
    assert any("order" in p for p in problems(_with_doc(swapped)))


def test_parser_reads_grouped_names():
    doc = _sample.__doc__.replace("    a : int\n        First.\n    b : str, optional\n",
                                  "    a, b : int and str\n")
    assert problems(_with_doc(doc)) == []


def test_parser_flags_missing_sections_and_bad_entries():
    no_raises = _sample.__doc__.split("    Raises")[0]
    assert problems(_with_doc(no_raises)) == ["no Raises section"]
    assert problems(_with_doc(_sample.__doc__.replace("PackmjError", "Nonsense"))) == [
        "Raises: 'Nonsense' is not an exception class"]
    assert problems(_with_doc(_sample.__doc__.replace("        If a < 0.\n", ""))) == [
        "Raises: 'PackmjError' has no description of when"]
    short = _sample.__doc__.replace("    Returns\n    -------\n", "    Returns\n    ----\n")
    assert problems(_with_doc(short)) == ["heading 'Returns': underline of 4 dashes, expected 7"]
    assert "no docstring" in problems(_with_doc(None))


def test_parser_ties_returns_none_to_the_annotation():
    def none_fn(a) -> None:
        """Do.

        Parameters
        ----------
        a : int
            A.

        Returns
        -------
        int
            Wrongly documented.

        Raises
        ------
        ValueError
            Never.
        """

    assert problems(none_fn) == ["annotated -> None: the Returns section must say None"]
    says_none = _sample.__doc__.replace("    int\n        The sum.\n", "    None\n")
    assert problems(_with_doc(says_none)) == [
        "the Returns section says None but the function is not annotated -> None"]


def test_parser_wants_none_for_no_parameters():
    def bare() -> int:
        """Do.

        Returns
        -------
        int
            One.

        Raises
        ------
        ValueError
            Never.
        """
        return 1

    assert problems(bare) == ["no Parameters section"]
    bare.__doc__ = bare.__doc__.replace("Do.\n", "Do.\n\n        Parameters\n        ----------\n        None\n")
    assert problems(bare) == []
