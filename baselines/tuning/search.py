"""Search engines on log-gains within bounds (deterministic for a given generator).

* :func:`random_search`: (1+lambda) around the incumbent; the step grows 1.2x on success,
  shrinks 0.7x on failure and is reset when it falls below 0.03 (AGDI);
* :func:`evolution_strategy`: (mu, lambda) with log-rank weights, elitism (the incumbent
  is carried into every generation) and a geometrically shrinking step (PID, SE(3)).

Both take ``evaluate(candidates) -> objectives`` for a whole population at once.
"""

from __future__ import annotations

import math
import time

import numpy as np

__all__ = ["perturb_log", "random_search", "evolution_strategy"]


def perturb_log(values: dict, bounds: dict, names, rng, step: float) -> dict:
    """``values`` with each of ``names`` multiplied by ``exp(step N(0, 1))``, clipped to ``bounds``."""
    out = dict(values)
    for k in names:
        lo, hi = bounds[k]
        out[k] = float(min(hi, max(lo, out[k] * math.exp(step * rng.standard_normal()))))
    return out


def random_search(init, evaluate, perturb, iters: int, pop: int, step: float, rng, log=print):
    """(1+lambda) search: ``perturb(incumbent, rng, step)`` makes a candidate,
    ``evaluate(list) -> objectives``. Returns ``(best, best_objective)``."""
    best, step0 = init, step
    best_obj = float(evaluate([best])[0])
    log(f"init objective {best_obj:.4f}")
    for it in range(iters):
        t = time.time()
        cands = [perturb(best, rng, step) for _ in range(pop)]
        obj = evaluate(cands)
        j = int(np.argmin(obj))
        if obj[j] < best_obj:
            best, best_obj = cands[j], float(obj[j])
            step, tag = min(step * 1.2, 1.0), "improved"
        else:
            step, tag = step * 0.7, "kept"
            if step < 0.03:  # stalled: restart the exploration around the incumbent
                step, tag = step0, "kept, step reset"
        log(f"iter {it + 1}/{iters}: best cand {obj[j]:.4f}, incumbent {best_obj:.4f} ({tag}), "
            f"step {step:.3f}, {time.time() - t:.1f} s")
    return best, best_obj


def evolution_strategy(mean, lo, hi, evaluate, population: int, generations: int, sigma: float,
                       sigma_decay: float, rng, time_budget: float = 0.0, log=print, best=None):
    """(mu, lambda) ES on a log-gain vector ``mean`` within ``[lo, hi]``; ``evaluate(pop (P, d))
    -> objectives (P,)``. ``best = (objective, vector)`` seeds the incumbent. Returns
    ``(best_vector, best_objective, trace)``."""
    best_obj, best_log = best if best is not None else (math.inf, mean.copy())
    mu = max(2, population // 4)
    wts = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    wts /= wts.sum()
    trace = []
    t0 = time.perf_counter()
    for gen in range(generations):
        pop = np.clip(mean[None] + sigma * rng.standard_normal((population, len(mean))), lo, hi)
        pop[0] = best_log  # elitism: keep the incumbent in the batch
        obj = evaluate(pop)
        order = np.argsort(obj)
        if obj[order[0]] < best_obj:
            best_obj, best_log = float(obj[order[0]]), pop[order[0]].copy()
        mean = (wts[:, None] * pop[order[:mu]]).sum(axis=0)
        sigma *= sigma_decay
        trace.append({"generation": gen, "best": best_obj, "gen_best": float(obj[order[0]]),
                      "gen_median": float(np.median(obj)), "sigma": sigma})
        log(f"gen {gen:3d}: best {best_obj:.4f} gen-median {np.median(obj):.3f} sigma {sigma:.3f} "
            f"({time.perf_counter() - t0:.0f} s)")
        if time_budget and time.perf_counter() - t0 > time_budget:
            log("time budget reached")
            break
    return best_log, best_obj, trace
