"""The mirror's MIDI file is rewritten off the control tick (MidiSaver) and is never torn or lost."""

from __future__ import annotations

import threading

import mido
from apr_sim.media.audio import NoteEvent
from apr_sim.media.performance_sound import MidiSaver, PerformanceSound


class Log:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def info(self, _msg: str) -> None:
        pass

    def error(self, msg: str) -> None:
        self.errors.append(msg)


def notes(n: int) -> list[NoteEvent]:
    return [NoteEvent(key=i % 88, start=0.1 * i, end=0.1 * i + 0.05) for i in range(n)]


def note_ons(path) -> int:
    return sum(m.type == "note_on" and m.velocity > 0 for m in mido.MidiFile(str(path)).play())


def test_saver_writes_the_newest_snapshot_and_close_waits_for_it(tmp_path):
    log = Log()
    saver = MidiSaver(tmp_path / "take.mid", log)
    for n in (1, 2, 3, 40):
        saver.save(notes(n))
    saver.close()
    assert note_ons(tmp_path / "take.mid") == 40  # the last snapshot, whole
    assert 1 <= saver.saves <= 4 and not log.errors
    assert not saver._thread.is_alive()


def test_a_save_does_not_block_the_caller(tmp_path, monkeypatch):
    """save() returns while the write itself is still stalled (a slow disk)."""
    import apr_sim.media.performance_sound as ps

    release, started = threading.Event(), threading.Event()
    real = ps.save_midi

    def slow_save(notes, path):
        started.set()
        assert release.wait(30), "the test never released the write"
        return real(notes, path)

    monkeypatch.setattr(ps, "save_midi", slow_save)
    saver = MidiSaver(tmp_path / "take.mid", Log())
    try:
        saver.save(notes(3))  # returns at once although the write waits
        assert started.wait(30)
        assert not (tmp_path / "take.mid").exists()
    finally:
        release.set()
        saver.close()
    assert note_ons(tmp_path / "take.mid") == 3


def test_a_failing_disk_is_logged_and_playing_goes_on(tmp_path):
    log = Log()
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    saver = MidiSaver(blocker / "take.mid", log)  # its folder is a file: every save fails
    saver.save(notes(2))
    saver.close()
    assert log.errors and "take.mid" in log.errors[0]


def test_performance_sound_flushes_through_the_saver_and_closes_with_every_note(tmp_path):
    sound = PerformanceSound(tmp_path / "take", "off", "", None, 80, Log())
    sound.events([(39, True)], 0.0)
    sound.flush(0.5, 0.0)
    sound.events([(39, False), (40, True)], 1.0)
    out = sound.close(2.0)
    assert out["notes"] == 2 and note_ons(tmp_path / "take.mid") == 2
