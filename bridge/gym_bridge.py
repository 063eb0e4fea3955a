"""Steps a gymnasium environment for mbrl over a line protocol on stdin/stdout.

Usage: python gym_bridge.py ENV_ID

Every message is one line of JSON. The bridge first prints a hello line describing the
environment, then answers one line per request, in order:

  hello     {"ok": true, "env_id": ..., "observation": {"dim": n, "low": [...], "high": [...]},
             "action": {"type": "discrete", "n": k} | {"type": "box", "low": [...], "high": [...]},
             "max_episode_steps": int | null, "dt": float | null}
  reset     {"op": "reset", "seed": S}            -> {"ok": true, "observation": [...]}
  step      {"op": "step", "action": [...]}       -> {"ok": true, "observation": [...],
             (a discrete action is [index])           "reward": r, "terminated": b, "truncated": b}
  close     {"op": "close"}                       -> {"ok": true}, then the bridge exits

Any failure is answered {"ok": false, "error": "..."}; a hello that fails exits with status 1.
Observations are gymnasium's (float32 for most environments), sent as the exact float64
values of those numbers; `reset` seeds the environment, so `env.reset(seed=S)` followed by the
logged actions reproduces a logged episode. Only flat Box observations and Discrete or Box
actions are supported (no Dict, Tuple, MultiDiscrete, ...).
"""
import json
import sys


def fail(message, code=None):
    print(json.dumps({"ok": False, "error": message}), flush=True)
    if code is not None:
        sys.exit(code)


def floats(values):
    return [float(v) for v in values]


def describe(env, env_id):
    import numpy as np
    from gymnasium import spaces

    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
        raise ValueError(f"observation space {obs} is not supported (a flat Box is)")
    if isinstance(act, spaces.Discrete):
        if act.start != 0:
            raise ValueError(f"action space {act} is not supported (Discrete must start at 0)")
        action = {"type": "discrete", "n": int(act.n)}
    elif isinstance(act, spaces.Box) and len(act.shape) == 1:
        action = {"type": "box", "low": floats(act.low), "high": floats(act.high)}
    else:
        raise ValueError(f"action space {act} is not supported (Discrete or a flat Box is)")
    finite = lambda v: [None if not np.isfinite(x) else float(x) for x in v]
    spec = env.spec
    dt = getattr(env.unwrapped, "dt", None)
    return {
        "ok": True,
        "env_id": env_id,
        "observation": {"dim": int(obs.shape[0]), "low": finite(obs.low), "high": finite(obs.high)},
        "action": action,
        "max_episode_steps": None if spec is None else spec.max_episode_steps,
        "dt": None if dt is None else float(dt),
    }


def main(env_id):
    try:
        import gymnasium as gym
        import numpy as np

        env = gym.make(env_id)
        hello = describe(env, env_id)
    except Exception as e:  # the hello line says why, then the bridge stops
        fail(f"{type(e).__name__}: {e}", code=1)
        return
    print(json.dumps(hello), flush=True)
    discrete = hello["action"]["type"] == "discrete"
    box_dtype = getattr(env.action_space, "dtype", None)
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            request = json.loads(line)
            op = request.get("op")
            if op == "reset":
                observation, _ = env.reset(seed=int(request["seed"]))
                print(json.dumps({"ok": True, "observation": floats(observation)}), flush=True)
            elif op == "step":
                values = request["action"]
                action = int(values[0]) if discrete else np.asarray(values, dtype=box_dtype)
                observation, reward, terminated, truncated, _ = env.step(action)
                print(json.dumps({
                    "ok": True, "observation": floats(observation), "reward": float(reward),
                    "terminated": bool(terminated), "truncated": bool(truncated),
                }), flush=True)
            elif op == "close":
                print(json.dumps({"ok": True}), flush=True)
                env.close()
                return
            else:
                fail(f"unknown request {op!r}")
        except Exception as e:
            fail(f"{type(e).__name__}: {e}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        fail("usage: gym_bridge.py ENV_ID", code=2)
    main(sys.argv[1])
