"""apr_hand.atomic_file: a write replaces the file whole, a failed write changes nothing."""

from __future__ import annotations

import pytest
from apr_hand.atomic_file import atomic_write


def test_atomic_write_replaces_whole_or_not_at_all(tmp_path):
    path = tmp_path / "sub" / "doc.json"
    assert atomic_write(path, lambda tmp: tmp.write_text("old")) == path
    assert path.read_text() == "old"

    def torn(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, torn)
    assert path.read_text() == "old"
    assert [p.name for p in path.parent.iterdir()] == ["doc.json"]  # no tmp file left behind
    atomic_write(path, lambda tmp: tmp.write_text("new"))
    assert path.read_text() == "new" and len(list(path.parent.iterdir())) == 1
