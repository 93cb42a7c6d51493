"""The baselines the ring is compared with.

* :mod:`.lmdp`: the average-cost linearly-solvable MDP on a 2-D grid (``solve_lmdp``);
* :mod:`.ddp`: finite-horizon DDP with Crocoddyl, an optional extra (``solve_horizon``,
  ``solve_attached_constraint``);
* :mod:`.transcription`: periodic direct transcription with Ipopt (``solve_transcription``);
* :mod:`.run`: ``TrajectoryRun``, the result of a DDP or transcription run.
"""
