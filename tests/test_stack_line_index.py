"""LineIndex (launcher/stack.py) against tomllib: for generated TOML documents, every key
tomllib reads is found on the line it was written on, whatever its quoting and escapes."""

from __future__ import annotations

import tomllib

from hypothesis import given, settings
from hypothesis import strategies as st
from support import examples

from activeteleop.tools.launcher.stack import LineIndex

#: a key's text as written and the key tomllib decodes from it
KEY_FORMS = [
    ("alpha", "alpha"), ("b_2-c", "b_2-c"), ("Xray", "Xray"), ('"quoted key"', "quoted key"),
    ("'literal \\n'", "literal \\n"), ('"tab\\there"', "tab\there"),
    ('"q\\"uote"', 'q"uote'), ('"back\\\\slash"', "back\\slash"),
    ('"\\u00e9t\\u00E9"', "\u00e9t\u00e9"), ('"\\U0001F600x"', "\U0001F600x"),
    ('"\\u4e2d"', "\u4e2d"),
    ('"dot.inside"', "dot.inside"), ("'{brace}'", "{brace}"), ('"=eq"', "=eq"),
]

keys = st.sampled_from(KEY_FORMS)
dotted = st.lists(keys, min_size=1, max_size=3)
scalars = st.sampled_from(["1", "2.5", "true", '"text"', "'lit'", '"a \\"b\\" c"',
                           "[1, 2]", '["x", "y"]', '"""multi"""', "{}"])


def _inline(draw, depth: int) -> tuple[str, list[tuple[str, ...]]]:
    """An inline table's text and the key paths in it, relative to it."""
    parts, paths, used = [], [], set()
    for _ in range(draw(st.integers(1, 3))):
        written, key = draw(keys)
        if key in used:
            continue
        used.add(key)
        paths.append((key,))
        if depth < 2 and draw(st.booleans()):
            text, inner = _inline(draw, depth + 1)
            parts.append(f"{written} = {text}")
            paths += [(key,) + p for p in inner]
        else:
            parts.append(f"{written} = {draw(scalars)}")
    return "{ " + ", ".join(parts) + " }", paths


@st.composite
def documents(draw):
    """(text, {decoded key path: line}) of a document of tables and key = value lines."""
    lines: list[str] = []
    expected: dict[tuple[str, ...], int] = {}
    tables_used: set[tuple[str, ...]] = set()
    for _ in range(draw(st.integers(1, 4))):
        header = draw(dotted)
        table = tuple(k for _, k in header)
        if table in tables_used or any(t[:len(table)] == table or table[:len(t)] == t
                                       for t in tables_used):
            continue
        tables_used.add(table)
        if draw(st.booleans()):
            lines.append("# a comment line, = and [ ] inside")
        indent = draw(st.sampled_from(["", "  ", "\t"]))
        lines.append(indent + "[" + ".".join(w for w, _ in header) + "]" + draw(
            st.sampled_from(["", "   # trailing comment"])))
        for k in range(1, len(table) + 1):           # [a.b] also writes the table a
            expected.setdefault(table[:k], len(lines))
        used: set[str] = set()
        for _ in range(draw(st.integers(1, 4))):
            written, key = draw(keys)
            if key in used:
                continue
            used.add(key)
            path = table + (key,)
            if draw(st.integers(0, 3)) == 0:
                text, inner = _inline(draw, 0)
                lines.append(f"{written} = {text}")
                for p in [(), *inner]:
                    expected[path + p] = len(lines)
            elif draw(st.integers(0, 5)) == 0:
                lines.append(f'{written} = """first')
                expected[path] = len(lines)
                lines.append('middle = "not a key" [not a table]')
                lines.append('last"""')
            elif draw(st.integers(0, 4)) == 0:             # an array across lines
                lines.append(f"{written} = [")
                expected[path] = len(lines)
                items = draw(st.lists(st.sampled_from(['"item"', "1", "'lit'", "[2]"]),
                                      min_size=1, max_size=3))
                lines += [f"  {item}," for item in items[:-1]] + [f"  {items[-1]}", "]"]
            else:
                space = draw(st.sampled_from(["", " ", "  "]))
                lines.append(f"{indent}{written}{space}={space}{draw(scalars)}")
                expected[path] = len(lines)
    return "\n".join(lines) + "\n", expected


def _paths(doc: dict, prefix: tuple[str, ...] = ()) -> set[tuple[str, ...]]:
    out = set()
    for key, value in doc.items():
        out.add(prefix + (key,))
        if isinstance(value, dict):
            out |= _paths(value, prefix + (key,))
    return out


@settings(max_examples=examples(300), deadline=None)
@given(documents())
def test_every_key_is_found_on_its_line(doc):
    text, expected = doc
    parsed = tomllib.loads(text)                    # the generator writes valid TOML
    assert _paths(parsed) == set(expected)
    index = LineIndex(text)
    for path, line in expected.items():
        assert index.line_of(path) == line, (path, text)


def test_a_missing_key_takes_the_line_of_its_nearest_parent():
    index = LineIndex('[services.a]\ncommand = ["x"]\n[services.b]\nbackoff = { max_s = 2 }\n')
    assert index.line_of(("services", "a", "ready")) == 1
    assert index.line_of(("services", "b", "backoff", "factor")) == 4
    assert index.line_of(("services", "b", "backoff", "max_s")) == 4
    assert index.line_of(("nowhere",)) is None


def test_broken_strings_and_escapes_do_not_break_the_scan():
    text = ('[a]\nx = { "bad\\uZZ" = 1 }\ny = { "open = 2 }\nz = 3\n'
            'w = { k = "v", # comment\n')
    index = LineIndex(text)
    assert index.line_of(("a", "z")) == 4 and index.line_of(("a", "x")) == 2
    assert index.line_of(("a", "w")) == 5


def test_arrays_of_tables_and_indented_headers_are_located():
    text = "[[runs]]\nx = 1\n  [stack]\n  y = '''one\n  z = 1\n  '''\n  w = 2\n"
    index = LineIndex(text)
    assert tomllib.loads(text)["stack"] == {"y": "one\n  z = 1\n  ", "w": 2}
    assert index.line_of(("runs",)) == 1 and index.line_of(("runs", "x")) == 2
    assert index.line_of(("stack",)) == 3 and index.line_of(("stack", "y")) == 4
    assert index.line_of(("stack", "z")) == 3           # inside the string: not a key
    assert index.line_of(("stack", "w")) == 7
