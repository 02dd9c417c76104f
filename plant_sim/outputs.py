"""Output paths: checked before a run, written with one-line errors (never a traceback).

A run can take minutes and its results exist only in memory until written, so the
commands check every output path before they start (`check_folder`, `check_file`)
and a write that still fails (disk full, a race) ends as one :class:`OutputError`
line naming the path.
"""

from __future__ import annotations

from pathlib import Path

from dbc.files import file_refuses_writes, folder_refuses_files, same_file
from plant_sim.errors import OutputError


def _creatable(folder: Path) -> str | None:
    """Why ``folder`` cannot be used or created as a folder, or None if it can."""
    if folder.exists():
        if not folder.is_dir():
            return f"{folder} is not a folder"
        return folder_refuses_files(folder)
    for parent in folder.parents:
        if parent.exists():
            if not parent.is_dir():
                return f"cannot create it: {parent} is not a folder"
            problem = folder_refuses_files(parent)
            return None if problem is None else f"cannot create it: {problem}"
    return None


def check_folder(folder: Path, option: str) -> None:
    """Raise OutputError if ``folder`` (given as ``option``) cannot hold new files."""
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{option} {folder}: is not a folder")
    problem = _creatable(folder)
    if problem is not None:
        raise OutputError(f"{option} {folder}: {problem}")


def check_file(path: Path, option: str) -> None:
    """Raise OutputError if the file ``path`` (given as ``option``) cannot be written."""
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder, not a file")
    problem = file_refuses_writes(path) if path.exists() else None
    if problem is not None:
        raise OutputError(f"{option} {path}: {problem}")
    problem = _creatable(path.parent)
    if problem is not None:
        raise OutputError(f"{option} {path}: {problem}")


def check_distinct(outputs: list[tuple[str, Path | None]], inputs: list[tuple[str, Path]]) -> None:
    """Raise OutputError if an output path (option, path) names another output's file or
    an input's: the later write would replace the first file, or the input itself."""
    given = [(option, path) for option, path in outputs if path is not None]
    for i, (option, path) in enumerate(given):
        for other, earlier in given[:i]:
            if same_file(path, earlier):
                raise OutputError(
                    f"{option} {path}: is the {other} file; one would replace the other"
                )
        for other, source in inputs:
            if same_file(path, source):
                raise OutputError(f"{option} {path}: is the {other} file; the run would replace it")


def make_parent(path: Path) -> None:
    """Create the folder ``path`` goes into; OutputError naming ``path`` if that fails."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{path}: cannot create its folder: {err.strerror or err}") from None


def write_text(path: Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path``, creating its folder."""
    make_parent(path)
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as err:
        raise OutputError(f"{path}: cannot write: {err.strerror or err}") from None
    return path
