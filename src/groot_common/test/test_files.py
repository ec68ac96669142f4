"""atomic_path: all or nothing under the final name, with the mode a plain open() gives."""

import os
import stat

import pytest

from groot_common.files import atomic_path


def test_the_file_appears_whole_with_the_umask_s_mode(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_path(tmp_path / "sub" / "out.bin") as temporary:
            temporary.write_bytes(b"x" * 10)
            assert not (tmp_path / "sub" / "out.bin").exists()   # nothing under the final name until done
        plain = tmp_path / "plain"
        plain.write_bytes(b"")
    finally:
        os.umask(old)
    out = tmp_path / "sub" / "out.bin"
    assert out.read_bytes() == b"x" * 10
    assert stat.S_IMODE(out.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o644
    assert [p.name for p in out.parent.iterdir()] == ["out.bin"]


def test_an_error_leaves_neither_the_file_nor_its_temporary(tmp_path):
    (tmp_path / "kept").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(tmp_path / "kept") as temporary:
            temporary.write_text("half")
            raise KeyboardInterrupt
    assert (tmp_path / "kept").read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["kept"]
