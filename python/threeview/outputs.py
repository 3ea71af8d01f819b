"""Output folders written all at once: a command builds its whole result in a temporary folder
beside the target, every file is verified (COLMAP models read back with pycolmap, PLY and
JSON parsed, PNG chunks checked against their CRCs, no empty file), ``manifest.json`` is
written last (files, sizes, SHA-256, version, inputs, settings), and one rename puts the
folder into place. A failed run leaves nothing behind; an existing non-empty target is
refused unless ``overwrite``, which replaces it whole; a lock file beside the target keeps two
runs from writing one folder.

    with OutputFolder(out, overwrite=False, command="reconstruct", inputs=paths, settings=vars(args)) as folder:
        ...                                   # refuses a non-empty target and takes the lock here
        write_json(folder.path / "reconstruction.json", payload)
        folder.expect_colmap("colmap/refined", model)
        folder.commit()                       # verify, manifest, rename; without it nothing remains
"""

from __future__ import annotations

import datetime
import errno
import fcntl
import hashlib
import json
import os
import shutil
import struct
import zlib
from pathlib import Path

from .errors import InvalidInputError, OutputError
from .export import move_into_place, parse_ply, staging_folder, staging_prefix

MANIFEST = "manifest.json"
#: Errors of the disk rather than of the run, reported as an ``OutputError`` naming the target.
WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO, errno.EFBIG)
#: fsyncs at once before the rename (they wait on the disk, not on the CPU).
SYNC_THREADS = 8


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _describe(exc: OSError) -> str:
    return os.strerror(exc.errno) if exc.errno else str(exc)


def _jsonable(value):
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else str(value)
    return str(value)


class _Lock:
    """An exclusive ``flock`` on ``path``, created if needed and removed on release. Another
    holder makes ``acquire`` fail at once (a second run waits for nothing: it says so)."""

    def __init__(self, path: Path, target: Path):
        self.path = path
        self.target = target
        self.fd: int | None = None

    def acquire(self) -> None:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise OutputError(f"another threeview run is writing {self.target} "
                                  f"(lock file {self.path}); wait for it to finish") from None
            # The holder before us may have removed the file after we opened it: lock the file
            # that is there now, or two runs would each hold a lock on a different inode.
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                self.fd = fd
                return
            os.close(fd)

    def release(self) -> None:
        if self.fd is not None:
            self.path.unlink(missing_ok=True)
            os.close(self.fd)
            self.fd = None


