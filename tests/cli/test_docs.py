"""Docs can't drift: README.md + docs/*.md document every `dungeon` command, show only commands and
options that exist, link only to files and anchors that exist; every option has help; CI runs `make test`."""

from __future__ import annotations

import re
from pathlib import Path

from typing import Any

import pytest

from dungeon.cli import command_tree

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
#: the documentation: the short README and the guides beside it
DOC_FILES = [README, *sorted((ROOT / "docs").glob("*.md"))]


def _is_group(cmd: Any) -> bool:
    """A command group (duck-typed: Typer may ship its own copy of Click)."""
    return isinstance(getattr(cmd, "commands", None), dict)


def _is_option(param: Any) -> bool:
    return getattr(param, "param_type_name", "") == "option"


def _walk(group: Any, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    """Every (path, command) under ``group``, sub-groups included (the group itself too)."""
    found = []
    for name, cmd in sorted(group.commands.items()):
        path = prefix + (name,)
        found.append((path, cmd))
        if _is_group(cmd):
            found.extend(_walk(cmd, path))
    return found


COMMANDS = _walk(command_tree())
LEAVES = [pytest.param(p, c, id=" ".join(p)) for p, c in COMMANDS if not _is_group(c)]


def _readme() -> str:
    return README.read_text(encoding="utf-8")


def _docs() -> str:
    """README.md and every docs/*.md, one text."""
    return "\n".join(p.read_text(encoding="utf-8") for p in DOC_FILES)


def _first_section(text: str) -> tuple[str, str]:
    """(title, body) of the first `## ` section."""
    m = re.search(r"^## (.+)$", text, re.M)
    assert m, "README.md has no '## ' section"
    rest = text[m.end():]
    n = re.search(r"^## ", rest, re.M)
    return m.group(1).strip(), rest[: n.start()] if n else rest


def test_the_walk_sees_every_command():
    names = {" ".join(p) for p, _ in COMMANDS}
    # a few commands every layer relies on, and the sub-group's own commands
    assert {"ingest", "import", "serve", "token", "token create", "token list", "token revoke"} <= names
    assert len(names) >= 19


@pytest.mark.parametrize("path", [p for p, _ in COMMANDS], ids=lambda p: " ".join(p))
def test_every_command_is_in_the_docs(path):
    """`dungeon <name>` (with sub-commands: `dungeon token create`) appears in the README or docs/."""
    text = _docs()
    pattern = r"\bdungeon " + r"\s+".join(re.escape(p) for p in path) + r"\b"
    assert re.search(pattern, text), f"README.md and docs/ never mention `dungeon {' '.join(path)}`: document it"


def test_the_readme_is_short_and_the_guides_exist():
    assert len(_readme().splitlines()) < 300, "README.md is for a newcomer's first hour: keep it under 300 lines"
    names = {p.name for p in DOC_FILES}
    assert {"maintainer.md", "service.md", "evaluation.md", "settings.md"} <= names


def _code_lines(text: str) -> list[str]:
    """The lines inside fenced code blocks."""
    lines, inside = [], False
    for ln in text.splitlines():
        if ln.lstrip().startswith("```"):
            inside = not inside
        elif inside:
            lines.append(ln.strip())
    return lines


@pytest.mark.parametrize("path,cmd", LEAVES)
def test_every_command_has_a_description_and_an_example(path, cmd):
    """A one-line help, and a code-block line of the docs that runs it (a real example)."""
    assert (cmd.help or "").strip(), f"`dungeon {' '.join(path)}` has no help text (docstring)"
    example = re.compile(r"^(\.venv/bin/)?dungeon " + r"\s+".join(re.escape(p) for p in path) + r"(\s|$)")
    assert any(example.match(ln) for ln in _code_lines(_docs())), \
        f"README.md and docs/ have no example of `dungeon {' '.join(path)}` in a code block"


@pytest.mark.parametrize("path,cmd", LEAVES)
def test_every_option_has_help_and_is_known_to_the_docs(path, cmd):
    """Each option has help text (shown by --help); the required ones are named in the docs."""
    text = _docs()
    for param in cmd.params:
        if not _is_option(param) or param.name == "help":
            continue
        flags = ", ".join(param.opts + param.secondary_opts)
        assert (param.help or "").strip(), f"`dungeon {' '.join(path)}` option {flags} has no help text"
    # options a user must pass (required) are named in the docs
    for param in cmd.params:
        if _is_option(param) and param.required:
            assert any(o in text for o in param.opts), \
                f"required option {param.opts} of `dungeon {' '.join(path)}` is not in README.md or docs/"


def test_docs_document_the_shared_options():
    text = _docs()
    for word in ("--data-dir", "DUNGEON_DATA_DIR", "--json", "/map/", "/api/v1", "z up", "--paper"):
        assert word in text, f"README.md and docs/ do not mention {word}"


def test_readme_starts_with_the_two_commands():
    title, body = _first_section(_readme())
    assert title == "Two commands on a fresh machine"
    assert "make demo" in body and "make test" in body


def test_ci_runs_make_test():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    lines = [ln.split("#", 1)[0].strip() for ln in ci.splitlines()]
    assert "make test" in lines, ".ci/run must call `make test`"
    make = (ROOT / "Makefile").read_text(encoding="utf-8")
    assert re.search(r"^test:", make, re.M), "Makefile has no `test` target"


def _inline_spans(text: str) -> list[str]:
    """The `inline code` spans outside fenced code blocks."""
    spans, inside = [], False
    for ln in text.splitlines():
        if ln.lstrip().startswith("```"):
            inside = not inside
        elif not inside:
            spans += re.findall(r"`([^`]+)`", ln)
    return spans


def _examples(text: str | None = None) -> list[str]:
    """Command lines starting with `dungeon` in code blocks and inline code spans (continuations
    joined, comments cut) of README.md and docs/."""
    text = _docs() if text is None else text
    joined, buf = [], ""
    for ln in _code_lines(text):
        buf = f"{buf} {ln[:-1]}" if ln.endswith("\\") else f"{buf} {ln}"
        if not ln.endswith("\\"):
            joined.append(buf.strip())
            buf = ""
    joined += [sp.strip() for sp in _inline_spans(text)]
    out = []
    for ln in joined:
        ln = re.sub(r"^\.venv/bin/", "", ln)
        if ln.startswith("dungeon "):
            out.append(re.split(r"\s+#\s", ln, maxsplit=1)[0])
    return out


#: command path -> command
_BY_PATH = {p: c for p, c in COMMANDS}


def _example_errors(ex: str) -> list[str]:
    """What is wrong with one `dungeon ...` example: no such command, or options it does not have."""
    words = ex.split()[1:]
    path: tuple[str, ...] = ()
    while words and path + (words[0],) in _BY_PATH:
        path += (words.pop(0),)
    if not path:  # `dungeon --help`, or a placeholder: `dungeon <command> --help`, `dungeon ...`
        ok = not words or words[0] == "--help" or words[0].startswith(("<", "..."))
        return [] if ok else [f"{ex!r}: no such command"]
    cmd = _BY_PATH[path]
    if _is_group(cmd):
        return [] if words and words[0] == "--help" else [f"{ex!r}: a group without a sub-command"]
    known = {o for prm in cmd.params if _is_option(prm) for o in prm.opts + prm.secondary_opts} | {"--help"}
    used = set(re.findall(r"(?<![\w/.-])(--?[A-Za-z][\w-]*)", " ".join(words)))
    return [f"{ex!r} uses unknown option(s) {sorted(used - known)}"] if used - known else []


def test_doc_examples_use_real_commands_and_options():
    """Every `dungeon ...` the docs show (code blocks and inline code) names an existing command and
    only options that command has."""
    examples = _examples()
    assert len(examples) >= 60
    bad = [e for ex in examples for e in _example_errors(ex)]
    assert not bad, "the docs show commands or options that do not exist:\n" + "\n".join(bad)


def test_the_example_check_catches_made_up_commands_and_options():
    """The check above is not vacuous: a made-up command, sub-command or option is reported."""
    text = "```\ndungeon frobnicate --site x\ndungeon token --help\n```\n`dungeon map REC --no-such-flag`\n"
    exs = _examples(text)
    assert exs == ["dungeon frobnicate --site x", "dungeon token --help", "dungeon map REC --no-such-flag"]
    assert _example_errors(exs[0]) and not _example_errors(exs[1]) and _example_errors(exs[2])
    assert _example_errors("dungeon token")


def test_every_option_the_docs_name_exists():
    """A `--flag` named anywhere in the docs is an option of some `dungeon` command (other tools'
    command lines, `python scripts/...` and `git ...`, are left out)."""
    every = {o for _, c in COMMANDS for prm in c.params if _is_option(prm) for o in prm.opts + prm.secondary_opts}
    every.add("--help")
    bad = []
    for doc in DOC_FILES:
        for n, ln in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
            if re.match(r"\s*(python|git) ", ln):
                continue
            ln = re.sub(r"`(python|git) [^`]*`", "", ln)
            for flag in re.findall(r"(?<![\w/.-])(--[a-z][\w-]*)", ln):
                if flag not in every:
                    bad.append(f"{doc.relative_to(ROOT)}:{n}: {flag}")
    assert not bad, "options no `dungeon` command has:\n" + "\n".join(bad)


def _slug(title: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to '-'."""
    return re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    """The anchors of a Markdown file's headings (repeated headings get -1, -2, ... as on GitHub)."""
    seen: dict[str, int] = {}
    out = set()
    inside = False
    for ln in path.read_text(encoding="utf-8").splitlines():
        if ln.lstrip().startswith("```"):
            inside = not inside
        m = None if inside else re.match(r"^#{1,6} (.+)$", ln)
        if m:
            s = _slug(m.group(1))
            out.add(s if s not in seen else f"{s}-{seen[s]}")
            seen[s] = seen.get(s, 0) + 1
    return out


def _link_errors(doc: Path) -> list[str]:
    bad = []
    for n, ln in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
        for target in re.findall(r"\]\(([^)\s]+)\)", ln):
            if re.match(r"[a-z]+:", target):  # http:, https:, mailto: are not checked offline
                continue
            file, _, anchor = target.partition("#")
            dest = (doc.parent / file).resolve() if file else doc
            if not dest.exists():
                bad.append(f"{doc.relative_to(ROOT)}:{n}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                bad.append(f"{doc.relative_to(ROOT)}:{n}: {target} (no such heading)")
    return bad


def test_every_link_and_anchor_resolves():
    bad = [e for doc in DOC_FILES for e in _link_errors(doc)]
    assert not bad, "broken links:\n" + "\n".join(bad)
    links = sum(len(re.findall(r"\]\(", d.read_text(encoding="utf-8"))) for d in DOC_FILES)
    assert links >= 8, "the README links to the guides and the guides back to it"


def test_the_link_check_catches_broken_links(tmp_path):
    (tmp_path / "b.md").write_text("# Title\n## A: `b`, c\n## A: `b`, c\n", encoding="utf-8")
    doc = tmp_path / "a.md"
    doc.write_text("[ok](b.md#a-b-c) [ok2](b.md#a-b-c-1) [self](#top)\n# Top\n[gone](c.md) [bad](b.md#nope)\n",
                   encoding="utf-8")
    global ROOT
    old, ROOT = ROOT, tmp_path
    try:
        bad = _link_errors(doc)
    finally:
        ROOT = old
    assert [b.split(": ", 1)[1] for b in bad] == ["c.md (no such file)", "b.md#nope (no such heading)"]


def _where_things_are() -> str:
    text = README.read_text(encoding="utf-8")
    m = re.search(r"^## Where things are\n+```\n(.*?)```", text, flags=re.S | re.M)
    assert m, "README has no 'Where things are' map"
    return m.group(1)


def test_where_things_are_matches_the_tree():
    """The README's package map names every package and top-level module, and nothing that is gone."""
    block = _where_things_are()
    names: set[str] = set()
    for ln in block.splitlines():
        m = re.match(r"\s*([\w./]+(?:, [\w./]+)*)", ln)  # "types.py, errors.py   ..." / "service/, web/ ..."
        if m:
            names |= set(m.group(1).split(", "))
    pkg = ROOT / "src" / "dungeon"
    have = {f"{p.name}/" for p in pkg.iterdir() if p.is_dir() and not p.name.startswith("__")}
    have |= {p.name for p in pkg.glob("*.py") if not p.name.startswith("__")}
    listed = {n for n in names if n not in ("src/dungeon/", "tests/", "benchmarks/", "scripts/", "docs/")}
    assert have - listed == set(), f"missing from 'Where things are': {sorted(have - listed)}"
    assert listed - have == set(), f"'Where things are' names what is not in src/dungeon: {sorted(listed - have)}"
    for top in ("tests/", "benchmarks/", "scripts/", "docs/"):
        assert top in names and (ROOT / top).is_dir()
