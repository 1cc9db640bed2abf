"""Trustworthy file output (issue 15): exclusive crash-safe writes, self-checking array files,
output folders that belong to one command and one run.

- `atomic_write`: the bytes go to a fresh temporary file created exclusively in the target
  folder (`tempfile.mkstemp`: never follows a link planted at its name), are fsynced, then
  renamed onto the target, so a reader or a resumed run sees the old file or the whole new one.
- `save_arrays` / `load_arrays`: ``.npz`` files holding named arrays and a JSON header with
  the SHA-256 of the arrays; loading never unpickles, and a truncated, bit-flipped, forged or
  foreign file raises `CorruptFileError` naming the file and the reason.
- `claim_folder`: an output folder records the command and the run identity that wrote it
  (``manifest.json``); another command's or another run's folder, or a folder holding files
  of unknown origin, is refused unless ``force``; stale temporary files of a killed run are
  removed.
"""

import hashlib
import json
import math
import os
import re
import tempfile

import numpy as np

#: Name of the file that records which command and run own an output folder.
MANIFEST = "manifest.json"
#: Version of the manifest and array-file layout.
FORMAT = 2
_META = "__meta__"
_TMP = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp$")  # names made by `atomic_write`


class CorruptFileError(ValueError):
    """A file this package wrote that cannot be trusted (truncated, altered, foreign); names the file."""

    def __init__(self, path, reason):
        self.path, self.reason = str(path), reason
        super().__init__(f"{path}: {reason}")


_UMASK = os.umask(0o022)
os.umask(_UMASK)


def atomic_write(path, write):
    """Calls ``write(f)`` on a new temporary binary file beside ``path``, fsyncs it, then renames
    it onto ``path``; the temporary file is removed if ``write`` fails."""
    folder, name = os.path.split(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # the mode of an ordinary new file (mkstemp's is 0600)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.lexists(tmp):
            os.unlink(tmp)
        raise


def write_text(path, text: str):
    """`atomic_write` of a UTF-8 text."""
    atomic_write(path, lambda f: f.write(text.encode()))


def remove_stale_temporaries(folder) -> int:
    """Deletes the temporary files a killed `atomic_write` left in ``folder``; returns their count."""
    n = 0
    if os.path.isdir(folder):
        for name in os.listdir(folder):
            if _TMP.match(name):
                os.unlink(os.path.join(folder, name))
                n += 1
    return n


def checksum(arrays: dict) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of ``arrays`` (in name order)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def identity_hash(identity) -> str:
    """A short stable hash of a JSON-able run identity."""
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]


def save_arrays(path, arrays: dict, meta: dict | None = None):
    """Writes ``arrays`` (name → array; no object arrays) and ``meta`` (JSON) with the arrays' checksum."""
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in arrays.items():
        if v.dtype == object:
            raise TypeError(f"{k}: object arrays are not saved (they would need pickle)")
    header = json.dumps({**(meta or {}), "format": FORMAT, "sha256": checksum(arrays)}, sort_keys=True)
    atomic_write(path, lambda f: np.savez(f, **{_META: np.asarray(header)}, **arrays))


