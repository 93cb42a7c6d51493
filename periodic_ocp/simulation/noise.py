"""The rollouts' noise: every rollout draws from a stream of its own.

Rollout r (its global index: a shard's ``first_rollout`` plus its row in the shard) draws its
standard normal noise from ``np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(r,)))``,
which is the stream of ``np.random.SeedSequence(seed).spawn(r + 1)[r]``, in the order step,
sub-step, control component. Its noise therefore depends on the seed and r alone: not on how many
rollouts run beside it, nor on how a batch of rollouts is cut into shards and over how many
workers they run.

The draws come in blocks of steps, one call per running rollout per block, the block's size set
by memory (at most :data:`BLOCK_STEPS` steps and :data:`NOISE_BLOCK_BYTES`, or an eighth of the
available memory if less; at least one step). numpy's Generator draws the same numbers as T then
T' draws as it does as T + T' draws at once (its standard normals are the ziggurat's, with no
value held back between calls; ``tests/test_rollout_shards.py`` checks it), so the block size
never changes a rollout's noise.

A run without a seed (``seed=None``) draws fresh entropy once (:func:`run_seed`), and that number
is the run's seed: recorded in :attr:`periodic_ocp.simulation.rollouts.Rollouts.seed`, it
reproduces the run.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from ..memory import available_bytes
from ..validation import validate_seed

NOISE_BLOCK_BYTES = 32 * 2 ** 20  # the most a block of noise holds
# The most steps a block holds: a block of a fixed number of steps (beyond that many) keeps a
# run's memory independent of its length, and 64 steps spread a stream's cost per block (about
# 5 microseconds) to under a tenth of a microsecond a rollout and step.
BLOCK_STEPS = 64
# The memory of one rollout's stream between blocks (two 128-bit Python ints and their list
# slots, about 100 bytes measured), counted with a margin.
STREAM_BYTES = 160


def run_seed(seed) -> int:
    """The run's seed: ``seed`` itself (an integer >= 0, InputError ``seed`` otherwise), or for
    None fresh entropy from the operating system (``np.random.SeedSequence().entropy``, a
    128-bit integer), which then reproduces the run."""
    seed = validate_seed(seed)
    return int(np.random.SeedSequence().entropy) if seed is None else seed


def rollout_stream(seed: int, rollout: int) -> np.random.Generator:
    """The generator of global rollout ``rollout``'s noise under ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(rollout),)))


class RolloutNoise:
    """The standard normal draws (R, substeps, m) of each step for global rollouts
    ``first .. first + R - 1`` over ``steps`` steps, each rollout's from its own stream
    (:func:`rollout_stream`).

    Between blocks a stream is kept as its PCG64 state alone (two integers, not a Generator
    object of about a kilobyte): one generator is set to a rollout's state, draws its block and
    gives the state back, which continues the stream exactly. ``zero``: the noise is switched off
    (a noise scale of 0): the draws are zeros and no stream is made, which gives the same states
    as drawing would (0 times a finite draw is 0). ``block_bytes``: the most a block holds
    (default :data:`NOISE_BLOCK_BYTES`, or an eighth of the available memory if less); whatever
    it is, each rollout's numbers are the same.
    """

    def __init__(self, seed: int, first: int, R: int, m: int, substeps: int, steps: int, *, zero: bool = False,
                 block_bytes: Optional[int] = None):
        self.steps = steps
        self.start = 0  # the first step of the block held
        if zero:
            self.block_steps = steps  # one block of zeros serves every step
            self.block = np.zeros((R, 1, substeps, m))
            self.states = None
            return
        if block_bytes is None:
            have = available_bytes()
            block_bytes = NOISE_BLOCK_BYTES if have is None else min(NOISE_BLOCK_BYTES, have // 8)
        self.block_steps = max(1, min(steps, BLOCK_STEPS, int(block_bytes) // max(1, R * substeps * m * 8)))
        self.block = np.empty((R, self.block_steps, substeps, m))
        self.start = -self.block_steps  # no block drawn yet
        self.bits = np.random.PCG64(0)
        self.generator = np.random.Generator(self.bits)
        self.states, self.incs = [], []
        for r in range(R):
            # the bit generator of rollout_stream(seed, first + r) (default_rng's is PCG64), without its Generator
            words = np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(first + r,))).state["state"]
            self.states.append(words["state"])
            self.incs.append(words["inc"])
        self.template = {"bit_generator": "PCG64", "state": {"state": 0, "inc": 0}, "has_uint32": 0, "uinteger": 0}

    def draws(self, k: int, alive: np.ndarray) -> np.ndarray:
        """Step k's draws (R, substeps, m), a view into the block (valid until the next block is
        drawn); the steps must be asked for in order. The rows of the rollouts not ``alive`` (R,)
        are left as they were: an ended rollout draws no more."""
        if self.states is None:
            return self.block[:, 0]
        if k >= self.start + self.block_steps:
            self.start = k
            self._fill(min(self.block_steps, self.steps - k), alive)
        return self.block[:, k - self.start]

    def _fill(self, size: int, alive: np.ndarray) -> None:
        """The next ``size`` steps' draws of every ``alive`` rollout, each from its stream's state."""
        template, words = self.template, self.template["state"]
        for r in np.flatnonzero(alive).tolist():
            words["state"], words["inc"] = self.states[r], self.incs[r]
            self.bits.state = template
            # standard normals use whole 64-bit words: no half word is left over between blocks
            self.generator.standard_normal(out=self.block[r, :size])
            self.states[r] = self.bits.state["state"]["state"]
