"""Feedback control from a solved ring: the feedback law, the policies a simulation runs, and
the receding-horizon policy that ends in the ring's cost-to-go.
"""
