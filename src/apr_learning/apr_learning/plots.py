"""Learning-curve figures (F1 and style reward against training iteration, one line per method)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Final

import numpy as np

CurveSet = Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]]  # label → tag → (steps, values)
PANEL_TITLES: Final[dict[str, str]] = {"f1": "Task performance (F1)", "style_reward": "Style reward r^S"}
# The paper's colours: APR orange, PianoMime purple.
METHOD_COLORS: Final[dict[str, str]] = {
    "Ours (APR)": "tab:orange",
    "PianoMime": "tab:purple",
    "Task only (r^G)": "tab:gray",
}


_TAG_STYLES: Final[tuple[dict, ...]] = (
    {"linestyle": "-", "linewidth": 2.0},
    {"linestyle": "--", "linewidth": 1.2, "alpha": 0.8},
    {"linestyle": ":", "linewidth": 1.2, "alpha": 0.8},
)


def _short(tag: str) -> str:
    return tag.rsplit("/", 1)[-1]


def plot_learning_curves(
    curves: CurveSet,
    tags: Mapping[str, Sequence[str]],
    out_path: str | Path,
    title: str = "",
    xlabel: str = "training iteration",
) -> Path:
    """One panel per entry of ``tags`` (panel key → TensorBoard tags), one colour per method label.

    Within a panel the first tag is drawn solid, further ones dashed/dotted (e.g. ``charts/f1_eval``
    and ``charts/f1_train``). A panel with no logged data says so instead of staying blank; the gap
    between the final values of the first two methods on the first tag is annotated (paper Fig. 3).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tags), figsize=(5.5 * len(tags), 4.0), squeeze=False)
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (panel, panel_tags) in zip(axes[0], tags.items(), strict=True):
        finals: dict[str, list[tuple[str, float]]] = {}
        drawn = 0
        for i, (label, by_tag) in enumerate(curves.items()):
            color = METHOD_COLORS.get(label, palette[i % len(palette)])
            for j, tag in enumerate(panel_tags):
                if tag not in by_tag or len(by_tag[tag][0]) == 0:
                    continue
                steps, values = by_tag[tag]
                style = _TAG_STYLES[min(j, len(_TAG_STYLES) - 1)]
                name = label if len(panel_tags) == 1 else f"{label} · {_short(tag)}"
                ax.plot(
                    steps, values, label=name, color=color, marker="." if len(steps) < 30 else None, **style
                )
                finals.setdefault(tag, []).append((label, float(values[-1])))
                drawn += 1
        ax.set_title(PANEL_TITLES.get(panel, panel))
        ax.set_xlabel(xlabel)
        ax.set_ylabel(", ".join(_short(t) for t in panel_tags))
        ax.grid(alpha=0.3)
        if drawn:
            ax.legend(loc="best", fontsize="small")
            first = next((finals[t] for t in panel_tags if len(finals.get(t, [])) >= 2), None)
            if first is not None:
                gap = first[0][1] - first[1][1]
                # In the title, not on the axes: a legend placed "best" can cover any corner.
                ax.set_title(f"{ax.get_title()}\nfinal Δ ({first[0][0]} − {first[1][0]}) = {gap:+.3f}")
        else:
            ax.text(
                0.5,
                0.5,
                "not logged: " + ", ".join(panel_tags),
                transform=ax.transAxes,
                ha="center",
                va="center",
            )
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path
