"""Size limits on inputs, checked before anything is decoded or allocated.

A damaged header can declare any size: a flipped bit in ``ImageWidth`` turns 6000
pixels into 4 billion, and a reader that trusts it allocates tens of gigabytes
before finding out. Every reader in rawnerf checks what a file *declares* against a
:class:`Limits` first, from the header alone:

- ``max_pixels``: declared width x height of the stored image (a raw's whole
  sensor, margins included; an EXR's data window). The default, 500 Mpix, is over
  three times the largest camera sensors (about 150 Mpix, 14204x10652) and keeps a
  decode within about 1 GiB of uint16 mosaic.
- ``max_side``: either dimension; 65535 (the largest 16-bit value) is over four
  times the widest sensor. A stitched panorama can be wider: raise it then.
- ``max_file_bytes``: the file itself, checked by ``stat`` before opening; 4 GiB is
  over ten times an uncompressed 150 Mpix raw (about 300 MB).

:class:`Limits` holds them in the units of the command lines' ``--max-megapixels``,
``--max-side`` and ``--max-file-mb``; ``max_pixels`` and ``max_file_bytes`` are the
same limits in pixels and bytes.
"""

from __future__ import annotations

import dataclasses
import errno
import math
import os
import stat

from .errors import RawnerfError


@dataclasses.dataclass(frozen=True)
class Limits:
    """The largest input rawnerf opens (see the module docstring), in the units people type.

    The commands hand it to tyro as it is, so each field's docstring is the help of
    its flag (``--max-megapixels``, ``--max-side``, ``--max-file-mb``).
    """

    max_megapixels: float = 500.0
    """Refuse images declaring more pixels than this (a damaged header can declare billions), before decoding."""
    max_side: int = 65_535
    """Refuse images declaring a width or height above this, before decoding."""
    max_file_mb: float = 4096.0
    """Refuse input files larger than this many MiB, before reading them."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise RawnerfError(None, f"--{f.name.replace('_', '-')} must be positive, got {value!r}")

    @property
    def max_pixels(self) -> int:
        """Declared width x height allowed, in pixels."""
        return max(1, int(self.max_megapixels * 1e6))

    @property
    def max_file_bytes(self) -> int:
        """File size allowed, in bytes."""
        return max(1, int(self.max_file_mb * (1 << 20)))

    def check_file_size(self, path: str | os.PathLike[str], size: int) -> None:
        """Refuses a file of more than ``max_file_bytes``."""
        if size > self.max_file_bytes:
            raise RawnerfError(
                path,
                f"file size {size / (1 << 20):.4g} MiB ({size} bytes) exceeds the limit of "
                f"{self.max_file_bytes / (1 << 20):.4g} MiB (raise it with --max-file-mb)",
            )

    def check_dimensions(self, path: str | os.PathLike[str], width: int, height: int, what: str = "image") -> None:
        """Refuses declared dimensions beyond the limits (and below 2x2, which no image has)."""
        if width < 2 or height < 2:
            raise RawnerfError(path, f"declared {what} dimensions {width}x{height} are too small; the file is damaged")
        side = max(width, height) > self.max_side
        if not side and width * height <= self.max_pixels:
            return
        beyond_any_camera = max(width, height) > _DEFAULTS.max_side or width * height > _DEFAULTS.max_pixels
        advice = "absurd for any camera: the file is damaged" if beyond_any_camera else "raise the limit to open it"
        if side:
            raise RawnerfError(
                path,
                f"declared {what} dimensions {width}x{height} exceed the limit of {self.max_side} pixels per side "
                f"(--max-side); {advice}",
            )
        raise RawnerfError(
            path,
            f"declared {what} dimensions {width}x{height} ({width * height / 1e6:.4g} Mpix) exceed the limit of "
            f"{self.max_pixels / 1e6:g} Mpix (--max-megapixels); {advice}",
        )


_DEFAULTS = Limits()

_KINDS = {stat.S_IFIFO: "a named pipe (FIFO)", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
          stat.S_IFSOCK: "a socket"}  # fmt: skip


def input_file_size(path: str | os.PathLike[str], limits: Limits, what: str = "a file") -> int:
    """The size in bytes of an input file, after refusing anything that is not a readable, non-empty, regular file.

    Nothing is opened: a FIFO or a device named like a raw would block or never end.
    ``what`` names the expected input in messages, with its article ("a raw file").

    Raises:
        RawnerfError: missing, a broken link or a link loop, a folder, a FIFO, device
            or socket, empty, or larger than ``limits.max_file_bytes``.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            raise RawnerfError(path, f"broken symbolic link (it points to {os.readlink(path)!r}, which does not exist)") from None
        raise RawnerfError(path, "no such file") from None
    except PermissionError:
        raise RawnerfError(path, "permission denied (cannot read the file)") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise RawnerfError(path, "symbolic link loop (the link leads back to itself)") from None
        raise RawnerfError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise RawnerfError(path, f"is a directory, expected {what}")
    if not stat.S_ISREG(st.st_mode):
        raise RawnerfError(path, f"not a regular file: {_KINDS.get(stat.S_IFMT(st.st_mode), 'a special file')}, expected {what}")
    if st.st_size == 0:
        raise RawnerfError(path, "empty file (0 bytes)")
    limits.check_file_size(path, st.st_size)
    return st.st_size
