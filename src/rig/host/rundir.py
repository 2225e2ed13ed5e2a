"""Run folders: named safely, claimed atomically, never overwritten unless asked.

A run folder holds one run's evidence (summary, recording, report). Writing a second run into
it would leave the first run's files beside the second's (a `summary.json` saying "completed"
next to the cycles of a run that was SIGKILLed), so:

* an explicit folder (`--out`) that exists and is not empty is refused unless the operator says
  `--overwrite`; then the files a run folder owns (`RUN_FILES`) are removed first, and nothing
  else in it is touched;
* a default folder (`runs/<time>-<experiment>-<controller>`) is made of a sanitised name (an
  experiment name may hold anything: slashes, `..`, NUL, 300 characters) that cannot leave
  `runs/`, and is claimed with an exclusive `mkdir`, so two runs started in the same second
  get two folders (`-2`, `-3`, ... appended).

Every refusal is a `RunDirError` (one line, exit 2), raised before the bus is opened.

`RunFolder` names the files inside a run folder (summary.json, config.json, the recorder's
cycles.npy / frames.log / recording.json, traceback.txt, ...) and writes the host's JSON
files atomically, with space reserved for them on a full disk.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from datetime import datetime
from pathlib import Path
from typing import Any

from rig.errors import RigError
from rig.protocol.files import read_regular
from rig.record import recorder as _recorder

RUNS_ROOT = Path("runs")


class RunFolder:
    """One run folder's files by role, and the host's atomic writes into it.

    Every module that reads or writes a run's files names them here (the recorder, whose
    process must not import the host, keeps its own names in rig.record.recorder; they are
    re-read from there), so a file is renamed in one place and `--overwrite` removes exactly
    what a run writes.
    """

    SUMMARY = "summary.json"
    CONFIG = "config.json"
    TRACEBACK = "traceback.txt"
    # Space kept free for summary.json and config.json: released, and the files written into
    # it, when the disk is full at the end of the run.
    RESERVE = ".summary.reserve"
    RESERVE_BYTES = 64 * 1024
    CYCLES = _recorder.CYCLES_FILE
    FRAMES_LOG = _recorder.FRAMES_LOG
    FRAMES_BLF = _recorder.FRAMES_BLF
    RECORDING = _recorder.RECORDING_JSON
    RECORDER_RESERVE = _recorder.RESERVE_FILE
    MOVE = "move.json"  # rig bench goto / center
    REPORT = "report.md"  # rig report, with its plots
    PLOTS = ("tracking.png", "error.png", "control.png", "disturbance.png", "step.png",
             "timing.png")

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    @property
    def summary(self) -> Path:
        return self.path / self.SUMMARY

    @property
    def config(self) -> Path:
        return self.path / self.CONFIG

    @property
    def traceback(self) -> Path:
        return self.path / self.TRACEBACK

    @property
    def recording(self) -> Path:
        return self.path / self.RECORDING

    @property
    def cycles(self) -> Path:
        return self.path / self.CYCLES

    @property
    def frames_log(self) -> Path:
        return self.path / self.FRAMES_LOG

    @property
    def move(self) -> Path:
        return self.path / self.MOVE

    @property
    def report(self) -> Path:
        return self.path / self.REPORT

    def has_recording(self) -> bool:
        """Whether the recorder left anything (cycles or the raw frame log)."""
        return self.cycles.exists() or self.frames_log.exists()

    def read_json(self, name: str) -> dict[str, Any]:
        """The JSON object `name` of the folder (see read_json_object)."""
        return read_json_object(self.path / name)

    def reserve_space(self) -> None:
        """Hold RESERVE_BYTES in the folder, released for the summary on a full disk."""
        with contextlib.suppress(OSError):  # already full: the summary is still returned
            (self.path / self.RESERVE).write_bytes(bytes(self.RESERVE_BYTES))

    def release_space(self) -> None:
        (self.path / self.RESERVE).unlink(missing_ok=True)

    def write_json(self, name: str, doc: Any) -> OSError | None:
        """Write `doc` as `name` atomically (a .tmp file, then rename); on a full disk release
        the reserve and try once more. Returns the error that the second try did not cure."""
        path = self.path / name
        text = json.dumps(doc, indent=2, default=str) + "\n"
        error = _write_atomic(path, text)
        reserve = self.path / self.RESERVE
        if error is not None and reserve.exists():
            reserve.unlink()  # a full disk: write into the space kept for this
            error = _write_atomic(path, text)
        return error


# rig's JSON files are a few kB; one far larger was not written by rig.
MAX_JSON_BYTES = 16 * 1024 * 1024


class RunFileError(RigError, ValueError):
    """A run folder's JSON file is not one rig writes (a FIFO or device, not UTF-8, not JSON,
    not an object). A ValueError too: the readers that degrade on a file cut short still do."""


def read_json_object(path: Path) -> dict[str, Any]:
    """The JSON object in the file at `path`. FileNotFoundError when there is no file; any other
    reason it is not an object rig wrote is a RunFileError naming the file, on one line.

    A run folder is input too (`rig report`, `export`, `identify --from-run` take any folder):
    a FIFO named summary.json blocked them, invalid UTF-8 or a JSON list was an internal error.
    """
    try:
        data = read_regular(path, MAX_JSON_BYTES)
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as exc:
        raise RunFileError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}"
                           ) from None
    if len(data) > MAX_JSON_BYTES:
        raise RunFileError(f"{path}: larger than {MAX_JSON_BYTES // 2**20} MB: not rig's JSON")
    try:
        doc = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise RunFileError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except ValueError as exc:
        raise RunFileError(f"{path}: not JSON: {' '.join(str(exc).split())}") from None
    if not isinstance(doc, dict):
        raise RunFileError(f"{path}: not a JSON object (a {type(doc).__name__})")
    return doc


def _write_atomic(path: Path, text: str) -> OSError | None:
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        return exc
    return None


def _tmp(name: str) -> str:
    return str(Path(name).with_suffix(".tmp"))


# The files a run writes into its folder (host, recorder, report, bench move, the CLI's saved
# traceback). `--overwrite` removes these and only these.
RUN_FILES = (
    RunFolder.SUMMARY, _tmp(RunFolder.SUMMARY), RunFolder.CONFIG, _tmp(RunFolder.CONFIG),
    RunFolder.RESERVE, RunFolder.CYCLES, RunFolder.FRAMES_LOG, RunFolder.FRAMES_BLF,
    RunFolder.RECORDING, _tmp(RunFolder.RECORDING), RunFolder.RECORDER_RESERVE,
    RunFolder.MOVE, RunFolder.REPORT, *RunFolder.PLOTS, RunFolder.TRACEBACK,
)
# What `rig compare` writes beside its runs/ folder of run folders.
COMPARE_FILES = ("compare.json", "compare.md", "margins-cache.json", RunFolder.TRACEBACK)
NAME_MAX = 80  # characters of the experiment/controller part of a default folder name
_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")
# The run folder this process last prepared: where the CLI saves a traceback it did not expect.
ACTIVE: Path | None = None


class RunDirError(RigError):
    """The run folder cannot be used: not a folder, not empty, not creatable or writable."""


def safe_name(text: str, limit: int = NAME_MAX) -> str:
    """`text` as one path component: letters, digits and `._+-` only, no leading dot, at most
    `limit` characters; anything else (slashes, spaces, NUL, control characters) becomes `_`."""
    name = _UNSAFE.sub("_", text).lstrip(".")[:limit].strip("_")
    return name or "run"


def default_run_dir(*parts: str, root: Path = RUNS_ROOT) -> Path:
    """`root/<time>-<part>-<part>...`, each part sanitised (the folder is not created here)."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return root / safe_name("-".join([stamp, *parts]))


