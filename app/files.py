"""Files written all at once: readers never see half a report, figure or settings file, and a
signal (Ctrl-C, SIGTERM) leaves no half-written or temporary file: it acts once the file is in
place."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Callable

HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM)  # held while a file is written


def replace_atomically(path: Path | str, write: Callable[[str], None],
                       suffix: str = ".tmp") -> None:
    """Call write(tmp) on a temporary file in path's folder, then move it onto path (os.replace)
    with the permissions a new file would get. On any error the temporary file is removed and
    path is left as it was. SIGINT and SIGTERM are held meanwhile (`signals_held`)."""
    path = Path(path)
    with signals_held():
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix,
                                   dir=path.parent or ".")
        os.close(fd)
        try:
            write(tmp)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM that arrive inside the block are raised again at its end, to the
    handlers of before: a KeyboardInterrupt, or a pool worker's SIGTERM death, comes once the
    file is in place, never between its temporary file and the move. In the main thread only
    (Python runs signal handlers nowhere else); a handler not set from Python is left alone."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    before = {s: signal.getsignal(s) for s in HELD_SIGNALS}
    before = {s: h for s, h in before.items() if h is not None}
    for s in before:
        signal.signal(s, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
        for signum in dict.fromkeys(caught):  # each once, in the order they came
            signal.raise_signal(signum)


def write_text_atomically(path: Path | str, text: str) -> None:
    """Write text (UTF-8) to path all at once, flushed to disk before the move."""

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())

    replace_atomically(path, write)


def write_json_atomic(path: Path | str, obj: Any) -> None:
    """Write `obj` as strict JSON to `path` all at once: a temp file in the same folder, then
    os.replace. numpy scalars and arrays, tuples, Paths and pydantic models are converted;
    non-finite floats become null. Readers never see a half-written file."""
    text = json.dumps(_jsonable(obj), indent=2, allow_nan=False) + "\n"
    write_text_atomically(path, text)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "model_dump"):
        return _jsonable(obj.model_dump(mode="json"))
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return _jsonable(obj.tolist())
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")
