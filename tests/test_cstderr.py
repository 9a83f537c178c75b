"""Catching what a C library prints on descriptor 2 (LibRaw's damage reports)."""

from __future__ import annotations

import os
import sys

import pytest

from rawnerf.rawio.cstderr import catch_c_stderr


def test_lines_with_the_prefix_are_caught_and_the_others_passed_on(capfd: pytest.CaptureFixture[str]) -> None:
    with catch_c_stderr("/data/IMG_1.RAF: ") as said:
        # What LibRaw's default data callback does: fprintf(stderr, ...) on descriptor 2.
        os.write(2, b"/data/IMG_1.RAF: Unexpected end of file\n")
        os.write(2, b"another thread's warning\n")
        os.write(2, b"/data/IMG_1.RAF: data corrupted at 1378\n")
        assert said == []  # filled when the block ends
    assert said == ["Unexpected end of file", "data corrupted at 1378"]
    err = capfd.readouterr().err
    assert err == "another thread's warning\n"


def test_an_exception_still_restores_the_descriptor_and_fills_the_list(capfd: pytest.CaptureFixture[str]) -> None:
    said: list[str] = []
    with pytest.raises(RuntimeError, match="decode failed"):
        with catch_c_stderr("f.nef: ") as said:
            os.write(2, b"f.nef: Unexpected end of file\n")
            raise RuntimeError("decode failed")
    assert said == ["Unexpected end of file"]
    print("after", file=sys.stderr)
    os.write(2, b"fd 2 is back\n")
    assert capfd.readouterr().err == "after\nfd 2 is back\n"
