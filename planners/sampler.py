"""PrefilterSampler: OMPL samples drawn in batches and pruned by the network (the paper's 2.4)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from armfilter.network import Prefilter

from .clock import SearchClock, timed
from .config import SamplerConfig
from .ompl_compat import StateSampler, read_state, write_state


class UniformSampler(StateSampler):
    """Uniform samples from a numpy generator seeded per setup: OMPL's own generator can be
    seeded only once per process, so with it a run's samples depend on every run before it.
    With this sampler the same seed gives the same samples (and, for RRT-Connect with the same
    validity answers, the same tree) whatever ran before, and modes compare on paired runs."""

    BLOCK = 128

    def __init__(self, space, lower, upper, seed: int | tuple = 0, clock: SearchClock | None = None):
        super().__init__(space)
        self.clock = clock or SearchClock()
        self.lower, self.upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        self.rng = np.random.default_rng(seed)  # an int or a tuple of ints (numpy's SeedSequence)
        self._block: list[list[float]] = []

    @timed("samples")
    def sampleUniform(self, state) -> None:
        if not self._block:
            self._block = self.rng.uniform(self.lower, self.upper, size=(self.BLOCK, len(self.lower))).tolist()[::-1]
        write_state(state, self._block.pop())

    @timed("samples")
    def sampleUniformNear(self, state, near, distance) -> None:
        centre = np.array(read_state(near, len(self.lower)))
        write_state(state, np.clip(centre + self.rng.uniform(-distance, distance, len(centre)), self.lower, self.upper))

    @timed("samples")
    def sampleGaussian(self, state, mean, std_dev) -> None:
        centre = np.array(read_state(mean, len(self.lower)))
        write_state(state, np.clip(centre + self.rng.normal(0.0, std_dev, len(centre)), self.lower, self.upper))


@dataclass
class Switch:
    """Whether the network takes part in sampling, shared by a setup's PrefilterSamplers (OMPL
    allocates them lazily, during a solve, so they cannot be switched one by one beforehand)."""
    on: bool = True


@dataclass
class SamplerStats:
    refills: int = 0
    drawn: int = 0
    """Candidates drawn for refills."""
    pruned: int = 0
    """Candidates dropped because the network predicted a collision."""
    served: int = 0
    served_uniform: int = 0
    """Samples handed out from the plain uniform fraction."""
    predicted: int = 0
    """States the network predicted (candidates, segment points, near and Gaussian draws)."""
    passage: int = 0
    """Narrow-passage samples found (the bridge and gaussian strategies)."""
    served_states: list = field(default_factory=list)
    """With record=True: every (state, source) handed to OMPL; source is "queue" (a refill),
    "uniform" (the plain uniform fraction or a fallback) or "local" (near and Gaussian draws)."""


class PrefilterSampler(StateSampler):
    """Options in a SamplerConfig (`config`). Per refill: `batch` uniform states, one batched prediction, drop those with any predicted
    depth above `threshold`; for each survivor predict `segment_points` states on the straight
    joint-space segment towards `goal`, score it by the sum of positive predicted depths, and
    queue the `keep` best. `sampleUniform` pops the queue; a fraction `uniform_fraction` of
    samples is plain uniform, so the sampler's support stays the whole space (probabilistic
    completeness). `sampleUniformNear` and `sampleGaussian` draw `local_batch` candidates and
    return the first one predicted free (or, if none is, the least colliding).

    Defaults are measured on MotionBenchMaker problems with RRT-Connect on a 2-core CPU: a
    batch of 256 and no segment scoring (segment_points=0: the survivors are queued in the
    order drawn) cost least; the paper's N = 1024 with M = 8 segment points took 2-8x longer
    there (each refill costs more than the exact checks it saves). threshold defaults to the
    model's (armfilter.training.evaluate.choose_threshold on validation data).
    """

    def __init__(self, space, prefilter: Prefilter, goal, lower, upper, config: SamplerConfig = SamplerConfig(),
                 seed: int | tuple = 0, switch: Switch | None = None, clock: SearchClock | None = None):
        super().__init__(space)
        self.clock = clock or SearchClock()
        self.prefilter, self.goal = prefilter, np.asarray(goal, dtype=np.float64)
        self.lower, self.upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        self.config = config
        self.threshold = prefilter.threshold if config.threshold is None else config.threshold
        self.rng = np.random.default_rng(seed)
        self.queue: list[np.ndarray] = []
        self.stats = SamplerStats()
        self.switch = switch or Switch()
        self.uniform = UniformSampler(space, lower, upper, seed)
        """Serves every sample while the switch is off: the samples are then a UniformSampler's
        with the same seed, the ones an exact mode's setup draws."""

    # ---------------------------------------------------------------- batches
    def _predict_max(self, states: np.ndarray) -> np.ndarray:
        self.stats.predicted += len(states)
        return self.prefilter.predict(states).max(axis=1)

    def refill(self) -> None:
        """Queue up to `keep` candidates of a fresh batch, best first: with the "prune" strategy
        the predicted-free ones (ranked by their segment towards the goal when segment_points > 0);
        with "bridge" and "gaussian" first the narrow-passage samples their pairs find, then
        predicted-free ones. One batched prediction decides a refill (two with segment scoring)."""
        s = self.stats
        s.refills += 1
        if self.config.strategy == "prune":
            candidates = self.rng.uniform(self.lower, self.upper, size=(self.config.batch, len(self.lower)))
            s.drawn += len(candidates)
            free = candidates[self._predict_max(candidates) <= self.threshold]
            s.pruned += self.config.batch - len(free)
            self.queue = list(self._ranked(free)[::-1])  # pop() takes the best first
            return
        found, free = self._passage_samples()
        self.queue = list(np.concatenate([found, free])[: self.config.keep][::-1])

    def _ranked(self, free: np.ndarray) -> np.ndarray:
        """The `keep` best of the predicted-free states: by the summed positive predicted depth of
        `segment_points` states on their straight segment to the goal (drawn order without)."""
        if len(free) == 0 or self.config.segment_points == 0:
            return free[: self.config.keep]
        steps = np.arange(1, self.config.segment_points + 1)[:, None, None] / (self.config.segment_points + 1)
        points = free[None] + (self.goal - free)[None] * steps  # (M, S, dof)
        depth = self._predict_max(points.reshape(-1, len(self.lower))).reshape(self.config.segment_points, len(free))
        score = np.clip(depth, 0.0, None).sum(axis=0)
        return free[np.argsort(score, kind="stable")[: self.config.keep]]

    def _passage_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(narrow-passage samples, other predicted-free states) from batch / 3 pairs (x, y), y a
        Gaussian step of `spread` rad per joint from x, and their midpoints, predicted in one call.
        bridge: the midpoint when x and y are predicted colliding and it is predicted free;
        gaussian: the free one of a pair where exactly one is predicted colliding."""
        s, dof = self.stats, len(self.lower)
        n = max(self.config.batch // 3, 1)
        x = self.rng.uniform(self.lower, self.upper, size=(n, dof))
        y = np.clip(x + self.rng.normal(0.0, self.config.spread, size=(n, dof)), self.lower, self.upper)
        mid = (x + y) / 2
        s.drawn += 3 * n
        depth = self._predict_max(np.concatenate([x, y, mid])).reshape(3, n)
        hit = depth > self.threshold
        if self.config.strategy == "bridge":
            found = mid[hit[0] & hit[1] & ~hit[2]]
        else:
            found = np.concatenate([x[~hit[0] & hit[1]], y[hit[0] & ~hit[1]]])
        free = np.concatenate([x[~hit[0]], y[~hit[1]]])
        s.pruned += int(hit[0].sum() + hit[1].sum())
        s.passage += len(found)
        return found, free

    def _serve(self, state, values: np.ndarray, source: str) -> None:
        write_state(state, values)
        self.stats.served += 1
        self.stats.served_uniform += source == "uniform"
        if self.config.record:
            self.stats.served_states.append((values.copy(), source))

    def _first_free(self, candidates: np.ndarray) -> np.ndarray:
        depth = self._predict_max(candidates)
        free = np.flatnonzero(depth <= self.threshold)
        return candidates[free[0]] if len(free) else candidates[int(np.argmin(depth))]

    # ---------------------------------------------------------------- OMPL's interface
    @timed("samples")
    def sampleUniform(self, state) -> None:
        if not self.switch.on:
            self.uniform.sampleUniform(state)
            return
        if self.rng.random() < self.config.uniform_fraction:
            self._serve(state, self.rng.uniform(self.lower, self.upper), "uniform")
            return
        if not self.queue:
            self.refill()
        if self.queue:
            self._serve(state, self.queue.pop(), "queue")
        else:  # the network saw no free state in a whole batch: fall back to uniform
            self._serve(state, self.rng.uniform(self.lower, self.upper), "uniform")

    @timed("samples")
    def sampleUniformNear(self, state, near, distance) -> None:
        if not self.switch.on:
            self.uniform.sampleUniformNear(state, near, distance)
            return
        centre = np.array(read_state(near, len(self.lower)))
        candidates = np.clip(centre + self.rng.uniform(-distance, distance, size=(self.config.local_batch, len(centre))),
                             self.lower, self.upper)
        self._serve(state, self._first_free(candidates), "local")

    @timed("samples")
    def sampleGaussian(self, state, mean, std_dev) -> None:
        if not self.switch.on:
            self.uniform.sampleGaussian(state, mean, std_dev)
            return
        centre = np.array(read_state(mean, len(self.lower)))
        candidates = np.clip(centre + self.rng.normal(0.0, std_dev, size=(self.config.local_batch, len(centre))),
                             self.lower, self.upper)
        self._serve(state, self._first_free(candidates), "local")
