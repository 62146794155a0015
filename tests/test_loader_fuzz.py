"""Fuzzed loaders: every input a clear, typed error or a correct result; never a crash, hang or blow-up.

Seeded corpora of mutated real files (the Rousseau MIDIs of the robopianist wheel, PianoMime's
Stan_1 from ../shared, reference sets and policies written by the real writers), crafted edge
cases, and hypothesis with a fixed ``max_examples`` (derandomised: the same cases on every run).
The case counts are reported in docs/security.md; ``CASES`` below is where they come from.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import mido
import numpy as np
import pytest
import yaml
from apr_hand.assets import rousseau_midi_dir
from apr_hand.features import FEATURE_VERSION
from apr_hand.spec import TRANSITION_DIM
from apr_learning.dataset import build as dataset_build
from apr_learning.dataset.build import Dataset, ReferenceDatasetError, load_reference, save_dataset
from apr_learning.rl.config import (
    ConfigError,
    TrainConfig,
    config_from_values,
    load_config,
    make_config,
    read_config_file,
)
from apr_learning.rl.config_tree import flatten
from apr_learning.rl.train_cli import parse_set
from apr_sim.world.piano_geometry import NUM_KEYS
from apr_sim.world.songs import Song, SongFormatError, goal_roll, song_from_midi, song_from_pianomime
from apr_sim.world.songs import midi as midi_mod
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

# One place for the number of cases per loader (docs/security.md quotes these).
CASES = {
    "midi_mutated": 360,  # 120 per seed file: truncations, bit flips, byte insert/delete/dup
    "midi_random": 150,  # hypothesis: random bytes with and without a valid MThd header
    "pianomime_mutated": 60,  # truncations and bit flips of Stan_1's real action lists
    "pianomime_arrays": 120,  # hypothesis: shapes, dtypes, NaN/Inf, key rows
    "reference_mutated": 60,  # truncations and bit flips of a real reference .npz
    "reference_arrays": 120,  # hypothesis: dims, dtypes, NaN/Inf, metadata
    "config_yaml": 150,  # hypothesis: --config documents (keys, values, types)
    "config_set": 150,  # hypothesis: --set KEY=VALUE items
    "artifact_mutated": 80,  # truncations and bit flips of a real exported policy.pt and policy.pt2
    "artifact_crafted": 15,  # wrong kinds (state_dict, planted pickle, MIDI, npz, ...), metadata faults
}
HYPOTHESIS = dict(deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
SLOW_S = 120.0  # a hang, not a speed: far above a slow, busy machine (bench/loader_speed.py times these)


def timed(fn, *args, **kwargs):
    """fn(*args) and the seconds it took; asserts it stayed under SLOW_S."""
    t0 = time.perf_counter()
    try:
        return fn(*args, **kwargs)
    finally:
        took = time.perf_counter() - t0
        assert took < SLOW_S, f"{getattr(fn, '__name__', fn)} took {took:.1f} s"


def mutations(data: bytes, n: int, seed: int) -> list[bytes]:
    """``n`` seeded variants of ``data``: truncations, bit flips, inserted / deleted / duplicated spans."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        b = bytearray(data)
        op = k % 5
        if op == 0:
            b = b[: int(rng.integers(0, len(b)))]
        elif op == 1:
            for i in rng.integers(0, len(b), int(rng.integers(1, 12))):
                b[i] ^= 1 << int(rng.integers(8))
        elif op == 2:
            i = int(rng.integers(0, len(b)))
            b[i:i] = rng.bytes(int(rng.integers(1, 16)))
        elif op == 3:
            i = int(rng.integers(0, len(b)))
            del b[i : i + int(rng.integers(1, 32))]
        else:
            i, j = sorted(int(x) for x in rng.integers(0, len(b), 2))
            b[j:j] = b[i : i + 64]
            b[int(rng.integers(0, len(b)))] = int(rng.integers(256))
        out.append(bytes(b))
    return out


# ============================================================== MIDI
def check_song(song: Song) -> None:
    """What a loaded song must satisfy for the env: keys on the piano, finite ordered times, bounded."""
    assert song.notes, "a loaded song has notes"
    for n in song.notes:
        assert 0 <= n.key < NUM_KEYS and np.isfinite(n.start) and n.start <= n.end
        assert n.hand in ("left", "right")
    assert 0 < song.duration <= midi_mod.MAX_SONG_SECONDS
    assert all(0 <= s <= e for s, e in song.sustain)
    assert goal_roll(song).shape[1] == 89  # the allocation the env makes is bounded


