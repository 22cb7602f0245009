"""The documentation stays true: generated pages current, links resolving, commands existing.

* docs/parameters.md is what ``python -m viewplan_ros.ros.params_doc`` makes of the nodes' PARAMS;
* every relative link of README.md and docs/*.md names a file that exists and, with a
  ``#fragment``, a heading of it (GitHub's anchors);
* every ``viewplan-*`` command and ``python -m`` module the README names exists, and each option
  the README gives a command is in that command's ``--help``;
* every repository path the README names in backticks exists;
* the README is a user's README (about 300 lines), and no commit hash is left in the README or
  the chapters (the history is in CHANGELOG.rst).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from functools import cache
from importlib import metadata
from pathlib import Path

import pytest

from viewplan_ros.ros import params_doc

REPO = Path(__file__).resolve().parents[3]
README = REPO / 'README.md'
DOCS = sorted((REPO / 'docs').glob('*.md'))
PAGES = [README, *DOCS]
README_MAX_LINES = 300


def test_parameters_doc_is_current() -> None:
    """docs/parameters.md is what the nodes' PARAMS and config/viewplan.yaml give now."""
    assert params_doc.DOC == REPO / 'docs' / 'parameters.md'
    names = [d.node for d in params_doc.node_declarations()]
    assert names[:5] == list(params_doc.ORDER), names
    assert 'fault_relay' in names
    text = params_doc.DOC.read_text(encoding='utf-8')
    assert text == params_doc.current(), (
        f'docs/parameters.md is stale: run `{params_doc.COMMAND}` and commit the result'
    )


def test_parameters_doc_check_mode(tmp_path: Path) -> None:
    """``--check`` exits 1 on a stale file and writes nothing; 0 on a current one."""
    stale = tmp_path / 'parameters.md'
    stale.write_text('old\n', encoding='utf-8')
    assert params_doc.main(['--check', '--output', str(stale)]) == 1
    assert stale.read_text(encoding='utf-8') == 'old\n'
    assert params_doc.main(['--output', str(stale)]) == 0
    assert params_doc.main(['--check', '--output', str(stale)]) == 0


# --- links -------------------------------------------------------------------------------------

FENCE = re.compile(r'^(```|~~~).*?^\1', re.M | re.S)
LINK = re.compile(r'(?<!!)\[[^\]\n]*\]\(([^)\s]+)\)')
HEADING = re.compile(r'^#{1,6}\s+(.*?)\s*#*\s*$', re.M)


def prose(text: str) -> str:
    """Markdown without its fenced code blocks."""
    return FENCE.sub('', text)


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r'<[^>]+>', '', heading).strip().lower()
    text = re.sub(r'[^\w\- ]', '', text)
    return text.replace(' ', '-')


@cache
def anchors(path: Path) -> frozenset[str]:
    """Every heading anchor of a Markdown file (repeated headings get -1, -2, ...)."""
    seen: dict[str, int] = {}
    out = set()
    for heading in HEADING.findall(prose(path.read_text(encoding='utf-8'))):
        anchor = github_anchor(heading)
        n = seen.get(anchor, 0)
        seen[anchor] = n + 1
        out.add(anchor if n == 0 else f'{anchor}-{n}')
    return frozenset(out)


def relative_links(path: Path) -> list[str]:
    """The link targets of a Markdown file that are not URLs."""
    targets = LINK.findall(prose(path.read_text(encoding='utf-8')))
    return [t for t in targets if not re.match(r'[a-z][a-z0-9+.-]*:', t)]


def test_github_anchor_matches_githubs_rule() -> None:
    """Spot checks of the anchor rule against headings of these docs."""
    assert github_anchor('Parameter file (`config/viewplan.yaml`)') == (
        'parameter-file-configviewplanyaml'
    )
    assert github_anchor('Not done / known limits') == 'not-done--known-limits'
    assert github_anchor('`viewplan-plan`') == 'viewplan-plan'


