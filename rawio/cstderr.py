"""What a C library writes to the process's standard error, caught around a call.

LibRaw reports damage it meets while decoding by printing to file descriptor 2 itself
(``FILE: Unexpected end of file``, ``FILE: data corrupted at 1378``: its default data
callback, which rawpy gives no way to replace), and then goes on, zero-filling what it
could not read. Left alone, such a line reaches the user's terminal beside our own
one-line error, without the program's name. :func:`catch_c_stderr` points descriptor 2
at a temporary file for the duration of a block and collects the lines that begin with
a given prefix (LibRaw's begin with the file's path), so the caller can put them in its
error; anything else written there meanwhile (another thread's warning) is written on
to the real standard error when the block ends, so nothing is lost.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
from collections.abc import Iterator
from typing import BinaryIO

#: Descriptor 2 is one per process: two threads must not swap it at once. (So decodes in threads of
#: one process take turns; ingest decodes in worker processes, and a folder develop reads ahead on
#: one thread.)
_SWAP = threading.Lock()


@contextlib.contextmanager
def catch_c_stderr(prefix: str) -> Iterator[list[str]]:
    """Catches descriptor 2 within the block. The yielded list is filled when the block
    ends, also by an exception: the caught lines that start with ``prefix``, without it."""
    caught: list[str] = []
    with _SWAP, tempfile.TemporaryFile() as sink:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        try:
            yield caught
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            caught.extend(_sort_lines(sink, prefix))


def _sort_lines(sink: BinaryIO, prefix: str) -> list[str]:
    """The lines of ``sink`` that start with ``prefix`` (stripped of it); the others go to stderr."""
    sink.seek(0)
    mine, others = [], []
    for line in sink.read().decode("utf-8", "replace").splitlines(keepends=True):
        if line.startswith(prefix):
            mine.append(line[len(prefix) :].strip())
        elif line.strip():
            others.append(line)
    if others:
        sys.stderr.write("".join(others))
        sys.stderr.flush()
    return mine