def load_midi_bytes(path: Path, data: bytes) -> str:
    """'ok' or 'error' for ``data`` written to ``path``; anything else raises (a test failure)."""
    path.write_bytes(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "dropped N notes outside the 88 keys"
            song = timed(song_from_midi, path)
    except SongFormatError as exc:
        assert str(path) in str(exc), "the error names the file"
        return "error"
    check_song(song)
    return "ok"


def real_midis(pianomime_dir: Path) -> list[bytes]:
    rousseau = rousseau_midi_dir()
    assert rousseau is not None, "the robopianist wheel ships the Rousseau MIDIs"
    files = [*sorted(rousseau.glob("*.mid")), pianomime_dir / "Stan_1" / "Stan_1.mid"]
    return [p.read_bytes() for p in files]


def test_midi_mutated_real_files(tmp_path, pianomime_dir):
    seeds = real_midis(pianomime_dir)
    per_seed = CASES["midi_mutated"] // len(seeds)
    outcomes = {"ok": 0, "error": 0}
    for i, seed in enumerate(seeds):
        assert load_midi_bytes(tmp_path / "seed.mid", seed) == "ok"
        for data in mutations(seed, per_seed, seed=i):
            outcomes[load_midi_bytes(tmp_path / "case.mid", data)] += 1
    assert sum(outcomes.values()) == CASES["midi_mutated"]
    assert outcomes["ok"] > 0 and outcomes["error"] > 0, outcomes  # both paths were exercised


@settings(max_examples=CASES["midi_random"], **HYPOTHESIS)
@given(data=st.binary(max_size=600), header=st.booleans())
def test_midi_random_bytes(tmp_path_factory, data, header):
    path = tmp_path_factory.mktemp("midi") / "random.mid"
    prefix = b"MThd\x00\x00\x00\x06\x00\x01\x00\x02\x01\xe0MTrk" if header else b""
    load_midi_bytes(path, prefix + data)


def midi_file(path: Path, tpb: int = 480, tempo: int = 500_000, delta: int = 0, dur: int = 480,
              notes=(60,), tempo_at: int = 0) -> Path:  # fmt: skip
    """A small type-1 MIDI: a tempo track and one track of ``notes``, each ``delta`` then ``dur`` ticks."""
    m = mido.MidiFile(type=1, ticks_per_beat=tpb)
    m.tracks.append(mido.MidiTrack([mido.MetaMessage("set_tempo", tempo=tempo, time=tempo_at)]))
    track = mido.MidiTrack()
    for n in notes:
        track.append(mido.Message("note_on", note=n, velocity=64, time=delta))
        track.append(mido.Message("note_off", note=n, time=dur))
    m.tracks.append(track)
    m.save(path)
    return path


def with_division(path: Path, division: bytes) -> Path:
    """``path`` with its header's time-division field replaced (mido cannot write bad ones)."""
    data = bytearray(path.read_bytes())
    data[12:14] = division
    path.write_bytes(bytes(data))
    return path


def test_midi_crafted_edge_cases(tmp_path):
    names = iter(range(100))

    def p() -> Path:
        return tmp_path / f"{next(names)}.mid"

    cases = {  # name -> (file, expected outcome, what the message must say)
        "huge delta before the first note (trimmed)": (midi_file(p(), delta=0x0FFFFFFF), "ok", ""),
        "huge note length": (midi_file(p(), dur=0x0FFFFFFF), "error", "more than 3600 s"),
        "absurd tempo x huge ticks": (midi_file(p(), tpb=1, tempo=0xFFFFFF, dur=0x0FFFFFFF), "error", "3600"),
        "slowest tempo, short notes": (midi_file(p(), tempo=0xFFFFFF, dur=48), "ok", ""),
        "zero tempo": (midi_file(p(), tempo=0), "error", "tempo must be positive"),
        "zero tempo later on": (midi_file(p(), tempo=0, tempo_at=100), "error", "tempo must be positive"),
        "zero ticks per beat": (with_division(midi_file(p()), b"\x00\x00"), "error", "time division 0"),
        "SMPTE division": (with_division(midi_file(p()), b"\xe7\x28"), "error", "SMPTE"),
        "only notes off the keyboard": (midi_file(p(), notes=(0, 5, 20, 109, 127)), "error", "no playable"),
        "zero-length notes only": (midi_file(p(), dur=0), "error", "zero duration"),
    }
    for name, (path, want, match) in cases.items():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                song = timed(song_from_midi, path)
        except SongFormatError as exc:
            assert want == "error" and match in str(exc), (name, str(exc))
            continue
        assert want == "ok", name
        check_song(song)
    # notes off the keyboard are dropped with a warning, the rest kept
    with pytest.warns(UserWarning, match="dropped 2 notes outside the 88-key range"):
        song = song_from_midi(midi_file(p(), notes=(0, 60, 127)))
    assert [n.key for n in song.notes] == [60 - 21]


def test_midi_size_and_note_count_are_bounded(tmp_path):
    big = tmp_path / "big.mid"
    big.write_bytes(b"MThd" + bytes(midi_mod.MAX_MIDI_BYTES))
    with pytest.raises(SongFormatError, match="bytes, more than"):
        timed(song_from_midi, big)
    # the densest file under the size limit: MAX_NOTES + 1 notes, each 8 bytes
    note = b"\x00\x90\x3c\x40\x00\x80\x3c\x00"
    track = note * (midi_mod.MAX_NOTES + 1) + b"\x00\xff\x2f\x00"
    data = b"MThd\x00\x00\x00\x06\x00\x00\x00\x01\x01\xe0MTrk" + len(track).to_bytes(4, "big") + track
    assert len(data) <= midi_mod.MAX_MIDI_BYTES
    dense = tmp_path / "dense.mid"
    dense.write_bytes(data)
    with pytest.raises(SongFormatError, match=f"more than {midi_mod.MAX_NOTES} notes"):
        timed(song_from_midi, dense)


# ============================================================== PianoMime folders
@pytest.fixture
def stan_copy(tmp_path, pianomime_dir) -> Path:
    """A scratch copy of the Stan_1 folder in tmp (the shared data stays read-only)."""
    folder = tmp_path / "Stan_1"
    shutil.copytree(pianomime_dir / "Stan_1", folder)
    return folder


def load_folder(folder: Path) -> str:
    try:
        song = timed(song_from_pianomime, folder)
    except SongFormatError as exc:
        assert str(folder) in str(exc)
        return "error"
    check_song(song)
    demo = song.demonstration
    if demo is not None:
        assert np.isfinite(demo.fingertips).all() and np.isfinite(demo.wrists).all()
        assert ((demo.fingering >= -1) & (demo.fingering < NUM_KEYS)).all()
    return "ok"


def test_pianomime_missing_hand_and_mismatch(stan_copy):
    left = stan_copy / "Stan_1_left_hand_action_list.npy"
    right = stan_copy / "Stan_1_right_hand_action_list.npy"
    assert load_folder(stan_copy) == "ok"
    a = np.load(right)
    right.unlink()
    with pytest.raises(SongFormatError, match="incomplete, missing"):
        song_from_pianomime(stan_copy)
    np.save(right, a[:-3])
    with pytest.raises(SongFormatError, match="differ in length"):
        song_from_pianomime(stan_copy)
    left.unlink()
    right.unlink()
    assert song_from_pianomime(stan_copy).demonstration is None  # a song without a demo is fine


def test_pianomime_mutated_real_action_lists(stan_copy):
    right = stan_copy / "Stan_1_right_hand_action_list.npy"
    seed = right.read_bytes()
    outcomes = {"ok": 0, "error": 0}
    for data in mutations(seed, CASES["pianomime_mutated"], seed=7):
        right.write_bytes(data)
        outcomes[load_folder(stan_copy)] += 1
    assert outcomes["error"] > 0 and sum(outcomes.values()) == CASES["pianomime_mutated"]


def test_pianomime_forged_header_costs_only_the_file(stan_copy):
    """A header declaring a (10^9, 8, 6) array over a few bytes is refused without allocating it."""
    right = stan_copy / "Stan_1_right_hand_action_list.npy"
    header = {"descr": "<f8", "fortran_order": False, "shape": (10**9, 8, 6)}
    with open(right, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, header)
        fh.write(bytes(64))
    with pytest.raises(SongFormatError, match="not a readable .npy"):
        timed(song_from_pianomime, stan_copy)


action_lists = st.one_of(
    hnp.arrays(
        dtype=st.sampled_from(
            [
                np.float64,
                np.float32,
                np.float16,
                np.int16,
                np.complex64,
                np.bool_,
                np.dtype("U3"),
                np.dtype([("a", "f4"), ("b", "i2")]),
            ]
        ),  # fmt: skip
        shape=st.one_of(st.just((4, 8, 6)), hnp.array_shapes(min_dims=0, max_dims=4, max_side=9)),
    ),
    hnp.arrays(np.float64, (5, 8, 6), elements=st.floats(allow_nan=True, allow_infinity=True)),
    hnp.arrays(np.float64, (5, 8, 6), elements=st.sampled_from([-2.0, -1.0, 0.0, 3.0, 87.0, 88.0, 0.5])),
)


@settings(max_examples=CASES["pianomime_arrays"], **HYPOTHESIS)
@given(arr=action_lists, hand=st.sampled_from(["left", "right"]))
def test_pianomime_arbitrary_arrays(tmp_path_factory, pianomime_dir, arr, hand):
    folder = tmp_path_factory.mktemp("pm") / "Stan_1"
    folder.mkdir()
    shutil.copy(pianomime_dir / "Stan_1" / "Stan_1.mid", folder / "Stan_1.mid")
    other = "left" if hand == "right" else "right"
    shutil.copy(pianomime_dir / "Stan_1" / f"Stan_1_{other}_hand_action_list.npy", folder)
    target = folder / f"Stan_1_{hand}_hand_action_list.npy"
    np.save(target, arr, allow_pickle=False)
    load_folder(folder)


def test_pianomime_object_array_is_refused(stan_copy):
    right = stan_copy / "Stan_1_right_hand_action_list.npy"
    np.save(right, np.array([{"a": 1}] * 3, dtype=object), allow_pickle=True)
    with pytest.raises(SongFormatError, match="not a readable .npy"):
        song_from_pianomime(stan_copy)


# ============================================================== reference npz (the dataset's output)
def write_reference(path: Path, transitions, metadata=None, **extra) -> Path:
    meta = {"feature_version": FEATURE_VERSION} if metadata is None else metadata
    text = meta if isinstance(meta, bytes) else json.dumps(meta)
    np.savez(path, transitions=transitions, metadata=text, **extra)
    return path


def load_ref(path: Path) -> str:
    try:
        tr, meta = timed(load_reference, path)
    except ReferenceDatasetError as exc:
        assert str(path) in str(exc)
        return "error"
    assert tr.dtype == np.float32 and tr.ndim == 2 and tr.shape[1] == TRANSITION_DIM
    assert np.isfinite(tr).all() and isinstance(meta, dict)
    return "ok"


def test_reference_mutated_real_file(tmp_path):
    rng = np.random.default_rng(5)
    tr = rng.normal(size=(40, TRANSITION_DIM)).astype(np.float32)
    hand = np.repeat([0, 1], 20)
    good = tmp_path / "ref.npz"
    save_dataset(Dataset(tr, hand, hand.copy(), {"feature_version": FEATURE_VERSION}), good)
    assert load_ref(good) == "ok"
    case = tmp_path / "case.npz"
    outcomes = {"ok": 0, "error": 0}
    for data in mutations(good.read_bytes(), CASES["reference_mutated"], seed=11):
        case.write_bytes(data)
        outcomes[load_ref(case)] += 1
    assert outcomes["error"] > 0 and sum(outcomes.values()) == CASES["reference_mutated"]


def test_reference_specific_defects(tmp_path, monkeypatch):
    p = tmp_path / "r.npz"
    ok = np.zeros((3, TRANSITION_DIM), np.float32)
    defects = {
        "NaN/inf": write_reference(p, np.r_[ok[:2], np.full((1, TRANSITION_DIM), np.nan, np.float32)]),
    }
    with pytest.raises(ReferenceDatasetError, match="NaN/inf"):
        load_reference(defects["NaN/inf"])
    with pytest.raises(ReferenceDatasetError, match="inf"):
        load_reference(write_reference(p, np.full((2, TRANSITION_DIM), 1e300)))  # inf as float32
    with pytest.raises(ReferenceDatasetError, match=r"shape \(3, 81\)"):
        load_reference(write_reference(p, np.zeros((3, 81))))
    with pytest.raises(ReferenceDatasetError, match="Object arrays cannot be loaded"):
        np.savez(p, transitions=np.array([ok], dtype=object), metadata=json.dumps({}))
        load_reference(p)
    with pytest.raises(ReferenceDatasetError, match="dtype complex"):
        load_reference(write_reference(p, ok.astype(np.complex64)))
    with pytest.raises(ReferenceDatasetError, match="not a JSON object"):
        load_reference(write_reference(p, ok, metadata=[1, 2]))
    with pytest.raises(ReferenceDatasetError, match="feature version"):
        load_reference(write_reference(p, ok, metadata={"feature_version": "v0"}))
    with pytest.raises(ReferenceDatasetError, match="not an .npz"):
        p.write_bytes(b"PK\x03\x04 truncated")
        load_reference(p)
    write_reference(p, ok)
    monkeypatch.setattr(dataset_build, "MAX_REFERENCE_BYTES", 1000)  # a zip bomb, scaled down
    with pytest.raises(ReferenceDatasetError, match="declare"):
        load_reference(p)


@settings(max_examples=CASES["reference_arrays"], **HYPOTHESIS)
@given(
    tr=st.one_of(
        hnp.arrays(
            dtype=st.sampled_from([np.float32, np.float64, np.int8, np.bool_, np.complex64, np.dtype("U2")]),
            shape=st.just((3, TRANSITION_DIM)) | hnp.array_shapes(min_dims=0, max_dims=3, max_side=90),
        ),
        hnp.arrays(np.float32, (4, TRANSITION_DIM), elements=st.floats(width=32)),
    ),
    meta=st.one_of(
        st.just({"feature_version": FEATURE_VERSION}),
        st.dictionaries(st.text(max_size=5), st.integers() | st.text(max_size=5), max_size=3),
        st.lists(st.integers(), max_size=3),
        st.binary(max_size=20),
    ),
)
def test_reference_arbitrary_arrays(tmp_path_factory, tr, meta):
    path = tmp_path_factory.mktemp("ref") / "r.npz"
    load_ref(write_reference(path, tr, meta))


# ============================================================== --config YAML and --set
LEAVES = make_config("smoke", method="task", song="twinkle").leaves()
OLD_KEYS = ["num_envs", "hidden_sizes", "eval_every", "residual_scale", "env_overrides", "w_style", "gamma"]
OBJECT_TAGS = [
    "!!python/object/apply:os.system ['touch {marker}']",
    "!!python/object/new:subprocess.Popen [['touch', '{marker}']]",
    "!!python/name:os.system",
    "!!python/object:pathlib.Path {{}}",
    "!!python/module:os",
    "!!binary aGVsbG8=",
    "!!set {{a, b}}",
    "!!timestamp 2001-12-14",
    "&a [*a, *a]",
]
yaml_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=6,
)
config_keys = st.sampled_from(sorted(LEAVES) + OLD_KEYS) | st.text(max_size=10)


