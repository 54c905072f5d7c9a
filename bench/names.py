"""The benchmarks' command-line names: the environments, methods and settings as implant-run and implant-eval spell
them (any case; ``GAIL`` is the policy, ``motor 0.2`` and ``motor:0.2`` the same setting), refused in one line."""

from __future__ import annotations

import argparse

from implant_bringup.run_config import METHOD_ALIASES
from implant_core.envs import canonical_env_name
from implant_core.perturbations import PerturbationConfig


def environment(text: str) -> str:
    """An argparse type: ``hopper`` -> ``Hopper``."""
    try:
        return canonical_env_name(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def method(text: str) -> str:
    """An argparse type: implant-run's method name from implant-run's or implant-eval's (``GAIL`` -> ``policy``)."""
    if text.lower() not in METHOD_ALIASES:
        raise argparse.ArgumentTypeError(
            f"unknown method {text!r}; methods: {', '.join(sorted(set(METHOD_ALIASES.values())))} "
            "(implant-eval's IMPLANT, GAIL and GAIL-Reward-Only too; any case)")
    return METHOD_ALIASES[text.lower()]


def setting(text: str) -> PerturbationConfig:
    """An argparse type: a perturbation from ``motor:0.2``, ``motor 0.2``, ``clean``, ``state_nuisance (train)``."""
    try:
        return PerturbationConfig.parse(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
