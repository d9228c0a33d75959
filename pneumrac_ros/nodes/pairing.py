"""Which state a controller computes with which input, and which stamps continue a run.

- :class:`TimeBase`: stamp sanity of the state. A stamp continues the run when it
  moves forward by at most ``max_gap_s``; one that goes back or jumps further is
  dropped, unless ``confirm`` consecutive stamps agree on the new time base (a
  restarted plant, a device that resumed after an outage): then the run starts
  again on it. A single stray stamp never resets a run, and a second plant whose
  stamps interleave with the first one's never establishes its own.
- :class:`LockstepStamps`: the stamp of a lockstep plant's next state (the reference
  generator's look-ahead).
- :class:`StepPairing`: pairs each state with its input, lockstep or realtime.
- :class:`PairedController`: the input side the two controller nodes share.
"""

import math
import time

__all__ = ['TimeBase', 'LockstepStamps', 'StepPairing', 'PairedController']


class TimeBase:
    """Which state stamps belong to the run (see the module docstring).

    ``check(t)`` returns ``'first'`` (the first stamp), ``'next'`` (forward within
    ``max_gap_s``), ``'repeat'`` (the last stamp again), ``'new_base'`` (the
    ``confirm``-th consecutive stamp of a new time base: adopted), or ``'back'`` /
    ``'jump'`` (dropped: behind the run, or too far ahead of it). Consecutive means
    each one after the other, with no stamp of the run in between, by at most
    ``CANDIDATE_PERIODS`` sample periods (the smallest step the run has shown): copies of
    one stamp confirm nothing, and neither do stray stamps scattered at random (a
    restarted lockstep plant whose first state goes unanswered steps on after its
    handshake timeout, and its next states make the new base).
    """

    CANDIDATE_PERIODS = 5

    def __init__(self, max_gap_s, confirm=3):
        self.max_gap_s = float(max_gap_s)
        self.confirm = int(confirm)
        self.last = None
        self.period = math.inf       # the smallest forward step of the run so far, s
        self.candidate = []
        self.dropped = 0
        self.new_bases = 0

    def check(self, t):
        last = self.last
        if last is None:
            self.last = t
            return 'first'
        if t == last:
            return 'repeat'
        if last < t <= last + self.max_gap_s:
            self.period = min(self.period, t - last)
            self.last = t
            self.candidate = []
            return 'next'
        cand = self.candidate
        step = min(self.max_gap_s, self.CANDIDATE_PERIODS * self.period)
        if cand and cand[-1] < t <= cand[-1] + step:
            cand.append(t)
        elif not (cand and t == cand[-1]):
            self.candidate = cand = [t]
        if len(cand) >= self.confirm:
            self.last = t
            self.candidate = []
            self.new_bases += 1
            return 'new_base'
        self.dropped += 1
        return 'back' if t < last else 'jump'

    def ahead(self, t):
        """Whether an input stamped ``t`` is implausibly far ahead of the run's state."""
        return self.last is not None and t > self.last + self.max_gap_s


class LockstepStamps:
    """The stamp of a lockstep plant's next state: plant_sim stamps state k with k * dt
    (core.plant), so its second state (k = 1) is dt itself.

    ``next(t)`` returns t_(k+1) for a state t = k * dt of the run, or None: before the
    second state, for a run whose first stamp is not 0 (a time base this rule does not
    know), or for a stamp off the grid.
    """

    def __init__(self):
        self.reset()

    def reset(self):
        self.first = None
        self.dt = None

    def next(self, t):
        dt = self.dt
        if dt is None:
            if self.first is None:
                self.first = t
                return None
            if t == self.first:
                return None
            if self.first != 0.0 or t <= 0.0:
                self.dt = dt = math.nan           # not a run this rule knows: never ahead
            else:
                self.dt = dt = t
        if not dt > 0.0:
            return None
        k = round(t / dt)
        if k * dt != t:
            return None
        return (k + 1) * dt