def claim_default(candidate: Path) -> Path:
    """Create `candidate` (or `candidate-2`, `-3`, ... when taken) exclusively; return it."""
    global ACTIVE
    _make_parent(candidate)
    for n in range(1, 10_000):
        path = candidate if n == 1 else candidate.with_name(f"{candidate.name}-{n}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            raise RunDirError(f"{path}: cannot create the run folder: "
                              f"{exc.strerror or exc}") from None
        ACTIVE = path
        return path
    raise RunDirError(f"{candidate}: 10000 run folders of this name already exist")


def prepare(path: Path, overwrite: bool, owned: tuple[str, ...] = RUN_FILES) -> Path:
    """Make `path` ready for a run: created, empty of run files, writable; refuse otherwise."""
    global ACTIVE
    try:
        _prepare(path, overwrite, owned)
    except OSError as exc:  # a name too long, a loop of links, a vanished parent, ...
        raise RunDirError(f"--out {path}: {exc.strerror or exc}") from None
    ACTIVE = path
    return path


def check(path: Path, overwrite: bool) -> None:
    """Refuse `path` now if `prepare` would (nothing is created or removed): a caller that
    opens a bus before preparing the folder checks it first."""
    try:
        if path.exists() and not path.is_dir():
            raise RunDirError(f"--out {path}: exists and is not a folder")
        if path.is_dir() and not overwrite and not _is_empty(path):
            raise RunDirError(f"--out {path}: not empty (a previous run?); choose another "
                              "folder or pass --overwrite")
        parent = next((p for p in path.parents if p.exists()), Path("."))
        if not parent.is_dir():
            raise RunDirError(f"--out {path}: {parent} is not a folder")
    except OSError as exc:
        raise RunDirError(f"--out {path}: {exc.strerror or exc}") from None


def _prepare(path: Path, overwrite: bool, owned: tuple[str, ...]) -> None:
    if path.is_symlink() and not path.exists():
        raise RunDirError(f"--out {path}: a dangling symbolic link")
    if path.exists() and not path.is_dir():
        raise RunDirError(f"--out {path}: exists and is not a folder")
    if not path.is_dir():
        _make_parent(path)
        try:
            path.mkdir()
        except FileExistsError:
            _prepare(path, overwrite, owned)  # created meanwhile: check it again
            return
        except OSError as exc:
            raise RunDirError(f"--out {path}: cannot create: {exc.strerror or exc}") from None
    elif not _is_empty(path):
        if not overwrite:
            raise RunDirError(f"--out {path}: not empty (a previous run?); choose another "
                              "folder or pass --overwrite")
        clear(path, owned)
    if not os.access(path, os.W_OK | os.X_OK):
        raise RunDirError(f"--out {path}: not writable")


def clear(path: Path, owned: tuple[str, ...] = RUN_FILES) -> None:
    """Remove the files of `owned` from `path` (the run's own; anything else stays)."""
    for name in owned:
        target = path / name
        try:
            if target.is_file() or target.is_symlink():
                target.unlink()
        except OSError as exc:
            raise RunDirError(f"--overwrite: cannot remove {target}: "
                              f"{exc.strerror or exc}") from None


def _is_empty(path: Path) -> bool:
    with os.scandir(path) as entries:
        return next(entries, None) is None


def _make_parent(path: Path) -> None:
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise RunDirError(f"--out {path}: {parent} is not a folder")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"--out {path}: cannot create {parent}: "
                          f"{exc.strerror or exc}") from None
