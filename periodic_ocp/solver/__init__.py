"""The solve pipeline: the mean (continuation on the Newton or Ipopt back end), the posterior
(selected inversion), the gains, and the staged recipe built on them.
"""
