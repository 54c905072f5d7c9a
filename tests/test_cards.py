"""`implant-train cards`: the table of a folder's bundles is their cards' own figures, and a broken manifest is
named rather than skipped."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from implant_core.bundle import ModelBundle
from implant_training.cards import cards_table

IMPLANT_TRAIN = str(Path(sys.executable).parent / "implant-train")


def _bundle(folder: Path, kind: str, **card) -> None:
    bundle = ModelBundle.random("Hopper", kind=kind)
    bundle.card = card
    bundle.save(folder)


def test_cards_table_has_a_row_per_bundle_from_its_card(tmp_path):
    _bundle(tmp_path / "expert", "expert", seed=0, steps=410_000, training_wall_time_s=20_520.4, commit="0123456789ab",
            evaluation={"return_mean": 3501.26, "return_std": 12.4, "episodes": 10, "seeds": "100..109"})
    _bundle(tmp_path / "seed1" / "gail", "gail", seed=1, steps=1_000_448, training_wall_time_s=1387,
            evaluation={"return_mean": 3157.0, "return_std": 7.0})
    _bundle(tmp_path / "bc", "bc")  # a card without figures: empty cells, not an error
    lines = cards_table(tmp_path).splitlines()
    assert lines[0].startswith("| bundle | kind |") and len(lines) == 2 + 3
    assert lines[2] == "| `bc` | bc | plain |  |  |  |  |  |"
    assert lines[3] == ("| `expert` | expert | plain | 0 | 410,000 | 5.7 h | 3501 ± 12 (10 episodes, seeds 100..109) "
                        "| 0123456 |")
    assert lines[4] == "| `seed1/gail` | gail | plain | 1 | 1,000,448 | 23 min | 3157 ± 7 |  |"


def test_cards_command_writes_the_table_and_names_what_it_cannot_read(tmp_path):
    _bundle(tmp_path / "models" / "gail", "gail", seed=0, steps=500_000)
    out = tmp_path / "models" / "cards.md"
    done = subprocess.run([IMPLANT_TRAIN, "cards", str(tmp_path / "models"), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "| `gail` | gail | plain | 0 | 500,000 |" in out.read_text() and "cards.md: 1 bundle\n" in done.stdout

    (tmp_path / "models" / "broken").mkdir()
    (tmp_path / "models" / "broken" / "bundle.json").write_text('{"kind": "gail", ')
    broken = subprocess.run([IMPLANT_TRAIN, "cards", str(tmp_path / "models")], capture_output=True, text=True,
                            timeout=120)
    assert broken.returncode == 2 and "broken/bundle.json: not a readable bundle manifest" in broken.stderr
    empty = subprocess.run([IMPLANT_TRAIN, "cards", str(tmp_path / "nothing")], capture_output=True, text=True,
                           timeout=120)
    assert empty.returncode == 2 and "no folder" in empty.stderr


def test_card_evaluations_clip_the_action_as_the_stack_does_and_old_cards_are_evaluated_again(tmp_path):
    """A TRPO or BC policy's mean can lie outside the actuators' range: the card scores it clipped, as the planner's
    `policy` method runs it, and `implant-train evaluate-cards` brings cards made unclipped to the same figure."""
    import dataclasses

    import numpy as np
    from implant_eval.episode import run_episode

    from implant_core.perturbations import PerturbationConfig
    from implant_training.cards import reevaluate_cards
    from implant_training.common import evaluate_policy_fn
    from implant_training.export import evaluate_bundle

    bundle = ModelBundle.random("HalfCheetah", kind="gail", seed=3)
    mean_net = bundle.policy.mean_net
    bundle.policy = dataclasses.replace(bundle.policy, mean_net=dataclasses.replace(
        mean_net, weights=[*mean_net.weights[:-1], 30.0 * mean_net.weights[-1]]))
    obs = np.random.default_rng(0).normal(size=(32, bundle.normalizer.mean.shape[0]))
    assert np.abs(bundle.mean_action(obs)).max() > 2.0  # well outside HalfCheetah's [-1, 1]
    steps, seeds = 60, (100, 101)
    stack = [run_episode(bundle, "policy", PerturbationConfig(kind="none", sigma=0.0, seed=s), seed=s,
                         max_steps=steps).episode_return for s in seeds]
    card = evaluate_bundle(bundle, episodes=2, seed=100, max_steps=steps)
    assert card["returns"] == [round(r, 1) for r in stack] and card["action"] == "clipped"
    # Unclipped, Gymnasium charges the control cost on the action as given: another figure.
    _, _, unclipped = evaluate_policy_fn(bundle.mean_action, "HalfCheetah", 2, 100, max_steps=steps)
    assert all(u < s - 1.0 for u, s in zip(unclipped, stack)), (unclipped, stack)

    # A card from before: evaluated again in place, the weights untouched, the old figure kept beside.
    bundle.card = {"seed": 0, "evaluation": {"return_mean": float(np.mean(unclipped)), "episodes": 2,
                                             "seeds": "100..101"}}
    bundle.save(tmp_path / "halfcheetah" / "gail")
    expert = ModelBundle.random("HalfCheetah", kind="expert")
    expert.card = {"evaluation": {"return_mean": 1.0, "episodes": 2, "seeds": "100..101"}}  # squashed: left alone
    expert.save(tmp_path / "halfcheetah" / "expert")
    weights = (tmp_path / "halfcheetah" / "gail" / "weights.safetensors").read_bytes()
    changed = reevaluate_cards(tmp_path / "halfcheetah", "implant-train evaluate-cards halfcheetah", max_steps=steps,
                               progress=False)
    assert [(folder.name, after) for folder, _, after in changed] == [("gail", round(float(np.mean(stack)), 1))]
    again = ModelBundle.load(tmp_path / "halfcheetah" / "gail")
    evaluation = again.card["evaluation"]
    assert evaluation["return_mean_unclipped"] == float(np.mean(unclipped)) and evaluation["action"] == "clipped"
    assert evaluation["rerun"]["command"] == "implant-train evaluate-cards halfcheetah"
    assert (tmp_path / "halfcheetah" / "gail" / "weights.safetensors").read_bytes() == weights
    assert "return_mean_unclipped" in (tmp_path / "halfcheetah" / "gail" / "card.md").read_text()
    assert reevaluate_cards(tmp_path / "halfcheetah", "again", max_steps=steps, progress=False) == []
    assert ModelBundle.load(tmp_path / "halfcheetah" / "expert").card["evaluation"]["return_mean"] == 1.0
