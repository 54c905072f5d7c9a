"""Model bundles: round trip, and clear errors for the wrong environment, variant, or a damaged bundle."""

from __future__ import annotations

import json

import numpy as np
import pytest

from implant_core.bundle import BundleError, ModelBundle


@pytest.fixture
def saved(tmp_path):
    bundle = ModelBundle.random("Walker2d", seed=3, kind="gail")
    bundle.card = {"command": "test", "seed": 3}
    return bundle, bundle.save(tmp_path / "walker")


def test_round_trip_gives_the_same_functions(saved):
    bundle, folder = saved
    loaded = ModelBundle.load(folder, environment="Walker2d", variant="plain")
    obs = np.random.default_rng(0).normal(size=(7, 17))
    actions = np.random.default_rng(1).uniform(-1, 1, (7, 6))
    np.testing.assert_array_equal(loaded.mean_action(obs), bundle.mean_action(obs))
    np.testing.assert_array_equal(loaded.learned_reward(obs, actions), bundle.learned_reward(obs, actions))
    np.testing.assert_array_equal(loaded.state_value(obs), bundle.state_value(obs))
    np.testing.assert_array_equal(loaded.sample_action(obs, np.random.default_rng(2)),
                                  bundle.sample_action(obs, np.random.default_rng(2)))
    assert loaded.kind == "gail" and loaded.card["seed"] == 3
    assert "seed: 3" in (folder / "card.md").read_text()


def test_wrong_environment_or_variant(saved):
    _, folder = saved
    with pytest.raises(BundleError, match="trained on Walker2d, not Hopper"):
        ModelBundle.load(folder, environment="Hopper")
    with pytest.raises(BundleError, match="plain observation, not action_nuisance"):
        ModelBundle.load(folder, variant="action_nuisance")


def test_corrupted_weights(saved):
    _, folder = saved
    weights = folder / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(BundleError, match="checksum"):
        ModelBundle.load(folder)


def test_truncated_weights_with_a_matching_checksum_are_still_refused(saved):
    _, folder = saved
    weights = folder / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    manifest = json.loads((folder / "bundle.json").read_text())
    import hashlib

    manifest["weights_sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()
    (folder / "bundle.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="cannot read"):
        ModelBundle.load(folder)


@pytest.mark.parametrize("missing", ["bundle.json", "weights.safetensors"])
def test_incomplete_bundle(saved, missing):
    _, folder = saved
    (folder / missing).unlink()
    with pytest.raises(BundleError, match=f"incomplete: {missing} is missing"):
        ModelBundle.load(folder)


def test_bad_manifest(saved):
    _, folder = saved
    (folder / "bundle.json").write_text("{not json")
    with pytest.raises(BundleError, match="not valid JSON"):
        ModelBundle.load(folder)


def test_inconsistent_dimensions(saved, tmp_path):
    bundle, _ = saved
    bundle.environment = "Hopper"  # Walker2d-sized networks claimed for Hopper
    folder = bundle.save(tmp_path / "liar")
    with pytest.raises(BundleError, match="dimension"):
        ModelBundle.load(folder)


def test_missing_folder(tmp_path):
    with pytest.raises(BundleError, match="does not exist"):
        ModelBundle.load(tmp_path / "nope")
