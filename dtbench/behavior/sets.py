"""The behaviour policy sets dtbench ships (torch-free: study files name them)."""

from __future__ import annotations

from dtbench.errors import UserError

# d4rl-match: medium within ±10% of D4RL's medium return, experts at D4RL's level (the
# default); v1: the first set (medium at 1/3–1/2 of its expert), which seed-study-cpu used
POLICY_SETS = ("d4rl-match", "v1")
DEFAULT_SET = "d4rl-match"


def check_set(policy_set: str) -> str:
    if policy_set not in POLICY_SETS:
        raise UserError(
            f"unknown policy set '{policy_set}': the shipped sets are {', '.join(POLICY_SETS)}"
        )
    return policy_set
