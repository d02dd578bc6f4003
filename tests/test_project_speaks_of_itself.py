"""The project speaks of what it is, not of how its work went, and every document it names exists.

Two rules over the tracked files (`git ls-files`):

1. No history outside the records (`results/` and `CHANGELOG.md`): no issue or pull-request
   numbers ("#12", "issue 12"), no numbered sessions or work rounds ("session 9", "round 3"),
   no commit hashes, no references to documents that live outside the repository (`DESIGN.md`,
   `notes/*.md`, `../shared`). Hex colours ("#1f77b4", `color:#060`) and pytest's fixture
   scopes (`scope="session"`) are not history, and the patterns below are tested on both.
2. Every document reference resolves: relative Markdown links (`[text](path)`, in every tracked
   Markdown file but the generated reports under `results/`, whose figures are committed only
   where the run's record keeps them), mentions of `docs/NAME.md` (in every tracked text file),
   and, outside the records (which speak of the tree as it was when they were written), file
   paths of the repository's packages written out (`sim/loop/episode.py`, in backticks or not)
   and paths in backticks that name a file or folder of the repository.
"""
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Paths whose files may speak of history: the records of runs and the change log.
RECORD_PREFIXES = ("results/",)
RECORD_FILES = ("CHANGELOG.md",)
#: File endings read as text; everything else (weights, shards, images) is skipped.
TEXT_SUFFIXES = (".py", ".md", ".toml", ".json", ".txt", ".sh", ".cfg", ".ini", ".yml", ".yaml", ".gitignore")
TEXT_NAMES = (".ci/run",)
#: Largest issue number read as one: longer digit runs after "#" are colours ("#999999") or ids.
MAX_ISSUE_DIGITS = 4

#: "#12", "(#3)", "#13's" -- not "&#123;" (an HTML entity), not "#1f77b4" (letters follow),
#: not a colour after a quote, colon or equals sign ("#060" in `color:#060`, '"#999"').
ISSUE_HASH = re.compile(rf"(?<![&\w\"':=/#])#\d{{1,{MAX_ISSUE_DIGITS}}}(?![\w-])")
#: "issue 12", "Issue #3", "issue-11 labels", "issues 10 and 11", "PR 4", "pull request 7".
ISSUE_WORD = re.compile(r"\b(?:issues?|PRs?|pull requests?)[\s-]+#?\d+\b", re.IGNORECASE)
#: "session 9", "sessions 7 and 8", "round 2", "work round 4" -- a number must follow.
SESSION_ROUND = re.compile(r"\b(?:sessions?|(?:work\s+)?rounds?)[\s-]+\d+\b", re.IGNORECASE)
#: A commit hash: 7 to 40 hex digits with at least one letter and one digit, standing alone
#: (so "1000000", "deadline" and a 64-digit sha256 of a checkpoint are not read as one). One after
#: "-" or "/" is part of a file or folder name (a record's folder under results/ is named for
#: the commit it measured), which the reference check below holds to the tree instead.
COMMIT_HASH = re.compile(r"(?<![\w#/-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}(?![\w])")
#: Documents outside the repository.
OUTSIDE_DOCUMENT = re.compile(r"DESIGN\.md|\bnotes/[\w.-]+\.md|\.\./shared\b")

HISTORY_PATTERNS = {
    "issue number": ISSUE_HASH,
    "issue reference": ISSUE_WORD,
    "session or work round": SESSION_ROUND,
    "commit hash": COMMIT_HASH,
    "document outside the repository": OUTSIDE_DOCUMENT,
}

