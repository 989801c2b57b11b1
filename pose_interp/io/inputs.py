"""
Input discovery for the offline commands: paths, globs and folders to a list of inputs.

One input is a trajectory file, a bag file, or a rosbag2 folder (a folder holding
``metadata.yaml``: one bag, never looked into). Any other folder stands for the inputs among its
entries. A run is a *batch* (one output per input, ``-o DIR``) as soon as several inputs are
named, or one glob or plain folder is given, even if it yields a single input: a script that
passes ``bags/*.mcap`` gets a folder of outputs however many bags there are that day.
"""

from __future__ import annotations

import dataclasses
import glob
import os
from pathlib import Path
from typing import Sequence

from pose_interp.io.errors import InputFileError, OutputExistsError

# Entries of a plain folder taken as inputs; anything else (README, PROVENANCE, hidden files)
# is passed over.
INPUT_SUFFIXES = ('.bag', '.mcap', '.db3', '.txt', '.csv', '.tum')
_GLOB_CHARS = frozenset('*?[')


@dataclasses.dataclass(frozen=True)
class Inputs:
    """
    The inputs named on a command line.

    Attributes
    ----------
    paths : tuple of pathlib.Path
        In the order given; glob matches and folder entries sorted by name.
    batch : bool
        True when the run must give one output per input (several inputs, a glob or a folder).
    """

    paths: tuple[Path, ...]
    batch: bool


def is_rosbag2_folder(path: Path) -> bool:
    """True for a folder holding ``metadata.yaml`` (a rosbag2 bag, one input)."""
    return path.is_dir() and (path / 'metadata.yaml').is_file()


def _folder_inputs(folder: Path) -> list[Path]:
    found = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith('.'):
            continue
        if is_rosbag2_folder(entry) or (entry.is_file() and entry.suffix in INPUT_SUFFIXES):
            found.append(entry)
    if not found:
        raise InputFileError(f'{folder}: no inputs in the folder (bags, rosbag2 folders or '
                             f'{", ".join(INPUT_SUFFIXES[3:])} files)')
    return found


def expand_inputs(items: Sequence[str | os.PathLike[str]]) -> Inputs:
    """
    The inputs named by ``items`` (paths, globs, folders), duplicates removed.

    A path that does not exist is kept as an input, so that it fails as that input (named)
    while the others run; a glob that matches nothing and a folder with no input refuse the
    whole command, since they name no input to report on.

    Raises
    ------
    InputFileError
        A glob without a match, or a folder without inputs (named).
    """
    paths: list[Path] = []
    batch = len(items) > 1
    for item in items:
        text = os.fspath(item)
        path = Path(text)
        if _GLOB_CHARS & set(text) and not path.exists():
            matches = sorted(glob.glob(text, recursive=True))
            if not matches:
                raise InputFileError(f'{text}: no input matches the pattern')
            batch = True
            for match in map(Path, matches):
                if match.is_dir() and not is_rosbag2_folder(match):
                    paths.extend(_folder_inputs(match))
                else:
                    paths.append(match)
        elif path.is_dir() and not is_rosbag2_folder(path):
            batch = True
            paths.extend(_folder_inputs(path))
        else:
            paths.append(path)
    # The same path named twice is one input. Two names of one file (links) are two inputs:
    # each writes its own output, named after it.
    unique: dict[str, Path] = {}
    for path in paths:
        unique.setdefault(os.path.normpath(path.absolute()), path)
    return Inputs(tuple(unique.values()), batch)


def output_stem(path: Path) -> str:
    """The name of an input's outputs: ``run7.mcap`` -> ``run7``, ``bag_dir/`` -> ``bag_dir``."""
    return path.name if path.is_dir() else path.stem


def plan_outputs(inputs: Sequence[Path], folder: Path, suffix: str, *,
                 force: bool) -> list[Path]:
    """
    One output path in ``folder`` per input (its stem and ``suffix``), checked before any work.

    Raises
    ------
    OutputExistsError
        Two inputs would write the same output (both named), or an output exists and ``force``
        is False (the first named, with how many more).
    InputFileError
        ``folder`` exists and is not a folder.
    """
    if folder.exists() and not folder.is_dir():
        raise InputFileError(f'{folder}: with several inputs -o must be a folder, and this is a '
                             f'file')
    outputs = [folder / (output_stem(p) + suffix) for p in inputs]
    seen: dict[Path, Path] = {}
    for source, out in zip(inputs, outputs):
        if out in seen:
            raise OutputExistsError(f'{seen[out]} and {source} would both write {out}; rename '
                                    f'one or run them apart')
        seen[out] = source
    existing = [out for out in outputs if out.exists() or out.is_symlink()]
    if existing and not force:
        more = f' (and {len(existing) - 1} more)' if len(existing) > 1 else ''
        raise OutputExistsError(f'{existing[0]}: exists{more}; pass --force to overwrite')
    for out in outputs:
        for other in inputs:
            if same_path(out, other):
                raise OutputExistsError(f'{out}: is the input {other}; an input is never '
                                        f'overwritten (choose another -o folder)')
    return outputs


def same_path(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """
    Whether two paths name one file: the same resolved path, or the same file (a hard link).

    Spelling is not enough: ``./a.txt``, ``a.txt`` and a symlink to it are one file.
    """
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return a.absolute() == b.absolute()


def check_outputs(outputs: dict[str, str | os.PathLike[str] | None],
                  inputs: dict[str, str | os.PathLike[str] | None], *, force: bool,
                  need_folder: bool = True) -> None:
    """
    Refuse, before any work, every output that would fail or do harm once written.

    Parameters
    ----------
    outputs : dict
        ``{'-o': path, '--status-out': path}``: the option names are put in the messages; a
        None value is skipped.
    inputs : dict
        The files read (``{'INPUT': path, '--at': path}``), None skipped: an output that is one
        of them is refused even with ``force`` (it would destroy what it is computed from).
    force : bool
        Existing outputs may be replaced.
    need_folder : bool
        The folder of each output must exist (a single output; a batch makes its folders).

    Raises
    ------
    OutputExistsError
        An output is an input, two outputs are one file, or one exists without ``force``.
    InputFileError
        An output's folder does not exist (or is not a folder).
    """
    named = [(flag, Path(path)) for flag, path in outputs.items() if path is not None]
    read = [(flag, Path(path)) for flag, path in inputs.items() if path is not None]
    for flag, out in named:
        for in_flag, source in read:
            if same_path(out, source):
                raise OutputExistsError(f'{flag} {out}: is the input ({in_flag} {source}); an '
                                        f'input is never overwritten, even with --force')
    for i, (flag, out) in enumerate(named):
        for other_flag, other in named[i + 1:]:
            if same_path(out, other):
                raise OutputExistsError(f'{flag} {out} and {other_flag} {other} are the same '
                                        f'file; give them different paths')
    for flag, out in named:
        if need_folder:
            folder = out.parent if str(out.parent) else Path('.')
            if not folder.is_dir():
                raise InputFileError(f'{flag} {out}: folder {folder} does not exist')
        if (out.exists() or out.is_symlink()) and not force:
            raise OutputExistsError(f'{out}: exists; pass --force to overwrite')
