"""The README and docs/ stay true: their commands parse, their links resolve, the README stays a front page.

Nothing here runs a command or compiles anything: `mjx-biped` lines go through the CLI's own argparse parser,
`make` lines are looked up in the Makefile, script lines on disk.
"""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast  # make test-fast: this module's tests are all quick

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS]
README_MAX_LINES = 120
HISTORY_EXEMPT: set[Path] = set()
HISTORY = re.compile(r"\bissues?\s+#?\d+|\bround\s+\d|\bthis session\b", re.IGNORECASE)
FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")
ASSIGNMENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*=")
PYTHON = re.compile(r"(?:\S*/)?python3?(?:\.\d+)?$")


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def _text(path: Path, text: str | None) -> list[str]:
    return (path.read_text() if text is None else text).splitlines()


def _blocks(path: Path, text: str | None = None) -> list[tuple[str, int, list[tuple[int, str]], int]]:
    """Every fenced code block of ``path`` (or of ``text``, read as that page): (language, line of the opening
    fence, [(line number, text), ...], line of the closing fence)."""
    blocks, current = [], None
    for no, line in enumerate(_text(path, text), 1):
        m = FENCE.match(line)
        if current is None and m:
            current = (m.group(2).lower(), no, [], m.group(1)[0])
        elif current is not None and m and line.strip().startswith(current[3] * 3) and not m.group(2):
            blocks.append((*current[:3], no))
            current = None
        elif current is not None:
            current[2].append((no, line))
    assert current is None, f"{_rel(path)}:{current[1]}: a code block that is never closed"
    return blocks


def _code_lines(blocks) -> set[int]:
    """The line numbers that fenced blocks take, fences included."""
    return {no for _, start, _, end in blocks for no in range(start, end + 1)}


def _strip_comment(line: str) -> str:
    """``line`` less a shell comment: a ``#`` that starts a word outside quotes (as bash reads it)."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i]
    return line


def _commands(path: Path, text: str | None = None) -> list[tuple[int, str]]:
    """The command lines of ``path``'s bash blocks: comments stripped, a leading ``$ `` dropped, lines
    continued with a backslash joined (numbered by their first line)."""
    out = []
    for lang, _, lines, _ in _blocks(path, text):
        if lang not in ("bash", "sh", "shell", "console"):
            continue
        pending, start = "", 0
        for no, raw in lines:
            line = _strip_comment(raw).strip()
            if not pending:
                start = no
                if line.startswith("$ "):
                    line = line[2:].strip()
            if line.endswith("\\"):
                pending += line[:-1].rstrip() + " "
                continue
            full = (pending + line).strip()
            pending = ""
            if full:
                out.append((start, full))
        if pending.strip():
            out.append((start, pending.strip()))
    return out


def _words(line: str) -> list[str]:
    """The words of a command line, less leading ``VAR=value`` assignments."""
    words = shlex.split(line)
    while words and ASSIGNMENT.match(words[0]):
        words = words[1:]
    return words


def _make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    targets = set()
    for line in text.splitlines():
        m = re.match(r"^([^\s:=#][^:=]*?)\s*::?(?!=)", line)
        if m:
            targets |= set(m.group(1).split())
    return targets


def _parse_failures(path: Path, lines: list[tuple[int, str]]) -> tuple[list[str], int]:
    """Check every command line of ``path``; return the failures and how many ``mjx-biped`` lines parsed."""
    from mjx_biped.cli import _parser

    failures, parsed, targets = [], 0, None
    for no, line in lines:
        where = f"{_rel(path)}:{no}: {line}"
        try:
            words = _words(line)
        except ValueError as e:  # unbalanced quotes
            failures.append(f"{where}\n    cannot split: {e}")
            continue
        if not words:
            continue
        if words[0] == "mjx-biped":
            err = io.StringIO()
            try:
                with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                    _parser().parse_args(words[1:])
                parsed += 1
            except SystemExit as e:
                msg = err.getvalue().strip().splitlines()
                failures.append(f"{where}\n    argparse: {msg[-1] if msg else f'exit {e.code}'}")
        elif words[0] == "make":
            targets = _make_targets() if targets is None else targets
            wanted = [w for w in words[1:] if not w.startswith("-") and "=" not in w]
            missing = [w for w in wanted if w not in targets]
            if missing:
                failures.append(f"{where}\n    no Makefile target {', '.join(missing)}")
        else:
            script = words[1] if (PYTHON.fullmatch(words[0]) or words[0] in ("bash", "sh")) and len(words) > 1 \
                else words[0]
            if script.startswith(("scripts/", "./scripts/")) and not (ROOT / script).is_file():
                failures.append(f"{where}\n    no such script: {script}")
    return failures, parsed


@pytest.mark.parametrize("path", PAGES, ids=_rel)
def test_commands_in_bash_blocks_parse(path):
    """(a) Every ``mjx-biped`` line parses with the CLI's own parser; ``make`` targets and scripts exist."""
    failures, _ = _parse_failures(path, _commands(path))
    assert not failures, "command lines that would not run as written:\n" + "\n".join(failures)


