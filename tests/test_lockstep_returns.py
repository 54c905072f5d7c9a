"""Lockstep behaviour is pinned: short episodes with the shipped bundles give the returns recorded in
tests/data/lockstep_returns.json to the last bit, directly through implant_core and through the nodes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from implant_eval.episode import run_episode

from implant_bringup.run_config import RunConfig
from implant_bringup.stack import InProcessStack
from implant_core.bundle import ModelBundle
from implant_core.perturbations import PerturbationConfig
from tests.conftest import next_domain_id

REPO = Path(__file__).resolve().parents[1]
PINNED = json.loads((REPO / "tests" / "data" / "lockstep_returns.json").read_text())
CASES = PINNED["cases"]


def _label(case: dict) -> str:
    return f"{case['environment']}-{case['method']}-{case['kind']}"


@pytest.mark.parametrize("case", CASES, ids=_label)
def test_a_direct_episode_returns_the_pinned_value(case):
    outcome = run_episode(ModelBundle.load(REPO / "models" / case["bundle"]), case["method"],
                          PerturbationConfig(kind=case["kind"], sigma=case["sigma"], mode=case["mode"],
                                             seed=case["seed"]),
                          seed=case["seed"], budget=PINNED["budget"], horizon=PINNED["horizon"],
                          max_steps=case["max_steps"])
    assert outcome.length == case["length"]
    assert outcome.episode_return.hex() == case["episode_return"]


@pytest.mark.parametrize("case", [c for c in CASES if c["method"] == "implant"][::2], ids=_label)
def test_a_lockstep_run_through_the_nodes_returns_the_pinned_value(case):
    config = RunConfig(environment=case["environment"], method=case["method"],
                       bundle=str(REPO / "models" / case["bundle"]), budget=PINNED["budget"],
                       horizon=PINNED["horizon"], max_episode_steps=case["max_steps"], seed=case["seed"],
                       record=False, perturbation=PerturbationConfig(kind=case["kind"], sigma=case["sigma"],
                                                                       mode=case["mode"], seed=case["seed"]))
    with InProcessStack(config, domain_id=next_domain_id()) as stack:
        result = stack.run_episodes(1)[0]
    assert result.length == case["length"]
    assert float(result.episode_return).hex() == case["episode_return"]
