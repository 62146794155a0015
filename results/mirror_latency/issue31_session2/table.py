"""The table of results/mirror_latency/issue31_session2/README.md from the runs' JSON lines.

python results/mirror_latency/issue31_session2/table.py
"""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).parent


def main() -> None:
    head = "| run | key event p95 | drawn p95 | real-time factor | machine busy / stolen (cores of 2) |"
    print(head + " all goals |")
    print("|---|---|---|---|---|---|")
    for f in sorted(HERE.glob("*.txt")):
        d = json.loads(f.read_text().strip().splitlines()[-1])
        drawn = d.get("drawn_ms_p95")
        ok = d["latency_ms_p95"] <= 30 and (drawn is None or drawn <= 50) and d["real_time_factor"] >= 0.999
        m = d["machine_cores"]
        drawn_text = "–" if drawn is None else f"{drawn:.1f} ms"
        print(
            f"| {f.stem} | {d['latency_ms_p95']:.1f} ms | {drawn_text} | {d['real_time_factor']:.3f} | "
            f"{m['busy']:.2f} / {m['steal']:.2f} | {'yes' if ok else 'no'} |"
        )


if __name__ == "__main__":
    main()
