"""Record files that stay readable when a write fails (a full disk, a file-size limit).

A record is read after its run however the run ended (rig.record.reader), so each file a
write can fail on is left in a shape its reader accepts, never cut in the middle of a row:

- `LineFile` (plant.csv, controller.csv, events.jsonl): whole lines. When a write fails the
  file is closed and cut back to its last newline, and the failure is raised as a RecordError
  that names the file and the system's reason; later writes raise the same error.
- `cut_bus_log`: a bus log cut back to its last whole BLF object (python-can's BLFWriter writes
  a container in several writes and its header only when it stops, so a failed write leaves
  half a container that BLFReader cannot parse) or its last whole ASC line.
- `replace_file` (summary.json, report.png): written under a temporary name and renamed, so a
  failed write leaves the previous version, or none, but never half a file.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

from can.io.blf import FILE_HEADER_SIZE, FILE_HEADER_STRUCT, OBJ_HEADER_BASE_STRUCT

from rig.errors import RecordError

_TAIL_CHUNK = 1 << 16  # bytes read at a time, backwards, to find a file's last newline
_BLF_FILE_SIZE_FIELD = 10  # index of the file size in FILE_HEADER_STRUCT's fields


def write_error(path: Path, e: OSError) -> RecordError:
    """The one-line message a failed write gives: the file and the system's reason (e.g. "No
    space left on device"), which is what a user needs to act on."""
    return RecordError(f"{path} could not be written: {e.strerror or e}")


class LineFile:
    """A file written in whole lines, which a failed write leaves ending on a whole line."""

    def __init__(self, path: Path, header: str | None = None) -> None:
        self.path = Path(path)
        self.error: RecordError | None = None
        try:
            self._file = open(self.path, "wb")
        except OSError as e:
            raise write_error(self.path, e) from None
        if header is not None:
            self.write(header.encode(), flush=True)

    def write(self, data: bytes | memoryview, flush: bool = False) -> None:
        """Append `data`, which ends with a newline; `flush` hands it to the system now."""
        if self.error is not None:
            raise self.error
        try:
            self._file.write(data)
            if flush:
                self._file.flush()
        except OSError as e:
            self._fail(e)

    def close(self) -> None:
        if self._file.closed:
            return
        try:
            self._file.close()  # writes what is buffered
        except OSError as e:
            self._fail(e)

    def _fail(self, e: OSError) -> NoReturn:
        self.error = write_error(self.path, e)
        with contextlib.suppress(OSError):
            self._file.close()  # the buffer may reach the disk now, whole or in part: cut after it
        cut_to_last_line(self.path)
        raise self.error from e


def cut_to_last_line(path: Path) -> None:
    """Truncate `path` just after its last newline (to nothing if it has none). Truncating
    needs no free space, so it works on the full disk that cut the line short."""
    with open(path, "r+b") as f:
        end = f.seek(0, os.SEEK_END)
        while end > 0:
            start = max(0, end - _TAIL_CHUNK)
            f.seek(start)
            newline = f.read(end - start).rfind(b"\n")
            if newline >= 0:
                end = start + newline + 1
                break
            end = start
        f.truncate(end)


def cut_blf(path: Path) -> None:
    """Truncate a BLF after its last whole object and, where the system lets it, write that size
    into its header (python-can's BLFReader reads to the end of the file without it).

    The header's object count and start and stop times are left as the writer left them: the
    reader does not need them, and the rig's timestamps are run times, which a BLF header
    stores as zero anyway."""
    with open(path, "r+b", buffering=0) as f:
        size = f.seek(0, os.SEEK_END)
        f.seek(0)
        header = f.read(FILE_HEADER_SIZE)
        if len(header) < FILE_HEADER_SIZE:
            return  # no whole header: nothing a reader could use to cut back to
        end = FILE_HEADER_SIZE
        while end + OBJ_HEADER_BASE_STRUCT.size <= size:
            f.seek(end)
            signature, _, _, obj_size, _ = OBJ_HEADER_BASE_STRUCT.unpack(f.read(OBJ_HEADER_BASE_STRUCT.size))
            following = end + obj_size + obj_size % 4  # the writer pads each object to 4 bytes
            if signature != b"LOBJ" or obj_size < OBJ_HEADER_BASE_STRUCT.size or following > size:
                break
            end = following
        f.truncate(end)
        fields = list(FILE_HEADER_STRUCT.unpack_from(header))
        fields[_BLF_FILE_SIZE_FIELD] = end
        f.seek(0)
        with contextlib.suppress(OSError):  # a file-size limit refuses even this rewrite in place
            f.write(FILE_HEADER_STRUCT.pack(*fields))


CUT_BUS_LOG: dict[str, Callable[[Path], None]] = {"blf": cut_blf, "asc": cut_to_last_line}
"""How a bus log whose write failed is cut back to what its reader parses, by format (an MF4
log is left as asammdf leaves it: its blocks are written when the writer stops)."""


def cut_bus_log(path: Path) -> None:
    cut = CUT_BUS_LOG.get(path.suffix.lstrip("."))
    if cut is not None:
        cut(path)


def replace_file(path: Path, write: Callable[[Path], None]) -> None:
    """`write(temporary path)`, then rename it to `path`. A failed write removes the temporary
    file, leaves `path` as it was and raises a RecordError naming `path`."""
    partial = path.with_name(f"{path.name}.partial")
    try:
        write(partial)
        os.replace(partial, path)
    except BaseException as e:
        partial.unlink(missing_ok=True)
        if isinstance(e, OSError):
            raise write_error(path, e) from e
        raise
