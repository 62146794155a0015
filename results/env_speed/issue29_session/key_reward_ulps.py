"""r_key before (the mean over target keys, commit a41df07) and after (a masked sum over 88 keys,
commit 6bc61f0) on 200 000 random steps: how many differ, and by how much.
Run from the repository root: python results/env_speed/issue29_session/key_reward_ulps.py"""
import importlib.util
import subprocess
import tempfile

import numpy as np
from apr_sim.env import reward as new

src = subprocess.run(["git", "show", "a41df07:src/apr_sim/apr_sim/env/reward.py"], capture_output=True,
                     text=True, check=True).stdout  # fmt: skip
with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
    f.write(src)
spec = importlib.util.spec_from_file_location("old_reward", f.name)
old = importlib.util.module_from_spec(spec)
spec.loader.exec_module(old)
rng = np.random.default_rng(0)
worst, differ, n = 0.0, 0, 200_000
for _ in range(n):
    goal = rng.random(88) < rng.choice([0.01, 0.03, 0.08])
    state, active = rng.random(88), rng.random(88) < 0.05
    a, b = old.key_press_reward(goal, state, active), new.key_press_reward(goal, state, active)
    if a != b:
        differ, worst = differ + 1, max(worst, abs(a - b) / max(abs(a), 1e-300))
print(f"{differ} of {n} differ; worst relative {worst:.3g} (float64 eps {np.finfo(float).eps:.3g})")
