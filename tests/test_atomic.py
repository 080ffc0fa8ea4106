import os
import stat

import pytest

from meteornet.utils.atomic import atomic_write_text


@pytest.mark.skipif(not hasattr(os, "fchmod"), reason="POSIX file modes")
@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_respect_the_umask(tmp_path, umask, mode):
    """The temporary file is private (0600) while it is written; the result has the mode a
    plain open() gives under the user's umask."""
    old = os.umask(umask)
    try:
        p = atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == mode
    assert p.read_text() == "x" and not list(tmp_path.glob(".*.tmp"))
