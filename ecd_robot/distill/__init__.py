"""Keeping old tasks: memory selection and experience distillation.

The policy-distillation KL that replays a memory is an update term: `ecd_robot/rl/policy_kl.py`.
"""

# How Eq. 1's KRR term adds up over the original rows (`experience.DistillConfig`): half the
# sum, as the paper writes it, or half the mean. Here, free of torch, for the config to check.
KRR_REDUCTIONS = ("sum", "mean")
