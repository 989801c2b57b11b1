"""
The README and docs/ stay in step with the code they describe.

Every relative link resolves (files and ``#anchors``); every parameter the docs name (``N.x`` for
a source, ``O.x`` for a rate output, ``T.x`` for a trigger output) is declared by
``pose_interp.config`` and set in ``config/pose_interp.yaml``; every ``pose-interp`` command line
in a shell block parses with the tool's own parser; the README's Python example prints what the
README shows below it.
"""

from __future__ import annotations

from pathlib import Path
import re
import shlex
import subprocess
import sys

import pytest
import yaml

from pose_interp import config as cfg
from pose_interp.cli.main import build_parser

REPO = Path(__file__).resolve().parents[1]
README = REPO / 'README.md'
DOCS = sorted([README, *(REPO / 'docs').glob('*.md')])
PARAMETER_FILE = REPO / 'config' / 'pose_interp.yaml'

LINK = re.compile(r'!?\[[^\]]*\]\(([^)\s]+)\)')
CODE_SPAN = re.compile(r'`([^`\n]+)`')
# A placeholder block name, a dot, a parameter name: `N.window_s`, `O.rate_hz`, `T.queue_size`.
PARAMETER = re.compile(r'(?<![\w/.~])([NOT])\.([a-z][a-z0-9_]*)\b')
FENCE = re.compile(r'^```(\w*)\n(.*?)^```$', re.MULTILINE | re.DOTALL)
EXAMPLE_TIMEOUT_S = 60
# The README section whose first python block is the example and whose next block is its output.
EXAMPLE_HEADING = '## In Python'


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = heading.strip().lower()
    text = re.sub(r'[^\w\- ]', '', text)
    return text.replace(' ', '-')


def _anchors(path: Path) -> set[str]:
    text = FENCE.sub('', path.read_text())
    return {_slug(m.group(1)) for m in re.finditer(r'^#+ (.+)$', text, re.MULTILINE)}


def _prose(path: Path) -> str:
    """The text outside fenced blocks (links inside code are not links)."""
    return FENCE.sub('', path.read_text())


def test_docs_exist():
    names = {p.name for p in DOCS}
    assert {'README.md', 'node.md', 'cli.md', 'methods.md', 'benchmarks.md',
            'development.md'} <= names


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_resolve(doc):
    checked = 0
    for target in LINK.findall(_prose(doc)):
        if re.match(r'[a-z]+:', target):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition('#')
        path = (doc.parent / file_part).resolve() if file_part else doc
        assert path.exists(), f'{doc.name}: link {target!r}: {path} does not exist'
        if anchor:
            assert path.suffix == '.md', f'{doc.name}: link {target!r}: anchor into a non-md file'
            assert anchor in _anchors(path), (
                f'{doc.name}: link {target!r}: no heading with anchor #{anchor} in {path.name} '
                f'(it has {sorted(_anchors(path))})')
        checked += 1
    if doc == README:
        assert checked >= 5, 'the README links its docs'


def _yaml_fields() -> dict[str, set[str]]:
    """Per kind (N, O, T): the field names the shipped parameter file sets in some block."""
    params = yaml.safe_load(PARAMETER_FILE.read_text())['pose_interp']['ros__parameters']
    kinds = {'N': 'sources', 'O': 'outputs', 'T': 'triggers'}
    return {kind: {key for name in params.get(group, []) for key in params[name]}
            for kind, group in kinds.items()}


def _declared() -> dict[str, set[str]]:
    return {
        'N': {s.field_name for s in cfg.source_parameter_specs('N')},
        'O': {s.field_name for s in cfg.output_parameter_specs('O')},
        'T': {s.field_name for s in cfg.trigger_parameter_specs('T')},
    }


def _named_parameters() -> list[tuple[str, str, str]]:
    """(doc, kind, field) for every `N.x`-style parameter in a code span of the docs."""
    found = []
    for doc in DOCS:
        for span in CODE_SPAN.findall(_prose(doc)):
            for kind, name in PARAMETER.findall(span):
                found.append((doc.name, kind, name))
    return found


def test_named_parameters_are_declared_and_in_the_parameter_file():
    named = _named_parameters()
    # The node guide names the parameters it summarises; an empty list means the pattern broke.
    assert len({(k, n) for _, k, n in named}) >= 15, named
    declared = _declared()
    in_file = _yaml_fields()
    for doc, kind, name in named:
        assert name in declared[kind], (
            f'{doc}: `{kind}.{name}` is not a parameter of the node '
            f'(declared: {sorted(declared[kind])})')
        assert name in in_file[kind], (
            f'{doc}: `{kind}.{name}` is not set in config/pose_interp.yaml, the reference the '
            f'docs point to')


def _shell_command_lines() -> list[tuple[str, str]]:
    """(doc, line) for every command in an ``sh`` block, continuation lines joined."""
    lines = []
    for doc in DOCS:
        for lang, body in FENCE.findall(doc.read_text()):
            if lang != 'sh':
                continue
            for command in body.replace('\\\n', ' ').splitlines():
                command = command.split(' #')[0].strip()
                if command and not command.startswith('#'):
                    lines.append((doc.name, command))
    return lines


def test_documented_pose_interp_commands_parse():
    parser = build_parser()
    commands = [(doc, line) for doc, line in _shell_command_lines()
                if re.match(r'(\.venv/bin/)?pose-interp ', line)]
    assert len({c for _, c in commands}) >= 8, commands
    for doc, line in commands:
        argv = shlex.split(line)[1:]
        try:
            parser.parse_args(argv)
        except SystemExit as err:
            pytest.fail(f'{doc}: {line!r} does not parse (exit {err.code})')


def test_readme_python_example_prints_what_the_readme_shows():
    text = README.read_text()
    section = text.split(EXAMPLE_HEADING, 1)[1].split('\n## ', 1)[0]
    blocks = FENCE.findall(section)
    assert len(blocks) >= 2 and blocks[0][0] == 'python', blocks
    code, shown = blocks[0][1], blocks[1][1]
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=EXAMPLE_TIMEOUT_S, cwd=REPO)
    assert run.returncode == 0, run.stderr
    assert run.stdout == shown, f'the README shows:\n{shown}\nthe example prints:\n{run.stdout}'
