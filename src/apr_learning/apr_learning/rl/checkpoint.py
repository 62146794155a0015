"""Atomic, crash-safe checkpoints (tmp + fsync + os.replace) of the whole training state, read as data.

Why ``torch.load(weights_only=True)`` and not safetensors + JSON: a checkpoint is one nested dict of
tensors (weights, Adam moments, the replay rows, generator states) and plain values (config, ints,
floats, RNG tuples). torch's restricted unpickler reads exactly that, in the format the current
release already writes, and builds nothing but tensors, containers and primitives; it refuses every
other global *before* calling it. So nothing in a file from elsewhere runs on ``--resume`` or
``rl.export``. On top of torch's defaults the only globals allowed are numpy's array reconstructors
and its uint32 dtype (``ALLOWED_GLOBALS``), for the numpy RNG key (a uint32 array) that checkpoints
written before this change hold; the loaded object is then walked and any leaf outside
``plain_leaf`` refused.
``save_checkpoint`` runs the same walk before writing, so the trainer cannot write a file its own
loader would refuse.
"""

from __future__ import annotations

import pickle
import random
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch
from apr_hand.atomic_file import atomic_write

CHECKPOINT_DIR = "checkpoints"
LATEST = "latest.pt"
BEST = "best.pt"
_NUMBERED = re.compile(r"^iter_(\d+)\.pt$")
# What a trainer checkpoint must hold for resume / export (key -> the types its value may have).
TRAINING_KEYS: Final[dict[str, tuple[type, ...]]] = {
    "iteration": (int,),
    "config": (dict,),
    "obs_dim": (int,),
    "act_dim": (int,),
    "agent": (dict,),
    "optimizer": (dict,),
    "sample_generator": (torch.Tensor,),
    "rng": (dict,),
    "best_f1": (int, float),
}
# What rl.export reads (a policy needs no optimiser, replay or RNG state).
EXPORT_KEYS: Final[tuple[str, ...]] = ("iteration", "config", "obs_dim", "act_dim", "agent")
_PLAIN_SCALARS: Final[tuple[type, ...]] = (bool, int, float, str, bytes, type(None), torch.Tensor)
_MAX_DEPTH: Final[int] = 32


def _numpy_globals() -> list[Any]:
    """numpy's array reconstructors and uint32 dtype: all an old numpy RNG key needs (the module
    path differs between numpy 1 and 2); arrays of any other dtype stay refused."""
    core = getattr(np, "_core", None) or np.core
    return [core.multiarray._reconstruct, np.ndarray, np.dtype, type(np.dtype(np.uint32))]


ALLOWED_GLOBALS: Final[list[Any]] = _numpy_globals()


class CheckpointError(RuntimeError):
    """A checkpoint is missing or unreadable."""


class UnsafeCheckpointError(CheckpointError):
    """A checkpoint needs a Python object that is not plain data (it could run code): refused."""


def _unsafe_globals(path: Path) -> list[str]:
    """The pickle globals of ``path`` outside torch's weights-only set and ours (best effort)."""
    try:
        with torch.serialization.safe_globals(ALLOWED_GLOBALS):
            return sorted(torch.serialization.get_unsafe_globals_in_checkpoint(str(path)))
    except Exception:  # noqa: BLE001 - only used to name the culprit in an error message
        return []


def _refusal(path: Path, exc: Exception) -> UnsafeCheckpointError:
    """The error for a file torch's weights-only unpickler refused, naming the offending type."""
    names = _unsafe_globals(path)
    if not names:
        found = re.search(r"(?:GLOBAL|but got <class)\s+'?([\w.]+)", str(exc))
        names = [found.group(1)] if found else ["an object torch's weights-only loader does not build"]
    return UnsafeCheckpointError(
        f"checkpoint {path} is refused: it needs {', '.join(names)}, which is not plain data (tensors, "
        "numbers, strings, lists, dicts) and could run code when loaded. Checkpoints written by "
        "apr_learning never need it: do not use a file from a source you do not trust; delete it to "
        "fall back to an older checkpoint"
    )


def plain_leaf(value: Any) -> bool:
    """Whether a leaf of a checkpoint is data: a tensor, a primitive, or a numeric numpy array."""
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "biuf"
    return isinstance(value, _PLAIN_SCALARS)


def _leaves(obj: Any, where: str = "", depth: int = 0) -> Iterator[tuple[str, Any]]:
    """(path, value) of every non-container value of a nested dict / list / tuple."""
    if depth > _MAX_DEPTH:
        yield where, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, str | int):
                yield f"{where}/<key>", k
            yield from _leaves(v, f"{where}/{k}", depth + 1)
    elif isinstance(obj, list | tuple):  # torch.Size too: a tuple of ints
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{where}/{i}", depth + 1)
    else:
        yield where, obj


def check_plain(obj: Any, what: str) -> None:
    """``UnsafeCheckpointError`` naming the first value of ``obj`` that is not plain data."""
    for where, value in _leaves(obj):
        if not plain_leaf(value):
            kind = type(value)
            detail = f" of dtype {value.dtype}" if isinstance(value, np.ndarray) else ""
            raise UnsafeCheckpointError(
                f"{what}: {where or '/'} is a {kind.__module__}.{kind.__qualname__}{detail}, not plain data "
                "(checkpoints hold only tensors, numbers, strings, lists, dicts)"
            )


