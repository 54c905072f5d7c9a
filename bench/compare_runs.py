"""Two recorded runs side by side, step by step: what each loop did until one of them fell.

    .venv/bin/python bench/compare_runs.py A/run.mcap B/run.mcap [--from 60] [--to 100]

For each step of the episode: the action's age and latency (``/sim/episode_step``), the reward, the root's x, and
the decision that produced the action (``/planner/diagnostics``: horizon reached, steps compensated, warm start,
chosen candidate, fallback); then the first step whose actions differ. Two real-time runs of one seed start with the
same decisions, bit for bit, until a timing difference (an action a step late in one of them) sends them apart:
this says where that happened and what the loop was doing when one fell (docs/results.md, "Under load").
"""

from __future__ import annotations

import argparse
from collections import Counter

from implant_recording.reader import read_recording


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def load(path: str) -> tuple[dict, dict, int]:
    """(step index -> EpisodeStep of the first episode, state stamp -> PlannerDiagnostics, period in ns)."""
    recording = read_recording(path)
    steps = [m for _, m in recording.decoded("/sim/episode_step")]
    first = steps[0].episode if steps else 0
    by_step = {m.step: m for m in steps if m.episode == first}
    period = _ns(by_step[1].header.stamp) - _ns(by_step[0].header.stamp) if 1 in by_step else 1
    decisions = {_ns(m.header.stamp): m for _, m in recording.decoded("/planner/diagnostics")}
    return by_step, decisions, period


def describe(decision) -> str:
    if decision is None:
        return "no decision for the state before"
    return (f"H {decision.horizon_reached}/{decision.horizon_started} comp {decision.compensated_steps} "
            f"warm {int(decision.warm_started)} chose {decision.chosen_index:2d} {decision.planning_time_ms:4.1f} ms"
            + (f" {decision.fallback}" if decision.fallback else ""))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("a")
    parser.add_argument("b")
    parser.add_argument("--from", dest="start", type=int, default=0)
    parser.add_argument("--to", dest="stop", type=int, default=None)
    args = parser.parse_args()
    (steps_a, decisions_a, period), (steps_b, decisions_b, _) = load(args.a), load(args.b)
    for name, decisions in (("a", decisions_a), ("b", decisions_b)):
        fallbacks = dict(Counter(d.fallback or "none" for d in decisions.values()))
        print(f"{name}: {len(decisions)} decisions, fallbacks {fallbacks}")
    last = min(max(steps_a), max(steps_b))
    print(f"a: {max(steps_a)} steps, b: {max(steps_b)} steps")
    differ = next((k for k in range(last + 1) if k in steps_a and k in steps_b
                   and list(steps_a[k].action) != list(steps_b[k].action)), None)
    for k in range(args.start, (last if args.stop is None else min(args.stop, last)) + 1):
        x, y = steps_a.get(k), steps_b.get(k)
        if x is None or y is None:
            continue
        # The action acting at step k answered the state stamped one period and its age before.
        dx = decisions_a.get(_ns(x.header.stamp) - period * (1 + max(x.action_age, 0)))
        dy = decisions_b.get(_ns(y.header.stamp) - period * (1 + max(y.action_age, 0)))
        print(f"{k:4d} age {x.action_age:2d}/{y.action_age:2d} latency {x.action_latency:4.2f}/{y.action_latency:4.2f} "
              f"reward {x.reward:5.2f}/{y.reward:5.2f} x {x.x_position:6.3f}/{y.x_position:6.3f} | "
              f"{describe(dx)} | {describe(dy)}")
    print("first step whose actions differ:", differ)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