def test_the_docs_show_commands():
    """The command check sees the docs' commands at all (a fence the parser missed would pass silently)."""
    parsed = sum(_parse_failures(p, _commands(p))[1] for p in PAGES)
    assert parsed >= 40, parsed
    assert any(w[:2] == ["mjx-biped", "reproduce"] for p in PAGES for _, line in _commands(p)
               for w in [_words(line)])


def test_a_bad_command_line_is_caught():
    """The check itself fails on a broken line, naming the file and line."""
    page = ROOT / "docs" / "_probe.md"
    lines = [(3, "mjx-biped evolve configs/def.toml --no-such-flag"), (4, "mjx-biped score x.txt"),
             (5, "make no-such-target"), (6, "python scripts/no_such_script.py"),
             (7, "mjx-biped resume DIR --set ga.generations=N")]
    failures, parsed = _parse_failures(page, lines)
    assert parsed == 1 and len(failures) == 4, failures
    text = "```bash\n$ mjx-biped evolve configs/def.toml \\\n    --bogus 1   # a comment\nmjx-biped analyze runs#x\n```\n"
    assert _commands(page, text) == [(2, "mjx-biped evolve configs/def.toml --bogus 1"), (4, "mjx-biped analyze runs#x")]
    assert failures[0].startswith("docs/_probe.md:3:") and "--no-such-flag" in failures[0]
    assert "--body" in failures[1] and "no-such-target" in failures[2] and "no_such_script" in failures[3]


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: markup dropped, lower case, punctuation but ``-`` and ``_`` removed,
    spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    text = re.sub(r"[`*~]", "", text)
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def _anchors(path: Path, text: str | None = None) -> set[str]:
    """The anchors of ``path``'s headings (or of ``text``'s, read as that page)."""
    seen: dict[str, int] = {}
    in_code = _code_lines(_blocks(path, text))
    out = set()
    for no, line in enumerate(_text(path, text), 1):
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m and no not in in_code:
            slug = _slug(m.group(1))
            n = seen.get(slug, 0)
            seen[slug] = n + 1
            out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _links(path: Path, text: str | None = None) -> list[tuple[int, str]]:
    """The link targets of ``path`` outside code: inline links and images, and reference definitions."""
    in_code = _code_lines(_blocks(path, text))
    out = []
    for no, line in enumerate(_text(path, text), 1):
        if no in in_code:
            continue
        line = re.sub(r"`[^`]*`", "", line)
        out += [(no, m.group(1)) for m in re.finditer(r"\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)", line)]
        m = re.match(r"^\s*\[[^\]]+\]:\s*<?(\S+?)>?(?:\s|$)", line)
        if m:
            out.append((no, m.group(1)))
    return out


def _ignored(paths: list[Path]) -> set[Path]:
    """Those of ``paths`` that git ignores (none where git or the repository is missing)."""
    try:
        res = subprocess.run(["git", "check-ignore", "--stdin"], cwd=ROOT, capture_output=True, text=True,
                             input="\n".join(str(p.relative_to(ROOT)) for p in paths), timeout=30)
    except (OSError, subprocess.SubprocessError):
        return set()
    return {ROOT / line for line in res.stdout.splitlines() if line} if res.returncode in (0, 1) else set()