def check_config_outcome(make) -> str:
    """'ok' with a validated config whose every leaf has its declared type, or 'error' (a ConfigError)."""
    try:
        cfg = timed(make)
    except ConfigError:
        return "error"
    assert isinstance(cfg, TrainConfig)
    cfg.validate()
    for path, leaf in cfg.leaves().items():
        value, default = leaf.default, LEAVES.get(path, leaf).default  # leaf.default: the value set
        if default is None or value is None:
            continue
        assert isinstance(value, type(default)), (path, value)
        assert not isinstance(value, float) or np.isfinite(value), (path, value)
    return "ok"


@settings(max_examples=CASES["config_yaml"], **HYPOTHESIS)
@given(doc=st.dictionaries(config_keys, yaml_values, max_size=4) | yaml_values,
       tag=st.none() | st.sampled_from(OBJECT_TAGS), key=config_keys)  # fmt: skip
def test_config_yaml_documents(tmp_path_factory, doc, tag, key):
    folder = tmp_path_factory.mktemp("cfg")
    marker = folder / "pwned"
    text = yaml.safe_dump(doc)
    if tag is not None:
        tagged = tag.format(marker=marker)
        text = f"{key or 'x'}: {tagged}\n" if isinstance(doc, dict) else tagged
    path = folder / "run.yaml"
    path.write_text(text)

    def make():
        values = flatten(read_config_file(path))
        values.pop("preset", None)
        return config_from_values("smoke", {"method": "task", "song": "twinkle"} | values, quiet=True)

    check_config_outcome(make)
    # the same document as a run folder's config.yaml (what --resume reads)
    shutil.copy(path, folder / "config.yaml")
    check_config_outcome(lambda: load_config(folder))
    assert not marker.exists(), "a YAML tag ran code"


