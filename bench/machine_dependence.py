"""Which parts of a step depend on the machine: each computed in a subprocess per variant this CPU can be forced
into, and compared bit for bit with the same computation in a plain process.

    .venv/bin/python bench/machine_dependence.py

Variants: OpenBLAS's kernels (``OPENBLAS_CORETYPE``: what another CPU's numpy would pick), numpy without its AVX2
dispatch (``NPY_DISABLE_CPU_FEATURES``: an older CPU's ufunc paths), glibc's non-FMA libm (``GLIBC_TUNABLES``: a
CPU without AVX2 and FMA, such as Sandy/Ivy Bridge), and MuJoCo's batch on one thread instead of two. Components:
BLAS products, numpy's transcendental ufuncs, the C library's libm called directly, numpy's random normals,
MuJoCo stepping (one simulation, and ``mujoco.batch``), and this project's portable networks and episodes
(tests/numerics_fingerprint.py). docs/results.md ("What reproduces where") has a run's table.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:12]


def components(mujoco_threads: int) -> dict[str, str]:
    import mujoco
    import mujoco.batch

    from implant_core.envs import Environment, Simulation

    rng = np.random.default_rng(0)
    x64 = rng.normal(0.0, 3.0, 100_000)
    x32 = x64.astype(np.float32)
    a, b = rng.normal(size=(20, 100)), rng.normal(size=(100, 100))
    out = {
        "BLAS sgemm (float32 x @ w)": digest(a.astype(np.float32) @ b.astype(np.float32)),
        "BLAS dgemm (float64 x @ w)": digest(a @ b),
        "BLAS dgemv (float64 v @ m)": digest(np.arange(50.0) @ rng.normal(size=(50, 20))),
        "numpy sum (pairwise)": digest(np.sum(rng.normal(size=(1000, 7)), axis=-1)),
    }
    for name in ("tanh", "exp", "log1p", "sin"):
        f = getattr(np, name)
        arg64, arg32 = (np.abs(x64), np.abs(x32)) if name == "log1p" else (x64, x32)
        out[f"numpy {name} float64"] = digest(f(arg64))
        out[f"numpy {name} float32"] = digest(f(arg32))
    out["numpy logaddexp float64"] = digest(np.logaddexp(0.0, x64))
    out["numpy power float64"] = digest(np.power(0.99, np.abs(x64)))
    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    for name in ("sin", "cos", "exp", "pow"):
        f = getattr(libm, name)
        f.restype = ctypes.c_double
        f.argtypes = [ctypes.c_double] * (2 if name == "pow" else 1)
        out[f"libm {name}"] = digest([f(abs(v), 0.37) if name == "pow" else f(v) for v in x64[:20_000]])
    generator = np.random.default_rng(5)
    out["numpy random normals"] = digest(generator.standard_normal(100_000),
                                         generator.standard_normal(100_000, dtype=np.float32))
    for env_name in ("Hopper", "Walker2d"):
        env = Environment.named(env_name)
        sim = Simulation(env, seed=3)
        sim.reset()
        actions = np.random.default_rng(1).uniform(env.action_low, env.action_high, (300, env.nu))
        states = []
        for action in actions:
            if sim.step(action).terminated:
                sim.reset()
            states.append(np.concatenate((sim.qpos, sim.qvel)))
        out[f"MuJoCo {env_name} stepping"] = digest(states)
        batch = mujoco.batch.Batch(env.model, nsim=20, nthread=mujoco_threads)
        qpos, qvel, ctrl = batch.bind("qpos"), batch.bind("qvel"), batch.bind("ctrl")
        batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        qpos[:], qvel[:] = sim.qpos, sim.qvel
        batch.forward()
        states = []
        for t in range(50):
            ctrl[:] = np.random.default_rng(t).uniform(env.action_low, env.action_high, (20, env.nu))
            try:
                batch.step(nstep=env.spec.frame_skip)
            except mujoco.batch.SimulationError:
                pass
            states.append(np.concatenate((qpos, qvel), axis=1))
        out[f"mujoco.batch {env_name} (20 simulations)"] = digest(states)
    sys.path.insert(0, str(REPO / "tests"))
    from numerics_fingerprint import fingerprint

    def select(prints: dict[str, str], episodes: bool) -> str:
        chosen = {k: v for k, v in prints.items() if ("episode" in k) == episodes}
        return hashlib.sha256(json.dumps(chosen).encode()).hexdigest()[:12]

    portable, native = fingerprint("portable"), fingerprint("native")
    out["implant networks, portable"] = select(portable, episodes=False)
    out["implant episodes, portable"] = select(portable, episodes=True)
    out["implant networks, native"] = select(native, episodes=False)
    out["implant episodes, native"] = select(native, episodes=True)
    return out


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--components":
        print(json.dumps(components(int(sys.argv[2]))))
        return
    from implant_core.numerics import cpu_info

    flags = cpu_info()[1]
    variants = {"OpenBLAS Prescott": ({"OPENBLAS_CORETYPE": "Prescott"}, 2)}
    if "avx" in flags:
        variants["OpenBLAS Sandybridge"] = ({"OPENBLAS_CORETYPE": "Sandybridge"}, 2)
    if "avx2" in flags:
        variants["OpenBLAS Haswell"] = ({"OPENBLAS_CORETYPE": "Haswell"}, 2)
        variants["numpy without AVX2"] = ({"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4"}, 2)
    if "avx512f" in flags:
        variants["OpenBLAS SkylakeX"] = ({"OPENBLAS_CORETYPE": "SkylakeX"}, 2)
    variants["glibc without FMA"] = ({"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA"}, 2)
    variants["MuJoCo batch, 1 thread"] = ({}, 1)

    def run(extra: dict[str, str], threads: int) -> dict[str, str]:
        env = {**os.environ, **extra}
        done = subprocess.run([sys.executable, __file__, "--components", str(threads)], capture_output=True,
                              text=True, env=env, check=True, cwd=REPO)
        return json.loads(done.stdout)

    reference = run({}, 2)
    results = {name: run(extra, threads) for name, (extra, threads) in variants.items()}
    from implant_core.numerics import platform

    print(f"reference: this machine as it is ({json.dumps(platform())}); 'differs' = other bits than the reference")
    header = f"| component | {' | '.join(results)} |"
    print(header)
    print("|" + "---|" * (len(results) + 1))
    for component in reference:
        cells = ["differs" if results[name][component] != reference[component] else "same" for name in results]
        print(f"| {component} | {' | '.join(cells)} |")


if __name__ == "__main__":
    main()
