"""Closed-loop simulation: rollouts of a policy under noise, their fates and cost rates, and the
ring's neighbourhood that tells a running closed loop from a diverged one.
"""