class StepPairing:
    """Which state sample a controller computes with which input, and when.

    Shared by the force and MRAC controllers: both compute one step per state
    sample (t, ...) with an input stamped t (lockstep) or their latest input
    (realtime). The node gives two hooks:

    - ``compute(state, inp)``: the step; returns True when it published (a step
      refused for a non-finite output is not served: a repeat of its stamp is then
      computed again rather than answered from the cache);
    - ``repeat()``: answer a repeated stamp of the step just served (the lockstep
      plant re-offers a state while it waits) with the cached output.

    Lockstep: step k is computed as soon as both state_k and the input stamped t_k
    are here, whichever comes second, so a lockstep run equals the offline one. The
    inputs are held by stamp (the newest ``KEPT`` of them), so an input published
    ahead of its state (the reference generator's look-ahead, docs/timing.md) waits
    for it, even when it overtakes the state before. If state_(k+1) arrives while
    step k still waits for its input (an upstream node late or gone), step k is
    served late with the newest input stamped at or before t_k (else the latest;
    counted in ``late``), so the output keeps following the last input. A repeated
    stamp changes nothing while its step waits: no step is computed twice, or early.

    Realtime: every state is computed at once with the latest input, so the
    state-to-output path is a single hop; only the first state waits for a first
    input. The stamps a pairing sees are those the node's :class:`TimeBase` let
    through; ``reset()`` forgets the run (a new time base).
    """

    #: lockstep: how many inputs are held by stamp (a look-ahead puts one ahead of its state)
    KEPT = 4

    def __init__(self, realtime, compute, repeat):
        self.realtime = bool(realtime)
        self._compute = compute
        self._repeat = repeat
        self.pending = None          # the latest state, not yet served
        self.latest = None           # the latest input
        self.inputs = {}             # lockstep: stamp -> input, the newest KEPT stamps
        self.served_t = -math.inf    # t of the last step served
        self.late = self.repeats = 0

    @property
    def waiting(self):
        """A state is here and its step waits for its input."""
        return self.pending is not None

    def last_t(self, default=0.0):
        """t of the last step served, ``default`` before the first."""
        return self.served_t if math.isfinite(self.served_t) else default

    def reset(self):
        """A new time base: no step is pending or served, no input is held."""
        self.served_t = -math.inf
        self.pending = None
        self.latest = None
        self.inputs = {}

    def on_state(self, state):
        t = state[0]
        if t == self.served_t:
            self.repeats += 1
            self._repeat()
            return
        if self.realtime:
            if self.latest is not None:
                self._serve(state, self.latest)
            else:
                self.pending = state
            return
        if self.pending is not None and self.pending[0] < t and self.latest is not None:
            self.late += 1
            self._serve(self.pending, self._newest_by(self.pending[0]))
        self.pending = state
        inp = self.inputs.get(t)
        if inp is not None:
            self._serve(state, inp)

    def on_input(self, inp):
        if self.realtime:
            self.latest = inp
            if self.pending is not None:
                self._serve(self.pending, inp)
            return
        t = inp[0]
        if self.latest is None or t >= self.latest[0]:
            self.latest = inp
        inputs = self.inputs
        inputs[t] = inp
        if len(inputs) > self.KEPT:
            del inputs[min(inputs)]
        if self.pending is not None and self.pending[0] == t:
            self._serve(self.pending, inp)

    def _newest_by(self, t):
        """The newest input stamped at or before ``t``, else the latest one."""
        stamps = [s for s in self.inputs if s <= t]
        return self.inputs[max(stamps)] if stamps else self.latest

    def _serve(self, state, inp):
        self.pending = None
        if self._compute(state, inp):
            t = self.served_t = state[0]
            inputs = self.inputs
            if inputs:                   # those of served steps are done with
                for stamp in [s for s in inputs if s < t]:
                    del inputs[stamp]


class PairedController:
    """The input side the two controller nodes share (a mixin for an rclpy Node).

    The node sets, in ``__init__``: ``pairing`` (a :class:`StepPairing` with the hooks
    ``_compute`` and ``_repeat``), ``time_base`` (a :class:`TimeBase`), ``state_in``
    and ``input_in`` (``io.InputCheck``), ``diag`` (``diagnostics.Diagnostics``),
    ``out`` (the publisher the plant waits for), ``cached`` (its last values),
    ``nonfinite`` (a counter) and ``warn`` (``io.Throttled``), and defines
    ``_compute(state, inp)`` (which returns ``self._refuse(t, why)`` for a step it
    does not publish) and ``_new_base(t)``. It subscribes ``_on_state`` and
    ``_on_input``. ``state_wall`` and ``stale`` feed the node's watchdog.
    """

    #: appended to the log line when the state comes back after a stall
    RECOVERY = ''

    @property
    def realtime(self):
        """Realtime timing (each state at once with the latest input); False: lockstep."""
        return self.pairing.realtime

    @realtime.setter
    def realtime(self, on):
        self.pairing.realtime = bool(on)

    def _on_state(self, msg):
        state = self.state_in(msg)
        if state is None:
            self.diag.mark()
            return
        t = state[0]
        verdict = self.time_base.check(t)
        if verdict in ('back', 'jump'):
            self.diag.mark()
            self.warn.warning('state_stamp', f'state stamped t = {t:.6f} s dropped: it does not continue '
                              f'the run at t = {self.time_base.last:.6f} s '
                              f"({'back in time' if verdict == 'back' else 'too far ahead'}; "
                              f'{self.time_base.confirm} consecutive stamps make a new time base)')
            return
        self.state_wall = time.monotonic()
        if self.stale:
            self.stale = False
            self.diag.mark()
            self.get_logger().info(f'state back at t = {t:.6f} s{self.RECOVERY}')
        if verdict == 'new_base':
            self.warn.warning('new_base', f'new time base from t = {t:.6f} s (a restarted plant or '
                              'device): the controller takes the axis over again, learnt '
                              'estimates kept')
            self.pairing.reset()
            self.cached = None
            self._new_base(t)
        self.pairing.on_state(state)

    def _on_input(self, msg):
        inp = self.input_in(msg)
        if inp is None:
            self.diag.mark()
            return
        latest = self.pairing.latest
        older = latest is not None and inp[0] < latest[0]
        if older and not self.realtime and inp[0] <= self.pairing.served_t:
            return      # lockstep: the input of a step already served, sent again
        if self.time_base.ahead(inp[0]) or (older and self.realtime):
            # too far ahead of the state, or older than the input already held (out of order:
            # realtime would compute the next state with it)
            self.input_ahead += 1
            self.diag.mark()
            self.warn.warning('input_stamp', f'{self.input_in.topic} stamped t = {inp[0]:.6f} s '
                              'dropped: ' + ('older than the one already held' if latest is not None
                                             and older else
                                             f'ahead of the newest state (t = {self.time_base.last:.6f} s) '
                                             'by more than max_time_gap_s'))
            return
        self.input_wall = time.monotonic()
        self.pairing.on_input(inp)

    def _repeat(self):
        self.out.publish(self.cached)

    def _refuse(self, t, why):
        """A step not published (non-finite input or output): counted in ``nonfinite``."""
        self.nonfinite += 1
        self.diag.mark()
        self.warn.warning('refused', f'step at t = {t:.6f} s not published: {why} '
                          f'({self.nonfinite} so far)')
        return False

