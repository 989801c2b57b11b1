"""
Which samples a source takes by their stamps and positions: tf2's policy, and the cases it misses.

tf2 ignores a transform older than its buffer (``TF_OLD_DATA``) and clears its buffer only when
the clock jumps back. A source here does the same, and a few things more, because a node is fed
by bags played with and without ``/clock`` and by publishers that restart:

- a stamp of zero or less is dropped (``bad_stamp``), never a restart;
- a stamp ahead of the node's clock by more than ``max_ahead_s`` is dropped
  (``ahead_of_clock``); ``max_ahead_s = 0`` turns the check off, for stamps from another clock;
- a position beyond ``max_position_m`` on any axis is dropped (``absurd_position``);
- a sample more than :data:`FORWARD_JUMP_NS` (or :data:`FORWARD_JUMP_STEPS` of the source's
  usual spacing, for a slow source) ahead of the newest is held back until the next samples
  say what it was: continued by :data:`RESUME_RUN_SAMPLES` in a row (a publisher restarted
  after a pause), all are kept; the old stream going on instead (one or two bad stamps, as when
  stamps and clock are not comparable), they are dropped (``jump_ahead``);
- a sample more than :data:`RESTART_JUMP_NS` older than the newest starts a run: when
  :data:`RESTART_RUN_SAMPLES` samples in a row continue it (a bag loop, also a short one), the
  source is cleared and restarts from the run; when the old stream goes on instead, the run's
  samples are dropped (``too_old`` when older than the window, else ``out_of_order``);
- a source silent for :data:`SETTLE_AFTER_S` with samples still held (:meth:`StampPolicy.settle`)
  keeps the ones held ahead (nothing contradicted them) and drops a restart run as above, so
  that the end of a stream is never held back for good.

Smaller steps back are out-of-order samples, dropped by :class:`pose_interp.store.SourceState`
as before. Plain Python, no ROS: the store asks :meth:`StampPolicy.admit` about each sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

NS_PER_S = 1_000_000_000
# A forward step larger than this is held back until the next sample confirms it.
FORWARD_JUMP_NS = NS_PER_S
# ... or larger than this many of the source's usual steps (a 0.5 Hz source is not held back).
FORWARD_JUMP_STEPS = 10
# Samples in a row, ahead by such a jump, that are taken as a resume (a publisher restarted
# after a pause); fewer, followed by the old stream, are dropped (one or two bad stamps).
RESUME_RUN_SAMPLES = 3
# A step back larger than this may be a restart (bag loop); smaller ones are out of order.
RESTART_JUMP_NS = NS_PER_S
# Samples in a row, restarting earlier, that clear the source and become its history.
RESTART_RUN_SAMPLES = 5
# A source silent this long (steady clock, s) settles what it holds back: nothing came to
# contradict a jump ahead (the end of a stream after a pause, or a bag's end), so it is kept;
# a restart run that no further samples continued is dropped. Longer than the steps of any
# source above 0.2 Hz, whose next sample would have said what the held one was, and than a
# loaded machine's pauses between the callbacks of one burst.
SETTLE_AFTER_S = 5.0
# Defaults of the node parameters max_ahead_s and max_position_m (config.NodeConfig).
DEFAULT_MAX_AHEAD_S = 1.0
DEFAULT_MAX_POSITION_M = 1e8

DROP_BAD_STAMP = 'bad_stamp'
DROP_TOO_OLD = 'too_old'
DROP_AHEAD_OF_CLOCK = 'ahead_of_clock'
DROP_JUMP_AHEAD = 'jump_ahead'
DROP_ABSURD_POSITION = 'absurd_position'
DROP_OUT_OF_ORDER = 'out_of_order'
POLICY_DROP_REASONS = (DROP_BAD_STAMP, DROP_TOO_OLD, DROP_AHEAD_OF_CLOCK, DROP_JUMP_AHEAD,
                       DROP_ABSURD_POSITION)

# What admit() says to do with a sample.
PASS = 'pass'  # the usual rules decide (keep it, or drop it as a duplicate / out of order)
DROP = 'drop'  # drop it, for ``reason``
HOLD = 'hold'  # keep it aside, neither kept nor counted yet
KEEP_ALL = 'keep_all'  # keep ``samples`` (a held one and this one), in order
RESTART = 'restart'  # clear the source, then keep ``samples``


@dataclass(frozen=True)
class SampleLimits:
    """The node-level bounds: ``max_ahead_ns`` (0: no check) and ``max_position_m``."""

    max_ahead_ns: int = int(DEFAULT_MAX_AHEAD_S * NS_PER_S)
    max_position_m: float = DEFAULT_MAX_POSITION_M

    @classmethod
    def of(cls, config) -> SampleLimits:
        """The limits of a :class:`pose_interp.config.NodeConfig`."""
        return cls(int(round(config.max_ahead_s * NS_PER_S)), float(config.max_position_m))


@dataclass
class Verdict:
    """
    What to do with one sample (``action``), and what became of samples held before it.

    ``samples`` are ``(t_ns, p, q)`` to keep (``KEEP_ALL``, ``RESTART``); ``late_drops`` are
    ``(reason, detail)`` of held samples given up now, to be counted as drops.
    """

    action: str
    reason: str = ''
    detail: str = ''
    samples: list[tuple] = field(default_factory=list)
    late_drops: list[tuple[str, str]] = field(default_factory=list)


class StampPolicy:
    """The held samples of one source (a lone jump ahead, a restart run) and the rules."""

    def __init__(self) -> None:
        self._ahead: list[tuple] = []
        self._run: list[tuple] = []

    def reset(self) -> None:
        """Forget what is held (the source was cleared)."""
        self._ahead = []
        self._run = []

    @property
    def held(self) -> int:
        """Samples held back, neither kept nor counted yet."""
        return len(self._run) + len(self._ahead)

    def admit(self, t_ns: int, p, q, newest_ns: int | None, window_ns: int, now_ns: int,
              limits: SampleLimits, step_ns: int = 0,
              clock: Callable[[], int] | None = None) -> Verdict:
        """
        Decide about one sample whose values were already checked (finite, unit quaternion).

        Parameters
        ----------
        t_ns : int
            Its stamp.
        p, q : sequences of floats
            Its position and orientation.
        newest_ns : int or None
            The source's newest kept stamp.
        window_ns : int
            The source's window.
        now_ns : int
            The node's clock (0 or less: unknown, no ahead-of-clock check); with ``clock``, a
            recent reading of it (no later than the clock now).
        limits : SampleLimits
        step_ns : int
            The source's usual spacing of samples (0: unknown).
        clock : callable, optional
            A fresh reading of the clock, asked only when the stamp looks ahead of ``now_ns``
            (the node reads its clock for 4 us: once every few milliseconds is enough to let
            the samples that are not near the bound through).
        """
        if t_ns <= 0:
            return Verdict(DROP, DROP_BAD_STAMP, f'stamp t_ns={t_ns} is not positive')
        bound = limits.max_position_m
        if abs(p[0]) > bound or abs(p[1]) > bound or abs(p[2]) > bound:
            return Verdict(DROP, DROP_ABSURD_POSITION,
                           f'position {tuple(p)} beyond max_position_m={bound:g} at t_ns={t_ns}')
        if limits.max_ahead_ns > 0 and now_ns > 0 and t_ns > now_ns + limits.max_ahead_ns:
            if clock is not None:
                now_ns = clock()
        if limits.max_ahead_ns > 0 and now_ns > 0 and t_ns > now_ns + limits.max_ahead_ns:
            return Verdict(DROP, DROP_AHEAD_OF_CLOCK,
                           f'stamp t_ns={t_ns} is {(t_ns - now_ns) / NS_PER_S:.3f} s ahead of '
                           f'the clock (max_ahead_s={limits.max_ahead_ns / NS_PER_S:g})')
        if newest_ns is None:
            return Verdict(PASS)
        sample = (t_ns, p, q)
        if t_ns > newest_ns:
            late = self._give_up_run(newest_ns, window_ns)
            ahead = self._ahead
            if ahead:
                last = ahead[-1][0]
                if t_ns > last:  # the run ahead goes on
                    ahead.append(sample)
                    if len(ahead) < RESUME_RUN_SAMPLES:
                        return Verdict(HOLD, late_drops=late)
                    self._ahead = []  # a resume after a pause: all kept
                    return Verdict(KEEP_ALL, samples=ahead, late_drops=late)
                if t_ns == last:
                    return Verdict(DROP, 'duplicate_stamp', f'stamp t_ns={t_ns} repeated',
                                   late_drops=late)
                late += [self._jump_drop(a, newest_ns) for a in ahead]
                self._ahead = []
            if t_ns - newest_ns > max(FORWARD_JUMP_NS, FORWARD_JUMP_STEPS * step_ns):
                self._ahead = [sample]
                return Verdict(HOLD, late_drops=late)
            return Verdict(PASS, late_drops=late)
        run = self._run
        if run and t_ns > run[-1][0]:
            run.append(sample)
        elif newest_ns - t_ns > RESTART_JUMP_NS:
            late = self._give_up_run(newest_ns, window_ns)
            self._run = [sample]
            return Verdict(HOLD, late_drops=late)
        else:
            return Verdict(PASS)
        if len(run) < RESTART_RUN_SAMPLES:
            return Verdict(HOLD)
        late = [self._jump_drop(a, newest_ns) for a in self._ahead]
        samples = run
        self.reset()
        return Verdict(RESTART, samples=samples, late_drops=late,
                       detail=f'{len(samples)} samples in a row restarted at t_ns='
                       f'{samples[0][0]}, {(newest_ns - samples[0][0]) / NS_PER_S:.3f} s '
                       f'before the newest ({newest_ns})')

    def settle(self, newest_ns: int | None, window_ns: int) -> Verdict:
        """
        What to do with the held samples when no sample came after them (the source is quiet).

        Those held ahead are kept (``KEEP_ALL``, in order): the next samples would have said
        they were bad stamps, and none came. A held restart run is given up (``late_drops``).
        """
        late = self._give_up_run(newest_ns, window_ns) if newest_ns is not None else []
        ahead, self._ahead = self._ahead, []
        return Verdict(KEEP_ALL if ahead else PASS, samples=ahead, late_drops=late)

    def _give_up_run(self, newest_ns: int, window_ns: int) -> list[tuple[str, str]]:
        run, self._run = self._run, []
        late = []
        for t, _, _ in run:
            back_s = (newest_ns - t) / NS_PER_S
            reason = DROP_TOO_OLD if newest_ns - t > window_ns else DROP_OUT_OF_ORDER
            late.append((reason, f'stamp t_ns={t} is {back_s:.3f} s older than the newest '
                                 f'({newest_ns}) and the stream went on'))
        return late

    @staticmethod
    def _jump_drop(ahead: tuple, newest_ns: int) -> tuple[str, str]:
        return (DROP_JUMP_AHEAD, f'stamp t_ns={ahead[0]} was '
                f'{(ahead[0] - newest_ns) / NS_PER_S:.3f} s ahead of the stream and the next '
                'samples did not continue it')
