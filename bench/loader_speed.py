"""Benchmark the song loaders on their worst inputs: the largest MIDI file and the densest one the size
limit admits (MAX_NOTES + 1 notes), each refused with a SongFormatError, against a real song's load.

tests/test_loader_fuzz.py checks that these inputs are refused (and, with a bound far above any
machine's time, that they do not hang); how long the refusal takes is measured here.
Run: python bench/loader_speed.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from apr_hand.assets import rousseau_midi_dir
from apr_sim.world.songs import SongFormatError, song_from_midi
from apr_sim.world.songs import midi as midi_mod


def worst_inputs(folder: Path) -> dict[str, Path]:
    """The two adversarial files: MAX_MIDI_BYTES of zeros behind a header, and MAX_NOTES + 1 notes."""
    big = folder / "big.mid"
    big.write_bytes(b"MThd" + bytes(midi_mod.MAX_MIDI_BYTES))
    note = b"\x00\x90\x3c\x40\x00\x80\x3c\x00"  # note on + note off, 8 bytes
    track = note * (midi_mod.MAX_NOTES + 1) + b"\x00\xff\x2f\x00"
    header = b"MThd\x00\x00\x00\x06\x00\x00\x00\x01\x01\xe0MTrk" + len(track).to_bytes(4, "big")
    dense = folder / "dense.mid"
    dense.write_bytes(header + track)
    return {"largest file (refused)": big, "densest file (refused)": dense}


def best_cpu_s(path: Path, repeat: int) -> float:
    """Best CPU time (this process's compute, not time spent waiting for a core) of one load."""
    best = float("inf")
    for _ in range(repeat):
        t = time.process_time()
        try:
            song_from_midi(path)
        except SongFormatError:
            pass
        best = min(best, time.process_time() - t)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=5, help="loads per input; the best is reported")
    args = parser.parse_args()
    real = sorted(rousseau_midi_dir().glob("*.mid"))[0]
    baseline = best_cpu_s(real, args.repeat)
    print(f"baseline: {real.name} ({real.stat().st_size} bytes): {baseline * 1e3:.1f} ms CPU")
    with tempfile.TemporaryDirectory() as tmp:
        for label, path in worst_inputs(Path(tmp)).items():
            s = best_cpu_s(path, args.repeat)
            print(
                f"{label}: {path.stat().st_size} bytes: {s * 1e3:.1f} ms CPU ({s / baseline:.1f}x baseline)"
            )


if __name__ == "__main__":
    main()
