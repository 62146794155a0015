"""The one reader of exported policies: ``policy.pt`` (TorchScript) and ``policy.pt2`` (torch.export).

``apr_learning.rl.export`` writes both files; ``apr_sim.serve.policy_server``,
``apr_sim.serve.piano_sim``, ``apr_learning.rl.export.load_exported`` and ``apr_learning.eval.evaluate`` read
them through this module only (it lives in apr_sim: apr_sim never imports apr_learning).

Both files are zip archives holding the exporter's JSON metadata as the extra file
``<root>/extra/metadata.json`` (``obs_dim``, ``act_dim``, ``song``, ``method``,
``residual_scale``, ``config`` = the TrainConfig, ``env_config`` = the EnvConfig it trained under,
...). ``read_metadata`` reads it with ``zipfile`` alone (no torch, no model load) and
``env_config_from_metadata`` turns it into the EnvConfig; ``load`` also loads the module:

* ``.pt2``: ``torch.export.load(path).module()``, which takes batches (B, obs_dim) only;
* any other suffix: ``torch.jit.load(path, map_location="cpu")``, in eval mode.

``PolicyArtifact.policy`` is the module as a callable that takes one observation (obs_dim,) or
a batch, whichever the format. Every failure is a ``PolicyArtifactError`` whose message names the
file and the fix.

Trust (docs/security.md): the metadata is data, read with ``zipfile`` and ``json`` only (bounded in
size); the module is a program for the torch runtime. ``load(..., sha256=HEX)`` pins the file: its
bytes are read once, hashed, and only those bytes are loaded, so a file swapped after the check
cannot slip in.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np

if TYPE_CHECKING:
    from apr_sim.env.config import EnvConfig

METADATA_FILE: Final[str] = "metadata.json"
PROGRAM_SUFFIX: Final[str] = ".pt2"
TORCHSCRIPT: Final[str] = "torchscript"
PROGRAM: Final[str] = "program"
MAX_METADATA_BYTES: Final[int] = 16 * 2**20  # real metadata is a few kB; more is a zip bomb
SHA256_HEX: Final[re.Pattern[str]] = re.compile(r"^[0-9a-f]{64}$")
EXPORT_HINT: Final[str] = (
    "export it with `python -m apr_learning.rl.export RUN_DIR` (writes policy.pt and policy.pt2)"
)


class PolicyArtifactError(RuntimeError):
    """An exported policy cannot be read (the message names the file and what to do)."""


class PolicyFileMissingError(PolicyArtifactError, FileNotFoundError):
    """The policy file does not exist."""


class PolicyDigestError(PolicyArtifactError):
    """The policy file's SHA-256 is not the pinned one (or the pin is not a SHA-256)."""


Source = Path | io.BytesIO
"""Where an archive is read from: the file, or its bytes already read (and hashed)."""


def sha256_of(data: bytes) -> str:
    """The lowercase hex SHA-256 of ``data`` (what ``sha256sum`` prints)."""
    return hashlib.sha256(data).hexdigest()


def pinned_bytes(path: Path, sha256: str) -> io.BytesIO:
    """The bytes of ``path`` if their SHA-256 is ``sha256`` (``PolicyDigestError`` otherwise)."""
    want = sha256.strip().lower()
    if not SHA256_HEX.match(want):
        raise PolicyDigestError(
            f"--sha256 {sha256!r} is not a SHA-256: give the 64 hex digits sha256sum prints"
        )
    data = path.read_bytes()
    got = sha256_of(data)
    if got != want:
        raise PolicyDigestError(
            f"{path} has SHA-256 {got}, not the pinned {want}: the file is not the policy you pinned "
            "(re-check where it came from, or pin the new file's digest)"
        )
    return io.BytesIO(data)


@dataclass(frozen=True)
class PolicyArtifact:
    """An exported policy: the loaded module, the exporter's metadata and what follows from it."""

    path: Path
    kind: str
    """``TORCHSCRIPT`` (``.pt``) or ``PROGRAM`` (``.pt2``, a torch.export program)."""
    module: Any
    """``torch.jit.ScriptModule``, or the program's ``.module()`` (batches (B, obs_dim) only)."""
    metadata: dict[str, Any]
    """The exporter's JSON metadata (``{}`` only when loaded with ``require_metadata=False``)."""
    obs_dim: int | None
    """Observation size from the metadata (None only without metadata)."""
    env_config: EnvConfig
    """The EnvConfig the policy was trained with (``env_config_from_metadata``)."""

    @property
    def policy(self) -> Callable[[Any], Any]:
        """The module as a callable taking one observation tensor (obs_dim,) or a batch (B, obs_dim)."""
        return ProgramPolicy(self.module) if self.kind == PROGRAM else self.module