@settings(max_examples=CASES["config_set"], **HYPOTHESIS)
@given(items=st.lists(st.one_of(
    st.tuples(config_keys, yaml_values).map(lambda kv: f"{kv[0]}={yaml.safe_dump(kv[1]).strip()}"),
    st.tuples(config_keys, st.sampled_from(OBJECT_TAGS)).map(lambda kv: f"{kv[0]}={kv[1].format(marker=0)}"),
    st.text(max_size=12),
), max_size=3))  # fmt: skip
def test_config_set_items(items):
    def make():
        return config_from_values(
            "smoke", {"method": "task", "song": "twinkle", **parse_set(items)}, quiet=True
        )

    check_config_outcome(make)


def test_config_tags_never_construct(tmp_path):
    marker = tmp_path / "pwned"

    def set_items(items):
        return config_from_values(
            "smoke", {"method": "task", "song": "twinkle", **parse_set(items)}, quiet=True
        )

    for tag in OBJECT_TAGS[:5]:
        (tmp_path / "c.yaml").write_text(f"seed: {tag.format(marker=marker)}\n")
        with pytest.raises(ConfigError, match="not valid YAML"):
            read_config_file(tmp_path / "c.yaml")
        with pytest.raises(ConfigError, match="not YAML"):
            set_items([f"seed={tag.format(marker=marker)}"])
    assert not marker.exists()
    with pytest.raises(ConfigError, match="unknown config key 'lernin_rate'"):
        set_items(["lernin_rate=1"])
    with pytest.raises(ConfigError, match="wants int"):
        set_items(["ppo.num_envs=many"])
    with pytest.raises(ConfigError, match="wants int"):  # a run's config.yaml is typed the same way
        (tmp_path / "config.yaml").write_text("ppo: {num_envs: many}\nmethod: task\n")
        load_config(tmp_path)
    # and well-formed values give a validated config of the right types
    cfg = set_items(["ppo.num_envs=4", "policy.hidden_sizes=[32, 16]", "ppo.gamma=1", "ppo.target_kl=null"])
    assert (cfg.ppo.num_envs, cfg.policy.hidden_sizes, cfg.ppo.gamma, cfg.ppo.target_kl) == (
        4,
        (32, 16),
        1.0,
        None,
    )
    assert check_config_outcome(lambda: cfg) == "ok"


