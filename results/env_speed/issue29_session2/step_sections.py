# Per-section time of PianoEnv.step (µs a step, min over 6 runs of 300 Stan_1 steps; wrappers add ~1 µs each):
#   python results/env_speed/issue29_session2/step_sections.py closed|cached
import time, sys, numpy as np
import apr_sim.env.piano_env as pe
from apr_sim.env.config import EnvConfig
loop = sys.argv[1]
env = pe.PianoEnv("stan", songs_dir=sys.argv[2] if len(sys.argv) > 2 else "../shared/data/pianomime", config=EnvConfig(ik_loop=loop))
pc = time.perf_counter
acc = {}
def wrap(obj, name, label=None, module=False):
    f = getattr(obj, name); label = label or name
    def g(*a, **k):
        t0 = pc(); r = f(*a, **k); acc[label] = acc.get(label, 0.0) + pc() - t0; return r
    setattr(obj, name, g)
wrap(env.physics, "step"); wrap(env.physics, "forearms_collide")
wrap(pe, "score_step", module=True); wrap(pe, "residual_to_control"); wrap(pe, "check_residual")
wrap(env, "_solve_prior"); wrap(env, "_make_frame"); wrap(env._stack, "push", "stack.push")
wrap(env._phi_stream, "push", "phi.push"); wrap(env, "_hand_joints"); wrap(env, "_sites")
wrap(pe, "advance")
best = {}; tot_best = 1e9
for rep in range(6):
    acc.clear(); env.reset(seed=0)
    t0 = pc()
    for _ in range(300): env.step(env.prior_residual())
    tot = (pc() - t0) / 300 * 1e6
    tot_best = min(tot_best, tot)
    for k, v in acc.items(): best[k] = min(best.get(k, 1e9), v / 300 * 1e6)
rest = tot_best - sum(best.values())
print(loop, " ".join(f"{k}={v:.0f}" for k, v in best.items()), f"total={tot_best:.0f} unaccounted={rest:.0f}")