#: `[text](target)`: the target up to a space or the closing bracket.
MARKDOWN_LINK = re.compile(r"\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
#: A mention of a document under docs/.
DOCS_MENTION = re.compile(r"(?<![\w./-])docs/[\w./-]*\w\.md\b")
#: Text in single backticks.
BACKTICKED = re.compile(r"`([^`\n]+)`")
#: A backticked path names the repository when it starts with one of its top-level entries and
#: holds nothing but path characters (no placeholders, globs or options).
PATH_TEXT = re.compile(r"[\w./-]+")
#: A file path of the repository written out anywhere (backticks or not): a top-level package or
#: folder, then path characters, ending in a file suffix.
PLAIN_PATH = re.compile(r"(?<![\w./-])(?:scenarios|predictor|planner|sim|tests|docs|motion|atomic_io|cli_values)/"
                        r"[\w/.-]*\.(?:py|md|toml|json|sh)\b")
#: Top-level folders a backticked path may start with.
REPO_DIRS = ("scenarios/", "predictor/", "planner/", "sim/", "tests/", "docs/", "results/", "motion/",
             "atomic_io/", "cli_values/", ".ci/")
REPO_ROOT_FILES = ("README.md", "CHANGELOG.md", "pyproject.toml")


def tracked_files() -> list[str]:
    """Every tracked path that still exists (a file deleted in the working tree is not read)."""
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [p for p in out.splitlines() if (ROOT / p).is_file()]


def is_text(path: str) -> bool:
    return path.endswith(TEXT_SUFFIXES) or path in TEXT_NAMES


def is_record(path: str) -> bool:
    return path.startswith(RECORD_PREFIXES) or path in RECORD_FILES


def is_generated_report(path: str) -> bool:
    """A report `pioformer report` or `before-after` wrote into a record (its README is not one)."""
    return path.startswith(RECORD_PREFIXES) and path.endswith(".md") and not path.endswith("README.md")


def history_hits(text: str) -> list[tuple[int, str, str]]:
    """(line number, kind, matched text) of every history reference in a text."""
    hits = []
    for number, line in enumerate(text.splitlines(), start=1):
        for kind, pattern in HISTORY_PATTERNS.items():
            hits.extend((number, kind, m.group(0)) for m in pattern.finditer(line))
    return hits


def candidate_paths(text: str, markdown: bool, backticks: bool) -> list[tuple[int, str, str]]:
    """(line number, kind, reference) of every document reference in a text, as written."""
    refs = []
    for number, line in enumerate(text.splitlines(), start=1):
        if markdown:
            for m in MARKDOWN_LINK.finditer(line):
                refs.append((number, "link", m.group(1)))
        refs.extend((number, "docs", m.group(0)) for m in DOCS_MENTION.finditer(line))
        if backticks:
            refs.extend((number, "path", m.group(0)) for m in PLAIN_PATH.finditer(line))
            for m in BACKTICKED.finditer(line):
                token = m.group(1).split("::")[0]
                if PATH_TEXT.fullmatch(token) and (token.startswith(REPO_DIRS) or token in REPO_ROOT_FILES):
                    refs.append((number, "path", token))
    return refs


def resolves(path: str, kind: str, ref: str) -> bool:
    """Whether a reference found in `path` names something that exists."""
    if kind == "link":
        if re.match(r"[a-z][a-z+.-]*:", ref) or ref.startswith("#"):
            return True  # a URL or an anchor in the same document
        target = ref.split("#")[0]
        return (ROOT / path).parent.joinpath(target).resolve().exists()
    return (ROOT / ref.rstrip("/")).exists()


# --- the patterns themselves --------------------------------------------------------------

@pytest.mark.parametrize("text", [
    "fixed in #12", "(#3)", "#13's grid", "see issue 10", "issue-11 labels", "Issue #14 item 3", "issues 10 and 11",
    "in session 9", "Session 8's machine", "work round 4", "round 2 of the grid",
    "the planner of 6f5838a", "commit 036c385", "(8aaeb42's weights)", "code at 03082e25",
    "DESIGN.md section 6", "notes/planner.md", "see ../shared/notes",
])
def test_the_history_patterns_catch_history(text):
    assert history_hits(text), text


@pytest.mark.parametrize("text", [
    'colour = "#1f77b4"', "th{background:#eee} .met{color:#060}", 'edgecolor="#999999"', "c='#000'",
    '@pytest.fixture(scope="session")', "a session-scoped fixture", "round(x, 3)", "rounded to 2 digits",
    "seed 1000000", "the deadline", "sha256 a00bbee19e178bae536a592f6932f47fd261907a30a1756e75d5b02944051bdc",
    "0123456789", "shard roundabout-0000011.npz", "&#123;", "minFDE6 0.4033796166837655", "# 1 comment",
    "decade", "https://example.org/page#L12", "[before](results/closed-loop-before-8aaeb42/README.md)",
])
def test_the_history_patterns_leave_colours_scopes_and_numbers_alone(text):
    assert not history_hits(text), history_hits(text)


def test_the_reference_patterns_find_links_docs_and_repo_paths():
    text = ("see [the planner](docs/planner.md#solver) and docs/dataset.md, (planner/solver.py), `sim/loop/episode.py` "
            "`tests/x.py::test_y` `pioformer run --out DIR` `results/bench/loop-P.json` `report.md`")
    refs = candidate_paths(text, markdown=True, backticks=True)
    assert ("link", "docs/planner.md#solver") in [(k, r) for _, k, r in refs]
    assert ("docs", "docs/dataset.md") in [(k, r) for _, k, r in refs]
    assert ("path", "sim/loop/episode.py") in [(k, r) for _, k, r in refs]
    assert ("path", "tests/x.py") in [(k, r) for _, k, r in refs]
    assert ("path", "planner/solver.py") in [(k, r) for _, k, r in refs]
    assert all(r != "report.md" and not r.startswith("pioformer") for _, _, r in refs)
    assert resolves("README.md", "link", "https://github.com/Farama-Foundation/HighwayEnv")
    assert resolves("README.md", "link", "#quick-start")
    assert resolves("tests/test_project_speaks_of_itself.py", "link", "../pyproject.toml")
    assert not resolves("README.md", "docs", "docs/no-such-document.md")


# --- the repository -----------------------------------------------------------------------

def test_no_history_outside_the_records():
    found = []
    for path in tracked_files():
        if is_record(path) or not is_text(path) or path == "tests/test_project_speaks_of_itself.py":
            continue
        text = (ROOT / path).read_text(encoding="utf-8", errors="replace")
        found.extend(f"{path}:{n}: {kind}: {match!r}" for n, kind, match in history_hits(text))
    assert not found, ("history belongs in results/ and CHANGELOG.md; say what the thing is instead:\n"
                       + "\n".join(found))


def test_every_document_reference_resolves():
    missing = []
    for path in tracked_files():
        if not is_text(path) or is_generated_report(path) or path == "tests/test_project_speaks_of_itself.py":
            continue
        text = (ROOT / path).read_text(encoding="utf-8", errors="replace")
        refs = candidate_paths(text, markdown=path.endswith(".md"), backticks=not is_record(path))
        missing.extend(f"{path}:{n}: {ref}" for n, kind, ref in refs if not resolves(path, kind, ref))
    missing = list(dict.fromkeys(missing))  # a link's target is often also a docs/ mention and a path
    assert not missing, "references to documents or files that are not in the repository:\n" + "\n".join(missing)


def test_every_record_has_its_readme():
    """Each folder under results/ is one measurement's record: its README says what ran, the exact
    command, the commit, the machine, the headline and the caveats."""
    folders = sorted({path.split("/")[1] for path in tracked_files() if path.startswith("results/") and path.count("/") >= 2})
    missing = [f"results/{name}/README.md" for name in folders if not (ROOT / "results" / name / "README.md").is_file()]
    assert folders and not missing, f"records without their README: {missing}"