class OutputFolder:
    """The result of one command, made visible at ``target`` only when complete and verified.

    ``inputs``: input files recorded in the manifest with their sizes and hashes; ``settings``:
    the options of the run (anything JSON can hold; other values are written as text);
    ``progress``: an optional callable taking a one-line message (e.g. print to stderr)."""

    def __init__(self, target, *, overwrite: bool = False, command: str = "", inputs=(), settings=None, progress=None,
                 argument: str = "out"):
        self.target = Path(target).absolute()
        self.overwrite = bool(overwrite)
        self.command = command
        self.inputs = [Path(p) for p in inputs]
        self.settings = settings or {}
        self.progress = progress or (lambda message: None)
        self.argument = argument
        self.path: Path | None = None
        self._lock = _Lock(self.target.parent / f".{self.target.name}.lock", self.target)
        self._created: list[Path] = []
        self._colmap: dict[str, object] = {}
        self.files: list[Path] = []

    # -- before the work -------------------------------------------------------------------
    def __enter__(self) -> "OutputFolder":
        self.open()
        return self

    def __exit__(self, kind, exc, traceback) -> None:
        self.close()
        if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
            raise OutputError(f"cannot write the outputs to {self.target}: {_describe(exc)}; nothing was written") from None

    def open(self) -> Path:
        """Refuse an unusable target, take the lock and create the temporary folder."""
        target = self.target
        if target.exists() and not target.is_dir():
            raise InvalidInputError(f"invalid --{self.argument} {target}: exists and is not a folder", self.argument)
        self._check_target()
        missing = [p for p in [target.parent, *target.parent.parents] if not p.exists()]
        try:
            for folder in reversed(missing):
                folder.mkdir()
                self._created.append(folder)
            self._lock.acquire()
            self._check_target()  # another run may have filled it between the first check and the lock
            # Temporary folders of a run that was killed (SIGKILL, power loss): only the lock
            # holder makes them, so under the lock they are stale.
            for suffix in (".partial", ".old"):
                for stale in target.parent.glob(f"{staging_prefix(target)}{'?' * 8}{suffix}"):  # mkdtemp: 8 random characters
                    shutil.rmtree(stale, ignore_errors=True)
            self.path = staging_folder(target)
        except OSError as exc:
            self.close()
            raise InvalidInputError(f"invalid --{self.argument} {target}: cannot write there ({_describe(exc)})",
                                    self.argument) from None
        except BaseException:
            self.close()
            raise
        return self.path

    def _check_target(self) -> None:
        if self.target.is_dir() and any(self.target.iterdir()) and not self.overwrite:
            raise InvalidInputError(f"invalid --{self.argument} {self.target}: the folder exists and is not empty "
                                    "(give --overwrite to replace it whole)", self.argument)
        inside = [p for p in self.inputs if self.target == p.absolute() or self.target in p.absolute().parents]
        if inside and self.overwrite:  # replacing the folder whole would delete them
            raise InvalidInputError(f"invalid --{self.argument} {self.target}: it holds the input {inside[0]}; "
                                    "--overwrite would delete it", self.argument)

    # -- during the work -------------------------------------------------------------------
    def expect_colmap(self, relative: str, model) -> None:
        """Verify the COLMAP model folder ``relative`` against ``model`` (its cameras, images and
        points) by reading it back: pycolmap's writers do not report a failed write."""
        self._colmap[relative] = model

    # -- after the work --------------------------------------------------------------------
    def commit(self) -> list[Path]:
        """Verify every file, write the manifest, move the folder into place; returns the
        files as they are at the target."""
        if self.path is None:
            raise OutputError("the output folder is not open")
        try:
            self.progress("verifying outputs")
            entries = self._verify()
            self.progress(f"writing {MANIFEST}")
            self._write_manifest(entries)
            self._sync()
            self._move_into_place()
        except OSError as exc:
            raise OutputError(f"cannot write the outputs to {self.target}: {_describe(exc)}; nothing was written") from None
        self.path = None
        self._created = []  # kept: the target lives in them
        self.files = [self.target / e["path"] for e in entries] + [self.target / MANIFEST]
        return self.files

    def close(self) -> None:
        """Remove whatever is not committed (temporary folder, created parents) and the lock."""
        if self.path is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            self.path = None
        self._lock.release()
        for folder in reversed(self._created):
            try:
                folder.rmdir()
            except OSError:
                break
        self._created = []

    def _verify(self) -> list[dict]:
        return verify_folder(self.path, self._colmap)

    def _write_manifest(self, entries) -> None:
        from ._core import __version__  # not the package: its __init__ imports this module

        inputs = []
        for p in self.inputs:
            inputs.append({"path": str(p.absolute()), "size": p.stat().st_size, "sha256": sha256(p)} if p.is_file()
                          else {"path": str(p.absolute())})
        manifest = {
            "threeview_version": __version__, "command": self.command,
            "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "inputs": inputs, "settings": _jsonable(self.settings), "files": entries,
        }
        (self.path / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")

    def _sync(self) -> None:
        """Flush files and folders to disk before the rename makes them visible. In threads: the
        file system commits concurrent fsyncs together (the 28 outputs of a triplet: 0.02 s instead
        of 0.15 s on the bench machine's ext4)."""
        from concurrent.futures import ThreadPoolExecutor

        paths = [*self.path.rglob("*"), self.path]
        with ThreadPoolExecutor(SYNC_THREADS) as pool:
            list(pool.map(_fsync, paths))  # list(): the first error is raised here

    def _move_into_place(self) -> None:
        self.progress(f"moving the outputs into place: {self.target}")
        # Under the lock, only something other than threeview can have filled it.
        if not move_into_place(self.path, self.target, replace=self.overwrite):
            raise OutputError(f"{self.target} was filled by something else during the run; nothing was written")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.EBADF):  # folders cannot be synced everywhere
            raise
    finally:
        os.close(fd)


