"""The results files say how to get each figure again (issue 27): every section of
docs/results.md and benchmarks/RESULTS.md that holds a figure names a commit and a command, and
every benchmark flag they mention exists in that benchmark's source.

A command of the past is written `COMMIT:benchmarks/X.py --flag` (git's rev:path): its flags are
checked against X.py at that commit where the clone has it, not against today's file."""
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "docs" / "results.md", ROOT / "benchmarks" / "RESULTS.md"]

# A figure: a decimal, a percentage, a ratio or a quantity with its unit. Plain integers
# ("issue 16", "10 stages", a date) are not figures.
UNIT = r"(?:%|x\b|×|ms\b|s\b|min\b|GB\b|MB\b|KiB\b|px\b|core-[sh]\b)"
FIGURE = re.compile(r"\d+\.\d+|\b\d+(?:\.\d+)?\s?" + UNIT)
# A commit: 7-40 hex digits holding both a digit and a letter (so neither a number nor a word).
COMMIT = re.compile(r"\b(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}\b")
COMMAND_START = ("deformgrasp ", "python benchmarks/", "benchmarks/")
BENCH = re.compile(r"(?:\b([0-9a-f]{7,40}):)?benchmarks/(\w+\.py)([^`]*)")
FLAG = re.compile(r"(?<![\w-])--[a-z][\w-]*")


def sections(text: str) -> list[tuple[str, str]]:
    """(heading, body) per heading of any level; the text before the first heading is one too."""
    out, heading, body, fenced = [], "(top)", [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        if not fenced and re.match(r"#{1,6} ", line):
            out.append((heading, "\n".join(body)))
            heading, body = line, []
        body.append(line)
    out.append((heading, "\n".join(body)))
    return out


def commands(text: str) -> list[str]:
    """Code spans and the lines of fenced blocks, whitespace folded."""
    prose, spans, fenced = [], [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif fenced:
            spans.append(line.strip())
        else:
            prose.append(line)
    spans += re.findall(r"`([^`]+)`", "\n".join(prose))
    return [" ".join(s.replace("\\", " ").split()) for s in spans]


def problems(text: str) -> list[str]:
    """What a results file lacks: one line per section with a figure but no commit or no command."""
    found = []
    for heading, body in sections(text):
        if not FIGURE.search(body):
            continue
        if not COMMIT.search(body):
            found.append(f"{heading}: a figure and no commit")
        if not any(c.startswith(COMMAND_START) for c in commands(body)):
            found.append(f"{heading}: a figure and no command")
    return found


def source_at(commit: str | None, script: str) -> str | None:
    """The benchmark's source today, or at a commit (None where this clone lacks it)."""
    if commit is None:
        path = ROOT / "benchmarks" / script
        return path.read_text() if path.exists() else ""
    got = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:benchmarks/{script}"],
                         check=False, capture_output=True, text=True)
    return got.stdout if got.returncode == 0 else None


def missing_flags(text: str) -> list[str]:
    """`benchmarks/X.py --flag` mentions whose script is gone or does not hold the flag."""
    shared = (ROOT / "benchmarks" / "_results.py").read_text()  # --quick and --record for all
    found = []
    for span in commands(text):
        for commit, script, rest in BENCH.findall(span):
            source = source_at(commit or None, script)
            if source is None:
                continue  # a shallow clone without that commit: nothing to check against
            if not source:
                found.append(f"{span}: no benchmarks/{script}")
                continue
            if not commit and "_results" in source:
                source += shared
            rest = re.split(r"&&|\||;", rest)[0]
            where = f"benchmarks/{script}" + (f" at {commit}" if commit else "")
            found += [f"{span}: {flag} not in {where}" for flag in FLAG.findall(rest)
                      if f'"{flag}"' not in source and f"'{flag}'" not in source]
    return found


def missing_cli_options(text: str) -> list[str]:
    """`deformgrasp CMD --option` mentions whose option no module of deformgrasp/app defines."""
    app = "".join(p.read_text() for p in (ROOT / "deformgrasp" / "app").glob("*.py"))
    return [f"{span}: {flag} is no option of the CLI" for span in commands(text)
            if span.startswith("deformgrasp ")
            for flag in FLAG.findall(span) if f'"{flag}"' not in app]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_section_with_a_figure_names_its_commit_and_command(doc):
    assert problems(doc.read_text()) == []


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_benchmark_flag_named_exists(doc):
    assert missing_flags(doc.read_text()) == []


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_cli_option_named_exists(doc):
    assert missing_cli_options(doc.read_text()) == []


def test_the_checks_can_fail():
    text = ("## a\n\n1.83x on two workers.\n\n## b\n\nMeasured on commit 7b499ea: 2.5 s "
            "(`python benchmarks/bench_pipeline.py --limit 40`, "
            "`deformgrasp run --no-such-option`).\n")
    assert problems(text) == ["## a: a figure and no commit", "## a: a figure and no command"]
    limit = "python benchmarks/bench_pipeline.py --limit 40"
    assert missing_flags(text) == [f"{limit}: --limit not in benchmarks/bench_pipeline.py"]
    option = "deformgrasp run --no-such-option"
    assert missing_cli_options(text) == [f"{option}: --no-such-option is no option of the CLI"]