class ProgramPolicy:
    """A ``torch.export`` program's module (batches only) that also takes one observation."""

    def __init__(self, module: Any) -> None:
        self.module = module

    def __call__(self, obs: Any) -> Any:
        return self.module(obs[None])[0] if obs.dim() == 1 else self.module(obs)

    def eval(self) -> ProgramPolicy:
        return self


def act(policy: Callable[[Any], Any], obs: Any) -> Any:
    """One observation (obs_dim,) through ``policy`` (a ``PolicyArtifact.policy``), gradients off:
    the output flattened to float32 numpy (the first element of a tuple/list output). TypeError when
    the output is not a tensor; the caller checks the action's size and values."""
    import torch  # noqa: PLC0415 - only where a policy runs

    with torch.inference_mode():
        out = policy(torch.as_tensor(np.asarray(obs, dtype=np.float32)))
    if isinstance(out, tuple | list):  # tolerate (action, extras) outputs
        out = out[0]
    if not isinstance(out, torch.Tensor):
        raise TypeError(f"policy returned {type(out).__name__}, expected a tensor")
    return out.detach().to(torch.float32).reshape(-1).cpu().numpy()


def artifact_kind(path: str | Path) -> str:
    """``PROGRAM`` for a ``.pt2`` file, else ``TORCHSCRIPT`` (the suffix decides, as exported)."""
    return PROGRAM if Path(path).suffix == PROGRAM_SUFFIX else TORCHSCRIPT


