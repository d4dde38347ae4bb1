"""Files that must not be lost or trusted blindly.

- `atomic_write_bytes` / `atomic_write_text`: a reader sees the old file or the new one,
  never half of one (temp file in the same folder, fsync, `os.replace`);
- `check_torch_file`: a torch zip that is truncated or whose bytes changed is refused
  with an error saying which, before `torch.load` sees it;
- `check_output_dir` / `check_output_file`: an output path is checked before the work
  that fills it starts, not after;
- `file_digest`, `remove_stale`: what the run cache needs to verify its entries and to
  clean the temporary folders a killed process left;
- `source_digest`: what the caches are keyed by, the code of the modules that computed an
  entry, docstrings and comments aside.
"""

from __future__ import annotations

import ast
import hashlib
import io
import os
import re
import shutil
import tempfile
import tokenize
import zipfile
from pathlib import Path


class DamagedFileError(ValueError):
    """A file that is truncated, corrupted or not of the expected kind."""


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the usual file mode
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def source_digest(modules) -> str:
    """A 16-hex-digit digest of the code of the named patrolbook modules (`code_text`): a
    cache keyed by it misses whenever the code that computed its values changes, and
    survives an edit of docstrings, comments or blank lines."""
    package = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in modules:
        code = code_text((package / f"{name}.py").read_text(encoding="utf-8"))
        h.update(name.encode() + b"\0" + code.encode() + b"\0")
    return h.hexdigest()[:16]


def code_text(source: str) -> str:
    """`source` without its comments, its string statements (docstrings: they compute
    nothing, as long as no code reads ``__doc__``), its blank lines and the trailing spaces
    of its rows. Kept as they are: the rows of multi-line literals (their blanks and spaces
    are data) and a row after a backslash continuation (even blank, it ends the statement).
    What to cut is found from positions of tokens and statements, not from how a Python
    version prints code."""
    source = source.removeprefix("\ufeff")
    lines = source.split("\n")  # the rows of ast and tokenize (splitlines also splits at \f)
    cut = [[False] * len(line) for line in lines]

    def blank(start, end):  # (row, column) pairs, rows from 1, columns in characters
        for row in range(start[0], end[0] + 1):
            a = start[1] if row == start[0] else 0
            b = end[1] if row == end[0] else len(lines[row - 1])
            cut[row - 1][a:b] = [True] * (b - a)

    def column(row, byte):  # ast counts columns in UTF-8 bytes
        return len(lines[row - 1].encode()[:byte].decode())

    docs = set()
    for n in ast.walk(ast.parse(source)):
        if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) \
                and isinstance(n.value.value, str):
            start = (n.lineno, column(n.lineno, n.col_offset))
            blank(start, (n.end_lineno, column(n.end_lineno, n.end_col_offset)))
            docs.add(start)
    verbatim = set()  # rows of multi-line literals
    for t in tokenize.generate_tokens(io.StringIO(source).readline):
        if t.type == tokenize.COMMENT:
            blank(t.start, t.end)
        elif t.start[0] < t.end[0] and t.type not in (tokenize.NEWLINE, tokenize.NL) \
                and t.start not in docs:
            verbatim.update(range(t.start[0], t.end[0] + 1))
    kept, joined = [], False
    for i, (line, gone) in enumerate(zip(lines, cut), start=1):
        text = "".join(c for c, g in zip(line, gone) if not g)
        if i in verbatim or joined:
            kept.append(text)
        elif text.strip():
            kept.append(text.rstrip())
        # a backslash continuation (in a literal's rows, verbatim anyway, it is an escape)
        joined = text.endswith("\\")
    return "\n".join(kept)


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 of the file's bytes, hex."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def check_torch_file(path: str | os.PathLike) -> None:
    """Raise DamagedFileError unless `path` is a whole zip archive (as ``torch.save``
    writes) whose members' CRC-32 checksums all match; FileNotFoundError if it is missing."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except (zipfile.BadZipFile, EOFError):
        with open(path, "rb") as f:
            head = f.read(4)
        raise DamagedFileError(f"{path} is truncated (its zip directory is missing)"
                               if head == b"PK\x03\x04" or not head
                               else f"{path} is not a torch file (not a zip archive)") from None
    except zipfile.LargeZipFile as e:
        raise DamagedFileError(f"{path}: {e}") from None
    if bad is not None:
        raise DamagedFileError(f"{path} is corrupted: the checksum of {bad} does not match")


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_output_dir(path: str | os.PathLike, what: str) -> Path:
    """`path` is, or can be created as, a writable folder; else an OSError naming `what`."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{what} {path} is a file, not a directory")
    base = _nearest_existing(path.absolute())
    if not base.is_dir():
        raise NotADirectoryError(f"{what} {path}: {base} is a file, not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise PermissionError(f"{what} {path}: {base} is not writable")
    return path


def check_output_file(path: str | os.PathLike, what: str) -> Path:
    """`path` names a file that can be written into an existing, writable folder."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{what} {path} is a directory, not a file")
    parent = path.absolute().parent
    if not parent.is_dir():
        raise FileNotFoundError(f"{what} {path}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists()
                                                    and not os.access(path, os.W_OK)):
        raise PermissionError(f"{what} {path} is not writable")
    return path


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def remove_stale(folder: str | os.PathLike, pattern: str) -> list[Path]:
    """Delete the entries of `folder` whose name fully matches `pattern`, a regex whose
    group 1 is the id of the process that made them, if that process is gone."""
    folder, gone = Path(folder), []
    if not folder.is_dir():
        return gone
    for p in folder.iterdir():
        m = re.fullmatch(pattern, p.name)
        if m and int(m.group(1)) != os.getpid() and not pid_alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
            gone.append(p)
    return gone
