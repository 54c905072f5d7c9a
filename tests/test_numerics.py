"""Portable numerics (implant_core.numerics): exact GEMMs, fixed elementary functions, and the same bits under every
BLAS kernel and SIMD path this machine can be forced to use, each in a subprocess (tests/numerics_fingerprint.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from implant_core import numerics
from implant_core.bundle import ModelBundle
from implant_core.networks import MLP, resolve_numerics

REPO = Path(__file__).resolve().parents[1]
FINGERPRINT = REPO / "tests" / "numerics_fingerprint.py"


FLAGS = numerics.cpu_info()[1]
# Only kernels this CPU can execute: forcing one it lacks the instructions for kills the process.
KERNELS = [kernel for kernel, needs in (("Prescott", "sse3"), ("Sandybridge", "avx"), ("Haswell", "avx2"),
                                        ("SkylakeX", "avx512f")) if needs in FLAGS or kernel == "Prescott"]
VARIANTS = [f"OPENBLAS_CORETYPE={kernel}" for kernel in KERNELS] + (
    ["NPY_DISABLE_CPU_FEATURES=X86_V3 X86_V4"] if "avx2" in FLAGS else [])


def _fingerprint(variant: str = "", *args: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("OPENBLAS_CORETYPE", None)
    if variant:
        name, _, value = variant.partition("=")
        env[name] = value
    done = subprocess.run([sys.executable, str(FINGERPRINT), *args], capture_output=True, text=True, env=env,
                          cwd=REPO, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)


@pytest.fixture(scope="module")
def reference() -> dict[str, str]:
    return _fingerprint()


@pytest.mark.parametrize("variant", VARIANTS)
def test_networks_and_episodes_do_not_depend_on_the_blas_kernel_or_numpys_simd_paths(reference, variant):
    assert _fingerprint(variant) == reference


def test_networks_do_not_depend_on_the_c_librarys_fma_variants(reference):
    # glibc picks FMA variants of sin/cos/exp/pow by CPU; the networks use none of them. MuJoCo's own stepping
    # does, so episodes may differ here (docs/results.md, "What reproduces where").
    got = _fingerprint("GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA", "portable", "--networks-only")
    assert got == {key: value for key, value in reference.items() if key in got}


def test_the_check_catches_machine_dependent_numerics():
    # The same comparison fails for the native float32 path: what the variants above guard against.
    other = next(variant for variant in VARIANTS if "Prescott" in variant)
    assert _fingerprint(other, "native", "--networks-only") != _fingerprint("", "native", "--networks-only")


@pytest.mark.parametrize("inner", [3, 11, 100, 256, 1000])
def test_a_layer_is_the_exact_integer_product_of_its_grids(inner):
    rng = np.random.default_rng(inner)
    w = rng.normal(size=(inner, 40)) * np.logspace(-3, 2, 40)  # columns of very different sizes
    x = rng.normal(size=(30, inner)) * np.logspace(-4, 3, 30)[:, None]
    x[3] = 0.0  # an all-zero row
    bias = rng.normal(size=40)
    layer = numerics.ExactLinear(w, bias)
    xi, row_units = layer.grid(x)
    assert np.abs(xi).max() <= 2 ** layer.bits and np.abs(layer.integers).max() <= 2 ** layer.bits
    exact = xi.astype(np.int64) @ layer.integers.astype(np.int64)  # no rounding in int64
    assert np.abs(exact).max() <= 2 ** 53
    expected = exact.astype(np.float64) * row_units * layer.unit + bias
    assert np.array_equal(layer(x), expected)
    np.testing.assert_allclose(layer(x), x @ w + bias, rtol=0, atol=2e-6 * np.abs(x @ w).max() + 1e-12)


@pytest.mark.parametrize("name", ["hopper/gail", "walker2d/expert"])
def test_a_rows_result_does_not_depend_on_the_rest_of_its_batch(name):
    bundle = ModelBundle.load(REPO / "models" / name)
    obs = np.random.default_rng(0).normal(0.0, 2.0, (17, bundle.normalizer.mean.shape[0]))
    batched = bundle.mean_action(obs)
    assert all(np.array_equal(batched[i], bundle.mean_action(obs[i:i + 1])[0]) for i in range(len(obs)))
    if bundle.reward is not None:
        actions = np.random.default_rng(1).uniform(-1, 1, (17, bundle.policy.action_dim))
        rewards = bundle.learned_reward(obs, actions)
        assert all(rewards[i] == bundle.learned_reward(obs[i:i + 1], actions[i:i + 1])[0] for i in range(17))


@pytest.mark.parametrize("name", ["hopper/gail", "halfcheetah/gail", "walker2d/expert"])
def test_portable_and_native_numerics_compute_the_same_networks(name):
    bundle = ModelBundle.load(REPO / "models" / name)
    obs = np.random.default_rng(0).normal(0.0, 2.0, (64, bundle.normalizer.mean.shape[0]))
    portable = bundle.mean_action(obs)
    bundle.use_numerics("native")
    np.testing.assert_allclose(bundle.mean_action(obs), portable, rtol=0, atol=2e-5)
    assert bundle.numerics == "native"


def test_elementary_functions_are_accurate():
    x = np.linspace(-30.0, 30.0, 200001)
    assert np.abs(numerics.tanh(x) - np.tanh(x)).max() < 2e-9
    assert numerics.tanh(np.zeros(1))[0] == 0.0 and numerics.exp(np.zeros(1))[0] == 1.0
    e = np.linspace(-700.0, 700.0, 200001)
    assert np.abs(numerics.exp(e) / np.exp(e) - 1).max() < 3e-9
    s = np.linspace(-700.0, 50.0, 200001)
    assert np.abs(numerics.softplus(s) / np.logaddexp(0.0, s) - 1).max() < 3e-9
    positive = np.exp(np.linspace(-300.0, 300.0, 20001))
    assert np.abs(numerics.log(positive) - np.log(positive)).max() < 1e-12
    np.testing.assert_array_equal(numerics.powers(0.99, 4), [1.0, 0.99, 0.99 * 0.99, 0.99 * 0.99 * 0.99])
    z = np.array([-5.0, 0.0, 5.0])
    np.testing.assert_array_equal(numerics.logistic_grid(z.copy(), 20),
                                  np.rint(2.0 ** 20 / (1.0 + numerics.exp2(z))))


def test_an_mlp_computes_what_torch_would_to_float32_precision():
    rng = np.random.default_rng(0)
    weights = [rng.normal(0, 0.5, (16, 5)), rng.normal(0, 0.3, (16, 16)), rng.normal(0, 0.3, (2, 16))]
    biases = [rng.normal(0, 0.1, 16), rng.normal(0, 0.1, 16), rng.normal(0, 0.1, 2)]
    x = rng.normal(size=(9, 5))
    for activation, f in (("tanh", np.tanh), ("relu", lambda v: np.maximum(v, 0.0))):
        w32 = [np.asarray(w, np.float32).astype(np.float64) for w in weights]
        b32 = [np.asarray(b, np.float32).astype(np.float64) for b in biases]
        h = x
        for i, (w, b) in enumerate(zip(w32, b32)):
            h = h @ w.T + b
            h = f(h) if i < 2 else h
        np.testing.assert_allclose(MLP(weights, biases, activation)(x), h, rtol=0, atol=1e-5)


def test_runs_default_to_portable_numerics_in_lockstep_and_native_in_real_time():
    assert resolve_numerics("auto", realtime=False) == "portable"
    assert resolve_numerics("auto", realtime=True) == "native"
    assert resolve_numerics("native", realtime=False) == "native"
    with pytest.raises(ValueError, match="numerics must be one of"):
        resolve_numerics("fast", realtime=False)


def test_the_platform_record_names_cpu_blas_and_versions():
    record = numerics.platform()
    assert {"cpu", "cpu_flags", "blas", "libc", "numpy", "mujoco", "python"} <= set(record)
    assert record["numpy"] == np.__version__
    record["cpu"] = "changed"  # a copy: the cached record stays as it was
    assert numerics.platform()["cpu"] != "changed"
