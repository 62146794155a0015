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


def save_figure(fig, out_path: str | Path, title: str = "") -> Path:
    """Title, tight layout, write ``out_path`` (folders made) at 100 dpi, close the figure."""
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path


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
    return save_figure(fig, out_path, title)


SEED_PANELS: Final[dict[str, str]] = {
    "charts/f1_eval": "F1 (deterministic eval)",
    "charts/cpsi_eval": "cPSI (lower is better)",
    "charts/bse_eval": "BSE (lower is better)",
    "charts/fac_eval": "FAC (lower is better)",
}


def mean_std_over_seeds(
    per_seed: Sequence[tuple[np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, mean, std) over the x values every seed logged (std 0 with one seed)."""
    if not per_seed:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    common = set(np.asarray(per_seed[0][0]).tolist())
    for x, _ in per_seed[1:]:
        common &= set(np.asarray(x).tolist())
    xs = np.array(sorted(common), dtype=np.float64)
    stack = np.stack([np.interp(xs, np.asarray(x, dtype=np.float64), np.asarray(v)) for x, v in per_seed])
    std = stack.std(axis=0, ddof=1) if len(per_seed) > 1 else np.zeros(len(xs))
    return xs, stack.mean(axis=0), std


def plot_seed_curves(
    curves: Mapping[str, Sequence[Mapping[str, tuple[np.ndarray, np.ndarray]]]],
    out_path: str | Path,
    panels: Mapping[str, str] = SEED_PANELS,
    title: str = "",
    xlabel: str = "training iteration",
) -> Path:
    """One panel per tag (F1, cPSI, BSE, FAC), one line per method label: mean over seeds, the band
    ±1 std. ``curves``: label → one {tag: (iterations, values)} per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.8), squeeze=False)
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (tag, name) in zip(axes[0], panels.items(), strict=True):
        drawn = 0
        for i, (label, seeds) in enumerate(curves.items()):
            per_seed = [s[tag] for s in seeds if tag in s and len(s[tag][0])]
            x, mean, std = mean_std_over_seeds(per_seed)
            if len(x) == 0:
                continue
            color = METHOD_COLORS.get(label, palette[i % len(palette)])
            ax.plot(
                x,
                mean,
                color=color,
                label=f"{label} (n={len(per_seed)})",
                marker="." if len(x) < 30 else None,
            )
            ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
            drawn += 1
        ax.set_title(name)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
        if drawn:
            ax.legend(loc="best", fontsize="small")
        else:
            ax.text(0.5, 0.5, f"not logged: {tag}", transform=ax.transAxes, ha="center", va="center")
    return save_figure(fig, out_path, title)