@pytest.mark.parametrize('page', PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_resolve(page: Path) -> None:
    """Each relative link names an existing file and, with a fragment, one of its headings."""
    problems = []
    for target in relative_links(page):
        file_part, _, fragment = target.partition('#')
        dest = (page.parent / file_part).resolve() if file_part else page
        if not dest.exists():
            problems.append(f'{target}: no such file {dest}')
            continue
        if fragment and dest.suffix == '.md' and fragment not in anchors(dest):
            problems.append(f'{target}: no heading #{fragment} in {dest.relative_to(REPO)}')
    assert not problems, f'{page.relative_to(REPO)}:\n' + '\n'.join(problems)


def test_every_chapter_is_linked_from_the_readme() -> None:
    """The README's documentation list reaches every chapter."""
    linked = {(REPO / t.partition('#')[0]).resolve() for t in relative_links(README)}
    missing = [p.name for p in DOCS if p.resolve() not in linked]
    assert not missing, f'chapters the README does not link: {missing}'


# --- commands, options and files the README names ----------------------------------------------


def console_scripts() -> dict[str, str]:
    """console_scripts of the installed distribution, name -> module."""
    dist = metadata.distribution('viewplan_ros')
    return {
        ep.name: ep.value.split(':')[0]
        for ep in dist.entry_points
        if ep.group == 'console_scripts'
    }


def readme_command_lines() -> list[str]:
    """Lines of the README (code blocks and inline code) that invoke one of our commands."""
    text = README.read_text(encoding='utf-8')
    spans = [m.group(1) for m in re.finditer(r'`([^`\n]+)`', prose(text))]
    fenced = [m.group(0) for m in FENCE.finditer(text)]
    lines = [line for block in fenced for line in block.splitlines()]
    out = []
    for item in spans + lines:
        item = item.split('#', 1)[0] if item.lstrip().startswith(('viewplan-', 'python')) else item
        m = re.search(r'(viewplan-[a-z]+|python -m (?:viewplan_ros|sim_nodes)\.[\w.]+)(.*)', item)
        if m:
            out.append(m.group(0))
    return out


def test_readme_commands_exist() -> None:
    """Every ``viewplan-*`` command is installed and every ``python -m`` module exists."""
    scripts = console_scripts()
    problems = []
    for line in readme_command_lines():
        word = line.split()[0] if line.startswith('viewplan-') else line.split()[2]
        if line.startswith('viewplan-'):
            if word not in scripts:
                problems.append(f'{word}: not a console script of the package')
        elif not (REPO / (word.replace('.', '/') + '.py')).is_file():
            problems.append(f'{word}: no such module')
    for name in re.findall(r'ros2 run viewplan_ros ([\w-]+)', README.read_text(encoding='utf-8')):
        if name not in scripts and name != 'TOOL' and not name.endswith('-TOOL'):
            problems.append(f'ros2 run viewplan_ros {name}: no such executable')
    assert readme_command_lines(), 'the README names no command'
    assert not problems, '\n'.join(problems)


@cache
def help_text(module: str) -> str:
    result = subprocess.run(
        [sys.executable, '-m', module, '--help'],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert result.returncode == 0, f'{module} --help: {result.returncode}\n{result.stderr}'
    return result.stdout


@pytest.mark.integration  # starts a process
def test_readme_options_are_in_each_commands_help() -> None:
    """Each ``--option`` the README writes after a command is in that command's ``--help``."""
    scripts = console_scripts()
    problems = []
    for line in readme_command_lines():
        words = line.split()
        module = scripts.get(words[0]) if words[0].startswith('viewplan-') else words[2]
        if module is None:
            continue  # reported by test_readme_commands_exist
        if module.endswith('_node'):
            continue  # nodes take --ros-args, not options
        for option in re.findall(r'(?<![\w-])--[a-z][a-z-]*', line):
            if option == '--ros-args':
                continue
            if not re.search(rf'(?<![\w-]){re.escape(option)}(?![\w-])', help_text(module)):
                problems.append(f'{words[0]}: {option} is not in its --help')
    assert not problems, '\n'.join(sorted(set(problems)))


PATH_PREFIXES = ('config/', 'docs/', 'tools/', 'test/', 'viewplan_ros/', 'sim_nodes/', '.ci/')


def test_readme_paths_exist() -> None:
    """Each repository path the README writes in backticks exists (globs must match)."""
    text = prose(README.read_text(encoding='utf-8'))
    problems = []
    for span in re.findall(r'`([^`\n]+)`', text):
        for word in span.split():
            word = word.strip('(),;')
            if not word.startswith(PATH_PREFIXES) or '$' in word:
                continue
            if not list(REPO.glob(word.rstrip('/'))):
                problems.append(word)
    assert not problems, f'README names paths that do not exist: {problems}'


def test_readme_quick_start_is_the_ci_command() -> None:
    """The README's test command is the one .ci/run runs."""
    ci = (REPO / '.ci' / 'run').read_text(encoding='utf-8')
    command = 'tools/setup-venv && .venv/bin/python -m pytest'
    assert command in ci
    assert f'{command}\n' in README.read_text(encoding='utf-8')


# --- a user's README, no history in the docs ---------------------------------------------------


def test_readme_is_short() -> None:
    """The README is a user's README: the rest is in docs/."""
    lines = README.read_text(encoding='utf-8').count('\n')
    assert lines <= README_MAX_LINES, f'README.md has {lines} lines (at most {README_MAX_LINES})'


def test_no_commit_hash_in_the_docs() -> None:
    """No README or chapter names a commit of this repository (history: CHANGELOG.rst)."""
    if not (REPO / '.git').exists() or shutil.which('git') is None:
        pytest.skip('not a git checkout (or no git)')
    words: dict[str, set[str]] = {}
    for page in PAGES:
        for word in re.findall(r'\b[0-9a-f]{7,40}\b', page.read_text(encoding='utf-8')):
            if re.search('[a-f]', word) and re.search('[0-9]', word):
                words.setdefault(word, set()).add(str(page.relative_to(REPO)))
    if not words:
        return
    result = subprocess.run(
        ['git', 'cat-file', '--batch-check'],
        input=''.join(f'{w}^{{commit}}\n' for w in words),
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
        check=False,
    )
    answers = result.stdout.splitlines()
    assert len(answers) == len(words), result.stderr
    found = {
        w: sorted(words[w])
        for w, answer in zip(words, answers, strict=True)
        if answer.split()[1:2] == ['commit']
    }
    assert not found, f'commit hashes in the docs (move the history to CHANGELOG.rst): {found}'
