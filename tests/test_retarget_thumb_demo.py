"""The thumb demo renders (MuJoCo offscreen) and its human/Shadow tip motions agree."""

from __future__ import annotations

from pathlib import Path

from apr_retarget.thumb_demo import MOTIONS, write_demo


def test_thumb_demo_writes_pngs_and_motions_agree(tmp_path: Path) -> None:
    cosines = write_demo(tmp_path, size=96)
    assert set(cosines) == set(MOTIONS)
    assert min(cosines.values()) > 0.9, cosines
    for name in ["thumb_joint_curves.png"] + [f"thumb_{m}.png" for m in MOTIONS]:
        png = tmp_path / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5_000