def atomic_torch_save(obj: Any, path: str | Path) -> Path:
    """torch.save to ``path`` so a crash at any instant leaves either the old or the new file
    (``apr_hand.atomic_file.atomic_write``: tmp file, fsync, rename, folder fsync)."""
    return atomic_write(path, lambda tmp: torch.save(obj, tmp))


def numpy_rng_state() -> dict[str, Any]:
    """numpy's global MT19937 state as plain data (its key as an int64 tensor, not an ndarray)."""
    name, key, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002
    return {
        "bit_generator": str(name),
        "key": torch.from_numpy(key.astype(np.int64)),
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached_gaussian": float(gauss),
    }


def set_numpy_rng_state(state: Any) -> None:
    """Inverse of numpy_rng_state(); also takes the tuple older checkpoints stored."""
    if isinstance(state, dict):
        key = np.asarray(state["key"], dtype=np.int64).astype(np.uint32)
        state = (state["bit_generator"], key, state["pos"], state["has_gauss"], state["cached_gaussian"])
    np.random.set_state(state)  # noqa: NPY002 - third-party code may use it


def rng_state() -> dict[str, Any]:
    """Python, numpy and torch (CPU and CUDA) generator states, all plain data."""
    state = {
        "python": random.getstate(),
        "numpy": numpy_rng_state(),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of rng_state()."""
    random.setstate(state["python"])
    set_numpy_rng_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(run_dir: str | Path, state: dict[str, Any], *, best: bool = False, keep: int = 2) -> Path:
    """Write ``checkpoints/latest.pt`` and ``iter_<k>.pt`` (and ``best.pt``), pruning old numbered ones.

    ``state`` must hold ``iteration`` (the number of completed iterations) and only plain data
    (``check_plain``): what cannot be loaded back safely is never written.
    """
    check_plain(state, "checkpoint state")
    ckpt_dir = Path(run_dir) / CHECKPOINT_DIR
    it = int(state["iteration"])
    numbered = atomic_torch_save(state, ckpt_dir / f"iter_{it:06d}.pt")
    # latest/best are hard-link-free copies written atomically too (a link would share the inode)
    atomic_torch_save(state, ckpt_dir / LATEST)
    if best:
        atomic_torch_save(state, ckpt_dir / BEST)
    olds = sorted(p for p in ckpt_dir.iterdir() if _NUMBERED.match(p.name))
    for p in olds[: max(0, len(olds) - keep)]:
        p.unlink(missing_ok=True)
    return numbered


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint dict as data (``torch.load(weights_only=True)``, see the module docstring).

    A file needing any other Python object raises ``UnsafeCheckpointError`` naming it (nothing of it
    is built); a truncated or foreign file raises ``CheckpointError``.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found")
    try:
        with torch.serialization.safe_globals(ALLOWED_GLOBALS):
            state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:  # the restricted unpickler refused a global
        if "weights only" in str(exc).lower() or "unsupported" in str(exc).lower():
            raise _refusal(path, exc) from None
        raise CheckpointError(f"checkpoint {path} is unreadable ({exc}); delete it to fall back") from exc
    except Exception as exc:  # torch raises several types on a corrupt zip
        raise CheckpointError(f"checkpoint {path} is unreadable ({exc}); delete it to fall back") from exc
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path} holds a {type(state).__name__}, not a checkpoint dict")
    check_plain(state, f"checkpoint {path}")
    return state


def check_training_state(
    state: dict[str, Any], path: str | Path, keys: tuple[str, ...] = tuple(TRAINING_KEYS)
) -> dict[str, Any]:
    """``state`` if it has ``keys`` (default: all resume reads) with the right types; else CheckpointError."""
    for key in keys:
        types = TRAINING_KEYS[key]
        if key not in state:
            raise CheckpointError(
                f"checkpoint {path} has no {key!r}: not a training checkpoint of apr_learning.rl.train"
            )
        value = state[key]
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise CheckpointError(
                f"checkpoint {path}: {key!r} is a {type(value).__name__}, expected "
                f"{' or '.join(t.__name__ for t in types)}"
            )
    return state


def load_training_checkpoint(
    path: str | Path, keys: tuple[str, ...] = tuple(TRAINING_KEYS)
) -> dict[str, Any]:
    """A trainer checkpoint, loaded as data and checked to hold ``keys`` (default: what resume needs)."""
    return check_training_state(load_checkpoint(path), path, keys)


def find_resume_checkpoint(run_dir: str | Path) -> Path | None:
    """The readable checkpoint of a run with the most completed iterations (None if none).

    latest.pt is written after iter_<k>.pt, so a kill between the two leaves the numbered file
    ahead: compare iterations instead of trusting the name. A torn file is skipped (a crash leaves
    one); a refused one (``UnsafeCheckpointError``) stops the search: it was planted, not torn.
    """
    ckpt_dir = Path(run_dir) / CHECKPOINT_DIR
    if not ckpt_dir.is_dir():
        return None
    best: tuple[int, Path] | None = None
    for p in [ckpt_dir / LATEST, *sorted(p for p in ckpt_dir.iterdir() if _NUMBERED.match(p.name))]:
        if not p.is_file():
            continue
        try:
            it = int(load_checkpoint(p)["iteration"])
        except UnsafeCheckpointError:
            raise
        except (CheckpointError, KeyError, TypeError, ValueError):
            continue
        if best is None or it > best[0]:
            best = (it, p)
    return None if best is None else best[1]
