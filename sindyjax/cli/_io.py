"""Paths of the command line: checked before any work, written atomically.

Every command goes through :func:`prepare_paths` before it imports JAX: input logs must exist
and be files; each output's parent folder is created (as ``mkdir -p``) and must be a writable
folder; an output must not be an existing folder. Results are then written by
:func:`write_text` / :func:`write_with` to a temporary file in the same folder and renamed over
the target, so a failed or interrupted run never leaves a partial file.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from ._args import INPUTS, OUTPUTS

__all__ = ["CliError", "prepare_paths", "write_text", "write_with"]

_UMASK = os.umask(0)
os.umask(_UMASK)


class CliError(ValueError):
    """A user error of the command line: printed as one line, exit code 2."""


def _check_input(flag: str, value: str) -> None:
    path = Path(value)
    if not path.exists():
        raise CliError(f"--{flag} {value}: no such file.")
    if not path.is_file():
        raise CliError(f"--{flag} {value}: is not a file.")
    if not os.access(path, os.R_OK):
        raise CliError(f"--{flag} {value}: not readable (permission denied).")


def _writable_folder(flag: str, folder: Path, value: str) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise CliError(f"--{flag} {value}: {folder} exists and is not a folder.") from None
    except OSError as err:
        raise CliError(
            f"--{flag} {value}: cannot create folder {folder}: {err.strerror}."
        ) from None
    try:
        # A real probe: os.access says yes to root on read-only or special file systems.
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        msg = f"--{flag} {value}: cannot write in folder {folder}: {err.strerror}."
        raise CliError(msg) from None


def _check_output(flag: str, value: str, kind: str) -> None:
    path = Path(value)
    if kind == "dir":
        if path.exists() and not path.is_dir():
            raise CliError(f"--{flag} {value}: exists and is not a folder.")
        _writable_folder(flag, path, value)
        return
    if path.is_dir():
        raise CliError(f"--{flag} {value}: is a folder; give a file name.")
    if path.exists() and not os.access(path, os.W_OK):
        raise CliError(f"--{flag} {value}: the file exists and is not writable.")
    _writable_folder(flag, path.parent if str(path.parent) else Path("."), value)


def prepare_paths(command: str, args) -> None:
    """Check the inputs and prepare the outputs of ``command`` (see the module docstring)."""
    # Every attribute named in INPUTS/OUTPUTS is an option of that command's parser, so it is
    # always set on ``args`` (no default needed).
    for attr in INPUTS.get(command, ()):
        value = getattr(args, attr)
        for v in value if isinstance(value, list) else ([value] if value else []):
            _check_input(attr.replace("_", "-"), v)
    for attr, kind in OUTPUTS.get(command, ()):
        if kind == "dir" and args.no_figures:  # only `reproduce` writes a folder
            continue
        value = getattr(args, attr)
        if value:
            _check_output(attr.replace("_", "-"), value, kind)


def write_with(path: str | os.PathLike, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` on a temporary path next to ``path``, then rename it to ``path``.

    The temporary name keeps the suffix of ``path`` (savers such as ``np.savez`` and matplotlib
    choose the format by it). On any error the temporary file is removed and ``path`` is left
    as it was.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent if str(path.parent) else "."
    )
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual permissions
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`write_with`)."""
    write_with(path, lambda tmp: tmp.write_text(text))
