import sys, cProfile, pstats
root = sys.argv[1]
for p in ("apr_sim", "apr_hand"):
    sys.path.insert(0, f"{root}/src/{p}")
import numpy as np
from apr_sim.env.piano_env import PianoEnv
from apr_sim.env.config import EnvConfig
env = PianoEnv("stan", songs_dir="/work/shared/data/pianomime", config=EnvConfig(ik_loop="cached"))
env.reset(seed=0)
rng = np.random.default_rng(0)
res = [(env.prior_residual() + rng.normal(0, 0.2, 47)).astype(np.float32) for _ in range(300)]
env.reset(seed=0)
pr = cProfile.Profile(); pr.enable()
for r in res: env.step(r)
pr.disable()
st = pstats.Stats(pr); st.sort_stats("tottime").print_stats(14)
