"""Studies of many solves or rollouts: the free period, the robustness under perturbations and
the comparisons with long-horizon DDP, attached ends and transcription.
"""
