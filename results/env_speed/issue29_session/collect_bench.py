"""Time collect_rollout (smoke nets, 4 envs, 1 worker, twinkle) for the checkout on sys.path[0]."""
import sys, time
sys.path.insert(0, sys.argv[1] + "/src/apr_learning")
sys.path.insert(0, sys.argv[1] + "/src/apr_sim")
import torch
import apr_learning.rl.collect as C
print(C.__file__)
from apr_learning.rl.config import make_config
from apr_learning.rl.policy import ActorCritic
from apr_learning.rl.storage import RolloutStorage
from apr_sim.vec.vec_env import VecPianoEnv
def main():
    cfg = make_config("smoke", method="task", song="twinkle", num_envs=4)
    with VecPianoEnv("twinkle", 4, 1) as envs:
        agent = ActorCritic(envs.observation_dim, 47, (64, 64), -1.5, True)
        steps = 128
        storage = RolloutStorage.zeros(steps, 4, envs.observation_dim, 47)
        cursor = C.EnvCursor.reset(envs, seed=0, need_features=False)
        C.collect_rollout(envs, agent, storage, cursor, cfg, torch.device("cpu"))  # warm-up
        best = []
        for _ in range(3):
            t = time.perf_counter()
            C.collect_rollout(envs, agent, storage, cursor, cfg, torch.device("cpu"))
            best.append(steps * 4 / (time.perf_counter() - t))
        print(f"env steps/s: {max(best):.0f} (runs {[round(b) for b in best]})")


if __name__ == "__main__":
    main()
