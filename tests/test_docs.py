"""The README and docs/ cannot rot: every relative link and #anchor resolves (anchors as GitHub
makes them from headings), every config choice they name (``task=NAME``, ``+experiment=NAME``,
``data=``, ``model=``, ``trainer=``, ``callbacks=``, ``logger=``) has its file under conf/, every
``benchmarks/results/...json`` they name exists, and every task of conf/task/ is in
docs/tasks.md."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

#: a choice named in the text: ``+experiment=ours,ours_aug``, ``task=train``, ``data=deepcad``
#: (not ``data.root=`` or ``d_model=``: a word character or a dot before the group is no match)
CHOICE = re.compile(r"(?<![\w.\-/])\+{0,2}(task|experiment|data|model|trainer|callbacks|logger)"
                    r"=([A-Za-z0-9_,]+)")
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^()\s]+)(?:\s+\"[^\"]*\")?\)")
RESULT = re.compile(r"benchmarks/results/[\w/.\-]+\.json")
FENCE = re.compile(r"^\s*(```|~~~)")


def doc_files(root: Path = ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def prose_lines(text: str, inline_code: bool = False) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks, inline code removed unless
    ``inline_code`` (a heading's text includes it)."""
    out, fenced = [], False
    for n, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
        elif not fenced:
            out.append((n, line if inline_code else re.sub(r"`[^`]*`", "", line)))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: its text (links as their text, markup dropped), lowercase,
    every character that is not a letter, digit, space, hyphen or underscore dropped, spaces
    to hyphens.

    >>> slug("Table 2: the six methods at an equal budget")
    'table-2-the-six-methods-at-an-equal-budget'
    >>> slug("`task=train_lgan`"), slug("The main job's autoencoder stage")
    ('tasktrain_lgan', 'the-main-jobs-autoencoder-stage')
    """
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    text = re.sub(r"<[^>]+>", "", text).strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every anchor of a markdown file; a repeated heading gets -1, -2, ... as on GitHub."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose_lines(path.read_text(), inline_code=True):
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base = slug(m.group(1))
        k = seen.get(base, 0)
        out.add(base if k == 0 else f"{base}-{k}")
        seen[base] = k + 1
    return out


def link_problems(path: Path, root: Path = ROOT) -> list[str]:
    problems = []
    rel = path.relative_to(root)
    for n, line in prose_lines(path.read_text()):
        for target in LINK.findall(line):
            if re.match(r"^[a-z][a-z0-9+.\-]*:", target):       # http:, https:, mailto:
                continue
            file_part, _, anchor = target.partition("#")
            dest = (path.parent / file_part).resolve() if file_part else path
            if not dest.exists():
                problems.append(f"{rel}:{n}: link {target}: no such file {file_part}")
                continue
            if anchor:
                if dest.suffix != ".md":
                    problems.append(f"{rel}:{n}: link {target}: an anchor into a non-markdown file")
                elif anchor not in anchors(dest):
                    problems.append(f"{rel}:{n}: link {target}: no heading makes #{anchor} in "
                                    f"{dest.relative_to(root)}")
    return problems


def choice_problems(path: Path, root: Path = ROOT) -> list[str]:
    problems = []
    rel = path.relative_to(root)
    conf = root / "conf"
    for n, line in enumerate(path.read_text().splitlines(), 1):
        for group, values in CHOICE.findall(line):
            for value in filter(None, values.split(",")):
                if value.isupper():                             # NAME, CHOICE: placeholders
                    continue
                if not (conf / group / f"{value}.yaml").is_file():
                    problems.append(f"{rel}:{n}: {group}={value}: no conf/{group}/{value}.yaml")
    return problems


def result_problems(path: Path, root: Path = ROOT) -> list[str]:
    rel = path.relative_to(root)
    return [f"{rel}:{n}: {m}: no such result file"
            for n, line in enumerate(path.read_text().splitlines(), 1)
            for m in RESULT.findall(line) if not (root / m).is_file()]


@pytest.mark.parametrize("path", doc_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_link_and_anchor_resolves(path):
    problems = link_problems(path)
    assert not problems, "\n" + "\n".join(problems)


@pytest.mark.parametrize("path", doc_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_config_choice_named_has_its_file(path):
    problems = choice_problems(path)
    assert not problems, "\n" + "\n".join(problems)


@pytest.mark.parametrize("path", doc_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_result_file_named_exists(path):
    problems = result_problems(path)
    assert not problems, "\n" + "\n".join(problems)


def test_every_task_is_in_the_tasks_page():
    text = (ROOT / "docs" / "tasks.md").read_text()
    missing = [p.stem for p in sorted((CONF / "task").glob("*.yaml"))
               if f"task={p.stem}" not in text]
    assert not missing, f"docs/tasks.md names no task={', task='.join(missing)}"


def test_anchors_are_githubs(tmp_path):
    """Punctuation dropped, underscores and hyphens kept, code and links as their text, and a
    repeated heading numbered from -1 on."""
    page = tmp_path / "p.md"
    page.write_text("# Results\n## `task=train_lgan`\n## Ten minutes, box frame\n"
                    "## [Linked](x.md) heading\n## Ten minutes, box frame\n"
                    "```\n# not a heading\n```\n## Ten minutes, box frame\n")
    assert anchors(page) == {"results", "tasktrain_lgan", "ten-minutes-box-frame",
                             "linked-heading", "ten-minutes-box-frame-1",
                             "ten-minutes-box-frame-2"}


def test_the_checks_catch_a_broken_link_anchor_and_name(tmp_path):
    """The checks themselves: a broken link, a broken anchor and an unknown task or experiment
    are each reported with the file and the line; a good link, anchor and name are not."""
    (tmp_path / "docs").mkdir()
    (tmp_path / "conf" / "task").mkdir(parents=True)
    (tmp_path / "conf" / "experiment").mkdir()
    (tmp_path / "conf" / "task" / "train.yaml").write_text("")
    (tmp_path / "conf" / "experiment" / "ours.yaml").write_text("")
    (tmp_path / "docs" / "a.md").write_text("# A page\n\n## Its part: one\n")
    readme = tmp_path / "README.md"
    readme.write_text("\n".join([
        "[good](docs/a.md#its-part-one) and [self](#top)",
        "[gone](docs/missing.md)",
        "[bad anchor](docs/a.md#no-such-part)",
        "`python -m deepcad_lit task=train +experiment=ours,nothing task=nosuch task=NAME`",
        "```bash", "# Top", "```", "# Top",
    ]))
    links = link_problems(readme, tmp_path)
    assert links == ["README.md:2: link docs/missing.md: no such file docs/missing.md",
                     "README.md:3: link docs/a.md#no-such-part: no heading makes #no-such-part "
                     "in docs/a.md"]
    assert choice_problems(readme, tmp_path) == [
        "README.md:4: experiment=nothing: no conf/experiment/nothing.yaml",
        "README.md:4: task=nosuch: no conf/task/nosuch.yaml"]
