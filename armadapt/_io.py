"""Small file helpers: atomic writes, data folders, reading TOML files."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path

from .errors import ArmadaptError

_PACKAGE_DIR = Path(__file__).resolve().parent


MAX_TEXT_BYTES = 64 * 2**20  # a text file (JSON, TOML) larger than this is refused before it is read


def read_text(path: Path, error: type[ArmadaptError], what: str) -> str:
    """The UTF-8 text at ``path`` (a byte-order mark is allowed); missing, unreadable,
    oversized or not UTF-8 is ``error`` naming the file."""
    try:
        size = path.stat().st_size
        if size > MAX_TEXT_BYTES:
            raise error(f"{path}: {what} file is {size / 2**20:.0f} MB, more than the "
                        f"{MAX_TEXT_BYTES / 2**20:.0f} MB a {what} file can be")
        return path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise error(f"{path}: {what} file not found") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not a {what} file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what} file ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a UTF-8 text file (byte {exc.start}: {exc.reason})") from None


def parse_json(text: str, where, error: type[ArmadaptError]):
    """``text`` as JSON; invalid or absurdly nested JSON is ``error`` naming ``where``."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{where}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except RecursionError:
        raise error(f"{where}: JSON nested too deeply to be a valid file") from None


def did_you_mean(key: str, known) -> str:
    """``", did you mean 'x'?"`` for the closest known key, or nothing."""
    import difflib

    close = difflib.get_close_matches(str(key), [str(k) for k in known], n=1, cutoff=0.6)
    return f", did you mean {close[0]!r}?" if close else ""


def read_toml(path: Path, error: type[ArmadaptError], what: str) -> dict:
    """The TOML document at ``path``; a missing or broken file is ``error`` naming it."""
    text = read_text(path, error, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise error(f"{path}: TOML nested too deeply to be a valid {what} file") from None


def data_dir(name: str) -> Path:
    """Folder ``robots`` or ``scenes``: inside the installed wheel, else the checkout."""
    for candidate in (_PACKAGE_DIR / "_data" / name, _PACKAGE_DIR.parent / name):
        if candidate.is_dir():
            return candidate
    raise ArmadaptError(f"armadapt's {name}/ folder is missing from the installation ({_PACKAGE_DIR})")


def check_writable_target(path: str | os.PathLike, what: str = "output") -> Path:
    """Fail early, before any work, if ``path`` cannot be written."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ArmadaptError(f"{what} {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise ArmadaptError(f"{what} {path}: folder {folder} is not writable")
    if path.is_dir():
        raise ArmadaptError(f"{what} {path}: is a folder, not a file")
    return path


def refuse_overwriting(inputs, outputs) -> None:
    """Fail before any work if an output path is also an input path, or two outputs are
    the same file: ``inputs`` and ``outputs`` map what a path is (e.g. "demo",
    "--plot") to the path; None entries are skipped."""
    seen: dict[Path, str] = {}
    for what, path in list(inputs.items()):
        for p in (path if isinstance(path, list | tuple) else [path]):
            if p is not None:
                seen[Path(p).resolve()] = f"the input {what} {p}"
    for what, path in outputs.items():
        if path is None:
            continue
        key = Path(path).resolve()
        if key in seen:
            raise ArmadaptError(f"{what} {path} is {seen[key]}: refusing to overwrite it")
        seen[key] = f"the output {what} {path}"


STALE_TEMP_AGE = 60.0  # s: a temporary file of a write this old was left by a killed writer


def remove_stale_temps(final: Path) -> None:
    """Temporary files (or folders) of earlier writes to ``final`` that were killed
    before they could clean up (older than ``STALE_TEMP_AGE``)."""
    import shutil
    import time

    now = time.time()
    for old in final.parent.glob(f".{final.name}.*.tmp"):
        with contextlib.suppress(OSError):
            if now - old.stat().st_mtime > STALE_TEMP_AGE:
                if old.is_dir() and not old.is_symlink():
                    shutil.rmtree(old)
                else:
                    old.unlink()


def _file_mode() -> int:
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


_FILE_MODE = _file_mode()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, what: str = "output") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    A failure (exception) removes the temporary file, so no half-written output is
    ever left behind under the final name, and the previous file stays as it was;
    temporary files that killed writers left beside it are removed first.
    """
    final = check_writable_target(path, what)
    remove_stale_temps(final)
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, _FILE_MODE)  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp_path, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_text_atomic(path: str | os.PathLike, text: str, what: str = "output") -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (temp file + fsync + rename)."""
    return write_bytes_atomic(path, text.encode("utf-8"), what)


def write_bytes_atomic(path: str | os.PathLike, data: bytes, what: str = "output") -> Path:
    """Write ``data`` to ``path`` atomically (temp file + fsync + rename)."""
    with atomic_path(path, what) as tmp:
        with open(tmp, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
    return Path(path)