def load_arrays(path, expected: dict | None = None) -> tuple[dict, dict]:
    """(arrays, meta) of a `save_arrays` file; `CorruptFileError` if it cannot be read, its checksum
    fails, or a key of ``expected`` has another value in its header (naming the first such key)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop(_META)))
    except FileNotFoundError:
        raise
    except KeyError:
        raise CorruptFileError(path, "has no header: not written by this version of afxntsm") from None
    except Exception as err:  # noqa: BLE001  (a corrupt zip can raise almost anything)
        raise CorruptFileError(path, f"unreadable ({_reason(err)})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CorruptFileError(path, f"unknown format {meta.get('format') if isinstance(meta, dict) else meta!r}")
    if meta.get("sha256") != checksum(arrays):
        raise CorruptFileError(path, "checksum mismatch: its arrays were altered or damaged")
    for k, v in (expected or {}).items():
        if meta.get(k) != v:
            raise CorruptFileError(path, f"belongs to another run ({k} = {meta.get(k)!r}, expected {v!r})")
    return arrays, meta


def _reason(err) -> str:
    text = str(err).split("\n")[0].strip()
    if "pickle" in text:  # NumPy's advice to unpickle a file it cannot trust
        text = "it holds pickled objects, which are never loaded"
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def check_output_path(path, what="--out"):
    """Rejects an empty path and a path that exists but is not a folder, naming ``what``."""
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise ValueError(f"{what} must name a folder, got {str(path)!r}")
    if os.path.lexists(path) and not os.path.isdir(path):
        raise ValueError(f"{what} {str(path)!r} exists and is not a folder")


def check_output_file(path, what):
    """Rejects a file path that is empty, a folder, or in a folder that does not exist, naming ``what``."""
    if not str(path).strip():
        raise ValueError(f"{what} must name a file, got {str(path)!r}")
    if os.path.isdir(path):
        raise ValueError(f"{what} {str(path)!r} is a folder; give a file name")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise ValueError(f"{what} {str(path)!r}: folder {parent!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise PermissionError(13, "Permission denied", parent)


def claim_folder(out, command: str, identity: dict, *, force: bool = False, files=(), subfolders=()) -> bool:
    """Makes ``out`` the output folder of ``command`` with run ``identity``, before any work.

    Refuses (ValueError naming the folder and why), unless ``force``: a folder whose manifest names
    another command, or the same command with another identity (the differing keys are named), or
    an unreadable manifest, or a folder holding files but no manifest. ``files`` (names the run will
    write) must not be folders; ``subfolders`` are created. Removes stale temporaries of a killed
    run. Returns True when the folder already held this same run (a resume).
    """
    check_output_path(out)
    path = os.path.join(out, MANIFEST)
    same = False
    if os.path.isdir(out):
        old = None
        if os.path.lexists(path):
            try:
                with open(path, encoding="utf-8") as f:
                    old = json.load(f)
                if not (isinstance(old, dict) and isinstance(old.get("identity"), dict)):
                    raise ValueError("no command or identity in it")
            except (ValueError, UnicodeDecodeError) as err:
                if not force:
                    raise ValueError(f"{path} is corrupt ({_reason(err)}); delete it, use another --out, "
                                     f"or pass --force") from None
                old = None
        if old is not None:
            if old.get("command") != command:
                if not force:
                    raise ValueError(f"{out} holds the outputs of `afxntsm {old.get('command')}`; use another "
                                     f"--out, or --force to replace them")
            else:
                diff = differing_keys(old["identity"], identity)
                same = not diff
                if diff and not force:
                    raise ValueError(f"{out} holds another `afxntsm {command}` run (differs in: {', '.join(diff)}); "
                                     f"use another --out, or --force to replace it")
        elif not force:
            foreign = sorted(n for n in os.listdir(out) if not _TMP.match(n))
            if foreign:
                shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
                raise ValueError(f"{out} already holds files that no afxntsm run claims ({shown}); use an empty "
                                 f"or new folder, or --force")
    for name in files:
        p = os.path.join(out, name)
        if os.path.isdir(p) and not os.path.islink(p):
            raise ValueError(f"{p} is a folder, but the run writes a file there")
    os.makedirs(out, exist_ok=True)
    for sub in subfolders:
        p = os.path.join(out, sub)
        if os.path.lexists(p) and not os.path.isdir(p):
            raise ValueError(f"{p} exists and is not a folder")
        os.makedirs(p, exist_ok=True)
    for folder in (out, *(os.path.join(out, s) for s in subfolders)):
        remove_stale_temporaries(folder)
    identity = _jsonable(identity)
    manifest = dict(command=command, format=FORMAT, run_id=identity_hash(identity), identity=identity)
    write_text(path, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return same


def _jsonable(x):
    """The value as it reads back from JSON (tuples → lists), for comparisons with a file's record."""
    return json.loads(json.dumps(x))


def differing_keys(recorded: dict, current: dict) -> list:
    """The sorted top-level keys whose values differ between a dict read back from JSON and ``current``."""
    current = _jsonable(current)
    return sorted(k for k in set(recorded) | set(current) if recorded.get(k) != current.get(k))


def to_jsonable(x):
    """NumPy/JAX arrays and scalars → lists/floats; NaN and ±inf → null."""
    if isinstance(x, dict):
        return {k: to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):
        return to_jsonable(np.asarray(x).tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json(path, obj):
    """`atomic_write` of ``obj`` as JSON (NaN and ±inf as null, see `to_jsonable`)."""
    write_text(path, json.dumps(to_jsonable(obj), indent=2) + "\n")
