"""The one rule for output directories: never clobber what a tool did not write."""

import os
import shutil
from pathlib import Path

__all__ = ['OutputDirError', 'check_output_dir', 'fresh_output_dir']


class OutputDirError(ValueError):
    """An output directory that may not be (re)written; the message starts with ``--out:``."""


def check_output_dir(out: str | os.PathLike[str], overwrite: bool, marker: str) -> None:
    """Refuse an existing ``out`` unless ``overwrite`` and it is empty or holds ``marker``.

    Parameters
    ----------
    out : path-like
        Directory the tool is about to create.
    overwrite : bool
        The tool's ``--overwrite`` flag.
    marker : str
        File name that only this tool writes into its output directories.
    """
    out = Path(out)
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise OutputDirError(f'--out: {out} exists; choose a new directory or pass '
                                 '--overwrite')
        if not out.is_dir():
            raise OutputDirError(f'--out: {out} exists and is not a directory')
        if any(out.iterdir()) and not (out / marker).exists():
            raise OutputDirError(f'--out: {out} is not empty and has no {marker}: it was not '
                                 'written by this tool; refusing to replace it')
    else:
        existing = next(p for p in out.absolute().parents if p.exists())
        if not existing.is_dir():
            raise OutputDirError(f'--out: {existing} is not a directory')


def fresh_output_dir(out: str | os.PathLike[str], marker: str | None = None,
                     text: str = '') -> Path:
    """Create ``out`` empty (replacing what :func:`check_output_dir` allowed), with its
    ``marker`` file holding ``text`` if a marker is given; returns ``out`` as a Path."""
    out = Path(out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    if marker:
        (out / marker).write_text(text)
    return out