def verify_folder(root: Path, colmap: dict) -> list[dict]:
    """Every file of ``root`` checked (COLMAP models ``colmap[relative]`` read back and compared,
    no empty file, the formats threeview writes parsed): the manifest entries, or OutputError."""
    import pycolmap

    for relative, model in colmap.items():
        folder = root / relative
        try:
            back = pycolmap.Reconstruction(str(folder))
        except Exception as exc:  # noqa: BLE001 - any failure to read it back is a bad model
            raise OutputError(f"the COLMAP model {relative} does not read back ({exc}); nothing was written") from None
        want = (model.num_cameras(), model.num_images(), model.num_points3D(), model.compute_num_observations())
        got = (back.num_cameras(), back.num_images(), back.num_points3D(), back.compute_num_observations())
        if got != want:
            raise OutputError(f"the COLMAP model {relative} reads back incomplete (cameras, images, points, observations "
                              f"{got} instead of {want}); nothing was written")
    entries = []
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        relative = path.relative_to(root).as_posix()
        data = path.read_bytes()  # once, for the check and the hash
        if not data:
            raise OutputError(f"the output {relative} is empty; nothing was written")
        _check_contents(data, path.suffix.lower(), relative)
        entries.append({"path": relative, "size": len(data), "sha256": hashlib.sha256(data).hexdigest()})
    return entries


class StagingFolder:
    """A folder being filled by a caller that commits it itself (``threeview batch``): it
    records the COLMAP models to read back, as :class:`OutputFolder` does."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.colmap: dict = {}

    def expect_colmap(self, relative: str, model) -> None:
        self.colmap[relative] = model

    def verify(self) -> list[dict]:
        return verify_folder(self.path, self.colmap)


def _check_contents(data: bytes, suffix: str, relative: str) -> None:
    """Parse the formats threeview writes, so that a cut-short file is caught."""
    try:
        if suffix == ".json":
            json.loads(data)
        elif suffix == ".ply":
            header = data.index(b"end_header\n") + len(b"end_header\n")
            xyz, _ = parse_ply(data)
            if len(data) != header + 15 * len(xyz):
                raise ValueError(f"{len(data)} bytes for {len(xyz)} points")
        elif suffix == ".png":
            _check_png(data)
    except Exception as exc:  # noqa: BLE001 - any parse failure means the file is cut short or corrupt
        raise OutputError(f"the output {relative} is corrupt ({exc}); nothing was written") from None


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _check_png(data: bytes) -> None:
    """A PNG's structure (PNG spec, section 5): the signature, every chunk whole with a matching
    CRC, IHDR first and IEND last. That catches a cut or damaged file without decoding the
    pixels (Pillow's decoding took a third of the verification)."""
    if not data.startswith(PNG_SIGNATURE):
        raise ValueError("not a PNG")
    at, names = len(PNG_SIGNATURE), []
    while at < len(data):
        if at + 12 > len(data):
            raise ValueError(f"a chunk cut short at byte {at}")
        length, name = struct.unpack(">I4s", data[at: at + 8])
        end = at + 8 + length
        if end + 4 > len(data):
            raise ValueError(f"chunk {name!r} cut short")
        if zlib.crc32(data[at + 4: end]) != struct.unpack(">I", data[end: end + 4])[0]:
            raise ValueError(f"chunk {name!r} fails its CRC")
        names.append(name)
        at = end + 4
    if not names or names[0] != b"IHDR" or names[-1] != b"IEND":
        raise ValueError("no IHDR first or no IEND last")
