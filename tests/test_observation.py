"""Observation layout (paper Table I) and the frame stack."""

from __future__ import annotations

import numpy as np
from apr_sim.env import observation as ob


def test_table_one_dims_and_order():
    assert ob.COMPONENTS == (
        ("q_hand", 54),
        ("s_piano", 88),
        ("s_sustain", 1),
        ("goal", 979),
        ("fingers", 10),
        ("a_ik", 46),
        ("demo", 396),
    )
    assert ob.FRAME_DIM == 1574 and ob.OBS_DIM == 4 * 1574
    starts = [ob.SLICES[name].start for name, _ in ob.COMPONENTS]
    assert starts == sorted(starts) and ob.SLICES["demo"].stop == ob.FRAME_DIM
    assert dict(ob.component_dims(5))["goal"] == 6 * 89


def test_frame_stack_keeps_oldest_first():
    stack = ob.FrameStack(frame_dim=3, num_frames=4)
    first = stack.reset(np.array([1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(first, np.ones(12))
    stack.push(np.array([2.0, 2.0, 2.0]))
    obs = stack.push(np.array([3.0, 3.0, 3.0]))
    frames = ob.unstack(obs, 3)
    np.testing.assert_array_equal(frames[:, 0], [1, 1, 2, 3])
    obs[:] = 0  # returned arrays are copies
    assert stack.obs[-1] == 3.0


def test_component_reads_newest_frame():
    obs = np.arange(ob.OBS_DIM, dtype=np.float32)
    fingers = ob.component(obs, "fingers")
    start = 3 * ob.FRAME_DIM + ob.SLICES["fingers"].start
    np.testing.assert_array_equal(fingers, np.arange(start, start + 10))


def test_one_frame_stack_for_an_env_and_a_torch_batch():
    """The Warp env's batch (torch, with row resets) stacks exactly as one numpy env per row."""
    torch = __import__("pytest").importorskip("torch")
    rng = np.random.default_rng(0)
    frames = rng.normal(size=(7, 3, 5)).astype(np.float32)  # steps, rows, frame_dim
    batch = ob.FrameStack(5, 4, buffer=torch.zeros(3, 20))
    singles = [ob.FrameStack(5, 4) for _ in range(3)]
    got = batch.reset(torch.from_numpy(frames[0]))
    want = [s.reset(frames[0, i]) for i, s in enumerate(singles)]
    np.testing.assert_array_equal(got.numpy(), np.stack(want))
    for t in range(1, 7):
        if t == 4:  # row 1 restarts from this step's frame; the others go on
            rows = torch.tensor([False, True, False])
            got = batch.reset(torch.from_numpy(frames[t]), rows)
            want[1] = singles[1].reset(frames[t, 1])
        else:
            got = batch.push(torch.from_numpy(frames[t]))
            want = [s.push(frames[t, i]) for i, s in enumerate(singles)]
        np.testing.assert_array_equal(got.numpy(), np.stack(want))
        got[:] = 0  # a returned observation is a copy
        assert batch.obs.abs().sum() > 0