# ============================================================== policy artifacts (policy_server's input)
ARTIFACT_CHILD = textwrap.dedent("""
    import json, sys, warnings
    import numpy as np
    from apr_sim.serve import policy_artifact
    from apr_sim.serve.policy_protocol import encode_observation
    from apr_sim.serve.policy_server import LoadedPolicy, handle_request
    warnings.simplefilter("ignore")
    for path in sys.argv[1:]:
        try:
            art = policy_artifact.load(path)
        except policy_artifact.PolicyArtifactError as exc:
            print(json.dumps({"path": path, "outcome": "error", "why": str(exc)[:300]}), flush=True)
            continue
        except BaseException as exc:  # the failure this test exists to catch
            print(json.dumps({"path": path, "outcome": "crash", "why": f"{type(exc).__name__}: {exc}"[:300]}))
            continue
        pol = LoadedPolicy(art.path, art.policy, art.metadata, art.obs_dim)
        reply, kind, why = handle_request(pol, encode_observation(1, np.zeros(art.obs_dim)))
        print(json.dumps({"path": path, "outcome": "ok", "served": kind or "action", "why": why}), flush=True)
""")


def exported_policies(folder: Path) -> tuple[Path, Path]:
    """policy.pt + policy.pt2 written by the real exporter for a small (untrained) agent."""
    from apr_learning.rl.export import export_policy
    from apr_learning.rl.policy import ActorCritic

    cfg = make_config("smoke", method="task", song="twinkle")
    agent = ActorCritic(30, 47, cfg.policy.hidden_sizes, cfg.policy.init_log_std, cfg.policy.normalize_obs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        pt = export_policy(agent, cfg, folder / "policy.pt")
    return pt, pt.with_suffix(".pt2")


def rezip(src: Path, dst: Path, edit) -> Path:
    """``src``'s archive rewritten to ``dst`` with ``edit(name, data) -> data | None`` per member."""
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            data = edit(info.filename, zin.read(info))
            if data is not None:
                zout.writestr(info.filename, data, zipfile.ZIP_DEFLATED)
    return dst


def test_policy_artifacts_truncated_wrong_kind_and_mismatched(tmp_path, pianomime_dir):
    import torch

    pt, pt2 = exported_policies(tmp_path)
    cases: dict[str, str] = {}  # file -> "error" | "ok" | "any" (mutations may still load)
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    for src in (pt, pt2):
        variants = mutations(src.read_bytes(), CASES["artifact_mutated"] // 2, seed=len(src.name))
        for k, data in enumerate(variants):
            path = corpus / f"m{k:03d}{src.suffix}"
            path.write_bytes(data)
            cases[str(path)] = "any"
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    def add(name: str, want: str) -> Path:
        path = corpus / name
        cases[str(path)] = want
        return path

    torch.save({"actor.0.weight": torch.zeros(3)}, add("state_dict.pt", "error"))
    torch.save({"iteration": 1, "x": Payload()}, add("planted_checkpoint.pt", "error"))
    shutil.copy(pt, add("torchscript_named.pt2", "error"))
    shutil.copy(pt2, add("program_named.pt", "error"))
    shutil.copy(pianomime_dir / "Stan_1" / "Stan_1.mid", add("song.pt", "error"))
    add("empty.pt", "error").write_bytes(b"")
    np.savez(add("arrays.pt2", "error"), x=np.zeros(3))
    add("a_folder.pt", "error").mkdir()
    rezip(pt, add("no_code.pt", "error"), lambda n, d: d if n.endswith("metadata.json") else None)
    rezip(pt, add("no_metadata.pt", "error"), lambda n, d: None if n.endswith("metadata.json") else d)
    rezip(pt, add("metadata_list.pt", "error"), lambda n, d: b"[1, 2]" if n.endswith("metadata.json") else d)
    rezip(pt, add("metadata_bomb.pt", "error"),
          lambda n, d: b" " * (17 * 2**20) + d if n.endswith("metadata.json") else d)  # fmt: skip

    def obs_dim(k):
        def edit(name: str, data: bytes) -> bytes:
            return (
                json.dumps({**json.loads(data), "obs_dim": k}).encode()
                if name.endswith("metadata.json")
                else data
            )

        return edit

    rezip(pt, add("obs_dim_mismatch.pt", "ok"), obs_dim(31))  # loads; every request: a policy_error reply
    rezip(pt, add("obs_dim_zero.pt", "error"), obs_dim(0))
    rezip(pt, add("obs_dim_text.pt", "error"), obs_dim("30"))
    assert len(cases) == CASES["artifact_mutated"] + CASES["artifact_crafted"]
    cases |= {str(pt): "ok", str(pt2): "ok"}

    out = subprocess.run([sys.executable, "-c", ARTIFACT_CHILD, *cases], capture_output=True, text=True,
                         timeout=240)  # fmt: skip
    assert out.returncode == 0, f"the loader process died (rc {out.returncode}): {out.stderr[-3000:]}"
    results = {r["path"]: r for r in map(json.loads, out.stdout.splitlines())}
    assert results.keys() == cases.keys(), "a case printed nothing"
    for path, want in cases.items():
        got = results[path]
        assert got["outcome"] in ("ok", "error"), got
        assert want in ("any", got["outcome"]), got
        if got["outcome"] == "error":
            assert path in got["why"] or Path(path).name in got["why"], got
    mismatch = results[str(corpus / "obs_dim_mismatch.pt")]
    assert mismatch["served"] == "policy_error" and "wrong length" in mismatch["why"], mismatch
    assert results[str(corpus / "planted_checkpoint.pt")]["outcome"] == "error" and not marker.exists()
    for src in (pt, pt2):  # the real files themselves serve actions
        assert results[str(src)]["served"] == "action", results[str(src)]
