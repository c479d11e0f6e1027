"""The named worlds of the ladder, each a registered Gymnasium id (``dzenv`` registers them on
import) and a preset of the harness (``benchmarks/presets.toml``).

- ``thesis``: the thesis's world (4x4, 5 obstacles, 4 survivors, 2 chargers, battery 20, 100
  steps) with the thesis's rewards, ``DisasterZone-v0``. Following the shortest path to the
  nearest reachable survivor is exactly rescue-optimal there.
- ``battery8``: 8x8, 12 obstacles, 6 survivors, 3 chargers, battery 14, 200 steps: a battery
  that binds, so the route order and when to charge matter (nearest-first rescues about 0.74,
  the exact oracle about 0.98). Its reward is rescue-aligned (``aligned``).
- ``city16``: 16x16, 51 obstacles (a fifth of the cells, drawn at random), 12 survivors, 4
  chargers, battery 24, 80 steps, with a rescue-first reward (``rescue_first``). The best tour
  needs a charger on 99% of layouts, and the 80-step limit costs the best plan a rescue on 55%
  of them (1,000 held-out layouts of seed 0). The exact oracle is out of reach here (its values
  alone would take 17 GB); ``agents.planner`` is exact for the rescue count and gives the bound.

Each world has two dynamics variants: slip (``slip=0.1``: ``...-Slip-v0``, or ``-Slip-v1`` for
the city, as every id carries its world's version) and survivor
deadlines (``DEADLINES``: each survivor is lost unless rescued within a number of steps drawn
uniformly from the world's range with the layout: ``...-Deadlines-v0``). The version in an id
is bumped whenever the dynamics or rewards behind it change, as Gymnasium's convention asks.
"""

from __future__ import annotations

from dzenv.config import EnvConfig


def aligned(max_battery: int) -> dict:
    """A rescue-aligned reward: a rescue (+50) outweighs any detour's battery cost, and running
    the battery flat with survivors left costs every step left at the price of a step at
    battery 0 (-2 - max_battery), so it is no escape from the low-battery penalty. On the
    battery-bound 8x8 the return-optimal oracle then rescues what the rescue oracle does
    (0.9833 both on 100 held-out layouts; ``python -m benchmarks.scripts.ladder_ceilings``).
    The 8x8 keeps it: ``qtable`` learns from the battery penalty that ``rescue_first`` drowns
    (seed 0 rescues 0.974 under this reward, 0.623 under that one), while the deep agents,
    which learn to save battery under it, train on a rescue reward of their own
    (``agents.base.training_config``); the rescue rate scores both alike (docs/results.md)."""
    return {"reward_rescue": 50.0, "reward_flat_step": -(2.0 + max_battery)}


def episode_cost_bound(max_battery: int, max_steps: int, reward_move: float = -2.0,
                       reward_obstacle: float = -3.0) -> float:
    """The most an episode's steps can cost, rescues aside: every step at most the dearer of a
    move and a bump plus the battery penalty at battery 0 (``max_battery``), and a flat battery's
    steps left (``reward_flat_step``) no dearer than that."""
    return max_steps * (max(-reward_move, -reward_obstacle, 0.0) + max_battery)


def rescue_first(max_battery: int, max_steps: int) -> dict:
    """A reward under which one more rescue outweighs everything else an episode can cost:
    ``reward_rescue`` is ``episode_cost_bound + 1``. Where the moves are deterministic the
    return-optimal policy is then rescue-optimal by construction, with no oracle to check it
    against (the city has none). ``aligned``'s +50 is not enough there: a charger-bound walk
    to a far survivor costs more than 50 in battery penalty, so sitting on a charger earns
    more return than following the rescue planner while rescuing almost nobody
    (``python -m benchmarks.scripts.concept_policies --world city16 --concept none
    --reward-rescue 50 --planner``)."""
    return {"reward_rescue": episode_cost_bound(max_battery, max_steps) + 1.0,
            "reward_flat_step": -(2.0 + max_battery)}


WORLDS: dict[str, EnvConfig] = {
    "thesis": EnvConfig(),
    "battery8": EnvConfig(size=8, n_obstacles=12, n_survivors=6, n_chargers=3, max_battery=14,
                          max_steps=200, **aligned(14)),
    "city16": EnvConfig(size=16, n_obstacles=51, n_survivors=12, n_chargers=4, max_battery=24,
                        max_steps=80, **rescue_first(24, 80)),
}
SLIP = 0.1
# (deadline_min, deadline_max) per world: on the battery-bound 8x8, 10 to 60 steps of 200
# (nearest-first rescues 0.69 of 50 held-out layouts, the oracle 0.94, against 0.74 and 0.98
# without deadlines; ``python -m benchmarks.scripts.ladder_ceilings``).
DEADLINES: dict[str, tuple[int, int]] = {"thesis": (5, 30), "battery8": (10, 60),
                                         "city16": (10, 60)}
IDS: dict[str, str] = {"thesis": "DisasterZone-v0", "battery8": "DisasterZone-Battery8x8-v0",
                       "city16": "DisasterZone-City16x16-v1"}


def world(name: str, slip: bool = False, deadlines: bool = False) -> EnvConfig:
    """The named world's configuration (with ``slip=SLIP`` where ``slip``, its ``DEADLINES``
    where ``deadlines``)."""
    if name not in WORLDS:
        raise ValueError(f"unknown world {name!r}; allowed: {', '.join(WORLDS)}")
    cfg = WORLDS[name]
    if slip:
        cfg = cfg.replace(slip=SLIP)
    if deadlines:
        low, high = DEADLINES[name]
        cfg = cfg.replace(deadline_min=low, deadline_max=high)
    return cfg


def registered_ids() -> dict[str, EnvConfig]:
    """Every registered id and its configuration: each world, its slip variant and its
    deadlines variant."""
    out = {}
    for name, env_id in IDS.items():
        out[env_id] = world(name)
        out[env_id.replace("-v", "-Slip-v")] = world(name, slip=True)
        out[env_id.replace("-v", "-Deadlines-v")] = world(name, deadlines=True)
    return out
