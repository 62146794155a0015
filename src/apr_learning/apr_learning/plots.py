"""Learning-curve figures (F1 and style reward against training iteration, one line per method)."""

from __future__ import annotations

from collections.abc import Mapping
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


def plot_learning_curves(
    curves: CurveSet,
    tags: Mapping[str, str],
    out_path: str | Path,
    title: str = "",
    xlabel: str = "training iteration",
) -> Path:
    """One panel per entry of ``tags`` (panel key → TensorBoard tag), one line per method label.

    A panel with no logged data says so instead of staying blank. The final-value gap between the
    first two methods with data is annotated (as in the paper's Fig. 3).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tags), figsize=(5.5 * len(tags), 4.0), squeeze=False)
    for ax, (panel, tag) in zip(axes[0], tags.items(), strict=True):
        finals = []
        for label, by_tag in curves.items():
            if tag not in by_tag or len(by_tag[tag][0]) == 0:
                continue
            steps, values = by_tag[tag]
            ax.plot(
                steps,
                values,
                label=label,
                color=METHOD_COLORS.get(label),
                marker="." if len(steps) < 30 else None,
            )
            finals.append((label, float(values[-1])))
        ax.set_title(PANEL_TITLES.get(panel, panel))
        ax.set_xlabel(xlabel)
        ax.set_ylabel(tag)
        ax.grid(alpha=0.3)
        if finals:
            ax.legend(loc="lower right")
            if len(finals) >= 2:
                gap = finals[0][1] - finals[1][1]
                ax.text(0.02, 0.95, f"final Δ = {gap:+.3f}", transform=ax.transAxes, va="top")
        else:
            ax.text(0.5, 0.5, f"no '{tag}' logged", transform=ax.transAxes, ha="center", va="center")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path