def existing_file(path: str | Path) -> Path:
    """``path`` (``~`` expanded) if it is a file, else ``PolicyFileMissingError``."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise PolicyFileMissingError(f"policy file {path} does not exist: {EXPORT_HINT}")
    return path


def _open_archive(path: Path, source: Source | None = None) -> zipfile.ZipFile:
    try:
        if source is not None:
            source.seek(0)
        return zipfile.ZipFile(path if source is None else source)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as exc:
        if artifact_kind(path) == PROGRAM:
            raise PolicyArtifactError(
                f"torch.export.load({path}) failed: not a zip archive ({exc}); a .pt2 file must be a "
                "torch.export program (apr_learning.rl.export writes policy.pt2 beside policy.pt)"
            ) from exc
        raise PolicyArtifactError(
            f"{path} is not a TorchScript archive (torch.jit.save writes a zip): {exc}; {EXPORT_HINT}"
        ) from exc


def _extra_entries(zf: zipfile.ZipFile) -> dict[str, str]:
    """Extra-file name → archive member (``<root>/extra/<name>``, the layout of both formats)."""
    out: dict[str, str] = {}
    for member in zf.namelist():
        parts = member.split("/")
        if len(parts) == 3 and parts[1] == "extra" and parts[2]:
            out[parts[2]] = member
    return out


def extra_file_names(path: str | Path) -> list[str]:
    """Names of the extra files stored in a policy archive (TorchScript ``_extra_files`` or
    torch.export ``extra_files``)."""
    with _open_archive(existing_file(path)) as zf:
        return list(_extra_entries(zf))


def read_metadata(path: str | Path, *, required: bool = True, source: Source | None = None) -> dict[str, Any]:
    """The exporter's JSON metadata of ``path``, read from the archive without loading the module.

    Missing metadata is an error when ``required`` (else ``{}``); metadata that is not a JSON
    object, or is bigger than ``MAX_METADATA_BYTES``, always is. ``source``: the file's bytes, when
    already read (a pinned file)."""
    path = existing_file(path)
    try:
        with _open_archive(path, source) as zf:
            member = _extra_entries(zf).get(METADATA_FILE)
            if member is not None and zf.getinfo(member).file_size > MAX_METADATA_BYTES:
                raise PolicyArtifactError(
                    f"{path}: {METADATA_FILE} declares {zf.getinfo(member).file_size} bytes (more than "
                    f"{MAX_METADATA_BYTES}): not an exporter's metadata; {EXPORT_HINT}"
                )
            text = None if member is None else zf.read(member).decode("utf-8", errors="replace")
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, RuntimeError) as exc:  # a damaged member
        raise PolicyArtifactError(f"{path}: {METADATA_FILE} is unreadable ({exc}); {EXPORT_HINT}") from exc
    if text is None or not text.strip():
        if required:
            raise PolicyArtifactError(
                f"{path} has no {METADATA_FILE} (obs_dim, env_config, ...): not written by "
                f"apr_learning.rl.export? {EXPORT_HINT}"
            )
        return {}
    try:
        meta = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise PolicyArtifactError(
            f"{path}: {METADATA_FILE} is not valid JSON ({exc}); {EXPORT_HINT}"
        ) from exc
    if not isinstance(meta, dict):
        raise PolicyArtifactError(
            f"{path}: {METADATA_FILE} holds a {type(meta).__name__}, not a JSON object; {EXPORT_HINT}"
        )
    return meta


def metadata_obs_dim(meta: dict[str, Any]) -> int | None:
    """``obs_dim`` of a metadata dict, at top level or one level down (e.g. under "config")."""
    candidates = [meta, *(v for v in meta.values() if isinstance(v, dict))]
    for d in candidates:
        value = d.get("obs_dim")
        whole = isinstance(value, int) and not isinstance(value, bool)
        if (whole or (isinstance(value, float) and value.is_integer())) and value > 0:
            return int(value)
    return None


def env_config_from_metadata(meta: dict[str, Any]) -> EnvConfig:
    """The EnvConfig a policy was trained with: the metadata's ``env_config`` (what
    ``apr_learning.rl.train`` exports), else what the trainer builds from its training ``config``
    (its ``env`` part; in older ones α = ``residual_scale``, then ``env_overrides``), else the
    defaults (very old artifacts).
    ``ValueError`` when the recorded settings are not a valid EnvConfig."""
    from apr_sim.env.config import env_config_from_dict

    env_cfg = meta.get("env_config")
    if env_cfg is not None and not isinstance(env_cfg, dict):
        raise ValueError(f"env_config is a {type(env_cfg).__name__}, not a JSON object")
    if env_cfg is None:
        train_cfg = meta.get("config") if isinstance(meta.get("config"), dict) else {}
        env_cfg = dict(train_cfg.get("env") or train_cfg.get("env_overrides") or {})  # new, then old
        alpha = meta.get("residual_scale", train_cfg.get("residual_scale"))
        if alpha is not None:
            env_cfg.setdefault("residual_scale", alpha)
    try:
        return env_config_from_dict(env_cfg)
    except TypeError as exc:  # a sub-config given a wrong type
        raise ValueError(str(exc)) from exc


def records_env_config(meta: dict[str, Any]) -> bool:
    """Whether the metadata says anything about the env (else ``env_config_from_metadata`` gives
    the defaults, which may not be what the policy was trained with)."""
    return any(meta.get(k) is not None for k in ("env_config", "config", "residual_scale"))


def _env_config(path: Path, meta: dict[str, Any]) -> EnvConfig:
    try:
        return env_config_from_metadata(meta)
    except ValueError as exc:
        raise PolicyArtifactError(
            f"{path}: its metadata's env settings are not a valid EnvConfig ({exc}); re-export it "
            "with this version's apr_learning.rl.export"
        ) from exc


def _load_module(path: Path, kind: str, source: Source | None = None) -> Any:
    import torch

    if source is not None:
        source.seek(0)
    where: Any = str(path) if source is None else source
    if kind == PROGRAM:
        try:
            return torch.export.load(where).module()
        except Exception as exc:  # torch raises several types for a bad archive
            raise PolicyArtifactError(
                f"torch.export.load({path}) failed: {exc}; a .pt2 file must be a torch.export program "
                "(apr_learning.rl.export writes policy.pt2 beside policy.pt)"
            ) from exc
    try:
        with warnings.catch_warnings():  # torch 2.13 deprecates TorchScript; still the main format here
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(where, map_location="cpu")
    except Exception as exc:  # RuntimeError or torch's own subclasses for foreign archives
        raise PolicyArtifactError(
            f"torch.jit.load({path}) failed: {exc}; the file must be a TorchScript policy "
            "(apr_learning.rl.export.export_policy), not a state_dict"
        ) from exc
    return module.eval()


def load(path: str | Path, *, require_metadata: bool = True, sha256: str | None = None) -> PolicyArtifact:
    """Load an exported policy: its module, metadata, ``obs_dim`` and training EnvConfig.

    With ``require_metadata`` (the default) the metadata and its ``obs_dim`` must be there;
    without, a bare module loads with ``metadata={}``, ``obs_dim=None`` and the default EnvConfig.
    With ``sha256`` the file must have that digest (``PolicyDigestError``), checked before torch
    sees a byte of it.
    """
    path = existing_file(path)
    kind = artifact_kind(path)
    source = pinned_bytes(path, sha256) if sha256 else None
    _open_archive(path, source).close()  # not a zip: say so before torch's own message
    module = _load_module(path, kind, source)  # before the metadata: a state_dict is named as such
    meta = read_metadata(path, required=require_metadata, source=source)
    obs_dim = metadata_obs_dim(meta)
    if obs_dim is None and require_metadata:
        raise PolicyArtifactError(f"{path}: {METADATA_FILE} has no positive integer obs_dim; {EXPORT_HINT}")
    return PolicyArtifact(path, kind, module, meta, obs_dim, _env_config(path, meta))