def _link_failures(path: Path, text: str | None = None) -> tuple[list[str], int]:
    """Check every link of ``path`` (or of ``text``, read as that page); return the failures and the links checked."""
    failures, checked, found = [], 0, []
    for no, target in _links(path, text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):  # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        where = f"{_rel(path)}:{no}: {target}"
        checked += 1
        if not file:  # a heading of this page
            if anchor not in _anchors(path, text):
                failures.append(f"{where}\n    no heading #{anchor} here")
            continue
        dest = (path.parent / file).resolve()
        if ROOT not in dest.parents:
            failures.append(f"{where}\n    points outside the repository")
        elif not dest.is_file():
            failures.append(f"{where}\n    no such file: {_rel(dest)}")
        else:
            found.append((where, dest))
            if anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                failures.append(f"{where}\n    no heading #{anchor} in {_rel(dest)}")
    ignored = _ignored([d for _, d in found])
    failures += [f"{where}\n    a file git ignores: {_rel(d)}" for where, d in found if d in ignored]
    return failures, checked


@pytest.mark.parametrize("path", PAGES, ids=_rel)
def test_relative_links_point_at_files(path):
    """(b) Every relative link (and image) names a file of the repository, and a heading where it names one."""
    failures, _ = _link_failures(path)
    assert not failures, "broken links:\n" + "\n".join(failures)


def test_a_broken_link_is_caught():
    """The link check itself fails on broken links, naming the file and line."""
    page = ROOT / "docs" / "_probe.md"
    text = ("# Probe\n\n[fine](usage.md) [gone](../results/no-such.png) ![img](../nowhere.png)\n"
            "[anchor](usage.md#no-such-heading) [own](#probe) `[code](nowhere.md)`\n\n"
            "```bash\n[in code](nowhere.md)\n```\n[ref]: ../no/such/file.md\n")
    failures, checked = _link_failures(page, text)
    assert checked == 6 and len(failures) == 4, failures
    assert [f.split(": ")[0] for f in failures] == ["docs/_probe.md:3"] * 2 + ["docs/_probe.md:4", "docs/_probe.md:9"]
    assert not _link_failures(page, text.replace("no-such-heading", "exit-codes")
                              .replace("../results/no-such.png", "../README.md").replace("../nowhere.png", "layout.md")
                              .replace("../no/such/file.md", "../Makefile"))[0]


def test_readme_is_a_front_page():
    """(c) The README stays short, and its first code block is the two entry points: ``make run`` and the test
    command that CI runs (.ci/run's)."""
    lines = README.read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES}): " \
                                           "move the detail into docs/"
    blocks = _blocks(README)
    assert blocks, "README.md has no code block"
    first = [_strip_comment(text).split() for _, text in blocks[0][2]]
    ci = [line.split() for line in (ROOT / ".ci" / "run").read_text().splitlines() if line.startswith("make ")]
    assert len(ci) == 1 and ["make", "run"] in first and ci[0] in first, (blocks[0], ci)


@pytest.mark.parametrize("path", [p for p in PAGES if p not in HISTORY_EXEMPT], ids=_rel)
def test_user_docs_speak_of_the_tool_as_it_is(path):
    """(d) No issue numbers, work rounds or sessions: the pages describe the tool, not its history."""
    hits = [f"{_rel(path)}:{no}: {m.group(0)!r} in {line.strip()[:100]}"
            for no, line in enumerate(path.read_text().splitlines(), 1) for m in HISTORY.finditer(line)]
    assert not hits, "history in the user docs:\n" + "\n".join(hits)


def test_importing_the_cli_starts_no_jax_work():
    """The command check imports mjx_biped.cli: that must stay quick and start no JAX backend."""
    code = ("import sys, time; t = time.perf_counter(); from mjx_biped.cli import _parser; _parser(); "
            "dt = time.perf_counter() - t; xb = sys.modules.get('jax._src.xla_bridge'); "
            "print(dt, bool(getattr(xb, '_backends', None)))")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    seconds, backends = res.stdout.split()
    assert float(seconds) < 5.0, f"importing mjx_biped.cli took {seconds} s"
    assert backends == "False", "importing mjx_biped.cli started a JAX backend"
