"""One colour per entrant, the same in every plot of a report (bars, profiles, traces)."""

from __future__ import annotations

from quad_gym.baselines.rollout import controller_names

__all__ = ["entrant_colors", "colors_for_groups"]

_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
            "#7f7f7f", "#393b79", "#637939")


def entrant_colors(names) -> dict:
    """A registered controller keeps one colour in every plot (its place in the registry);
    other entrants take the colours after the controllers', in order."""
    registered = controller_names()
    out, k = {}, 0
    for n in names:
        if n in registered:
            out[n] = _PALETTE[registered.index(n) % len(_PALETTE)]
        else:
            out[n] = _PALETTE[(len(registered) + k) % len(_PALETTE)]
            k += 1
    return out


def colors_for_groups(grp: dict) -> dict:
    """``grp``: ``{entrant: [its run names]}`` (:func:`bench.aggregate.groups`). A registered controller
    keeps its registry colour (:func:`entrant_colors`), a policy set gives all its runs (``<set>.<run>``)
    the set's colour; ``{name: colour}`` for group names and run names alike."""
    colors = entrant_colors(list(grp))
    out = dict(colors)
    for g, runs in grp.items():
        out.update({r: colors[g] for r in runs})
    return out
