"""The rig loop's timing statistics: command ages and latencies, overruns, the step profile.

Pure (numpy, no rclpy). :class:`RigStats` is told what the loop does on each sample (y[k]
published, a command stamped k taken, the record of sample k applied) and sums it up in
:meth:`RigStats.summary`, the timing part of the rig's status (``docs/timing.md``).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np

__all__ = ['RigStats', 'Series', 'PENDING_MAX']

#: Publication times and latencies kept at most for samples whose command or applied record
#: has not come (commands that never came, future stamps); older ones are dropped.
PENDING_MAX = 4096


class Series:
    """A growing numpy series (amortised doubling): the status reads it without a list copy.

    The status reads every latency and command age of the run, twice a second, in the tick;
    a list would be converted to an array each time.
    """

    __slots__ = ('_buf', '_n')

    def __init__(self, dtype: Any) -> None:
        self._buf = np.empty(1024, dtype=dtype)
        self._n = 0

    def reserve(self, n: int) -> None:
        """Hold ``n`` values without growing, every page touched now (not in a tick)."""
        if n > self._buf.size:
            buf = np.zeros(n, dtype=self._buf.dtype)
            buf[:] = 0                              # fault the pages in before sample 0
            buf[:self._n] = self._buf[:self._n]
            self._buf = buf

    def append(self, value: float) -> None:
        """Append one value."""
        if self._n == self._buf.size:
            self._buf = np.concatenate([self._buf, np.empty_like(self._buf)])
        self._buf[self._n] = value
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def since(self, start: int) -> np.ndarray:
        """Return a view of the values from index ``start`` on."""
        return self._buf[start:self._n]


class RigStats:
    """Timing statistics of one rig run.

    Parameters
    ----------
    lockstep : bool
        The run's timing is lock-step (the step profile is kept, latencies are not applied).
    warmup_samples : int
        Real time: the samples run lock-step first (not counted in ``steps_per_s``).
    clock : callable
        Wall clock, s (the loop's).
    """

    def __init__(self, lockstep: bool, warmup_samples: int,
                 clock: Callable[[], float]) -> None:
        self.lockstep = lockstep
        self.warmup_samples = warmup_samples
        self._wall = clock
        self.latency_s = Series(np.float64)     # sample-to-command latencies received
        self.ages = Series(np.int64)            # age of the applied command, per sample
        self.t_pub: Dict[int, float] = {}       # k -> wall time y[k] was published
        self.lat_of_k: Dict[int, float] = {}    # k -> latency of the command stamped k
        #: Lock-step time per step, s summed: publish y and /clock, wait for the command
        #: (k >= 1), apply (safety and RIG_APPLIED), backend step and limit check.
        self.step_s = [0.0, 0.0, 0.0, 0.0]
        #: Wall time the rate ``steps_per_s`` counts from (None before the run).
        self.t_run0: Optional[float] = None
        self._from: Tuple[int, int] = (0, 0)    # real time: ages, latencies from the warm-up's end

    def reserve(self, n_samples: int) -> None:
        """Allocate the series of a run of ``n_samples`` now, not in a tick."""
        self.latency_s.reserve(n_samples + 1)
        self.ages.reserve(n_samples + 1)

    def published(self, k: int, t: float) -> None:
        """Note that y[k] is published at wall time ``t`` (its command's latency is from it)."""
        t_pub = self.t_pub
        t_pub[k] = t
        if len(t_pub) > PENDING_MAX:                     # commands that never came
            for old in sorted(t_pub)[:PENDING_MAX // 2]:
                del t_pub[old]

    def command_in(self, k: int, t: float) -> None:
        """Note that the command stamped ``k`` was taken at wall time ``t``."""
        t_pub = self.t_pub.pop(k, None)
        if t_pub is not None:
            lat = t - t_pub
            self.latency_s.append(lat)
            self.lat_of_k[k] = lat

    def applied(self, k: int, cmd_stamp: Optional[int], lockstep: bool) -> Tuple[int, float]:
        """Note that sample ``k`` was stepped with the command stamped ``cmd_stamp``.

        Returns
        -------
        age : int
            ``k - cmd_stamp`` samples, -1 before any command.
        latency_s : float
            Sample-to-command latency of the command stamped k; NaN if none or ``lockstep``
            (a wall-clock fact of no meaning for the sample).
        """
        age = -1 if cmd_stamp is None else k - cmd_stamp
        lat = self.lat_of_k.pop(k, math.nan)
        if lockstep:
            lat = math.nan
        self.ages.append(age)
        if len(self.lat_of_k) > PENDING_MAX:
            self.lat_of_k.clear()
        return age, lat

    def forget_publication(self, k: int) -> None:
        """Forget when y[k] was published (it is published again after a reset)."""
        self.t_pub.pop(k, None)

    def begin_realtime(self) -> None:
        """Count ages, latencies and the rate from now on (the wall-clock tick starts)."""
        self._from = (len(self.ages), len(self.latency_s))
        self.t_run0 = self._wall()

    def summary(self, k: int, overruns: int) -> Dict[str, Any]:
        """Return the timing statistics at sample ``k``, with ``overruns`` late steps.

        Keys: ``latency_n``, ``overruns``, ``ticks``; with latencies ``latency_p50_ms``,
        ``latency_p99_ms``, ``latency_max_ms``; with commands ``share_age_ge_1``,
        ``share_age_ge_2``, ``max_age_samples``; from sample 2 ``steps_per_s`` and, lock-step,
        ``step_publish_us``, ``step_wait_command_us``, ``step_apply_us``, ``step_backend_us``.
        """
        i_age, i_lat = self._from
        lat = self.latency_s.since(i_lat)
        ages = self.ages.since(i_age)
        valid = ages[ages >= 0] if ages.size else ages
        out: Dict[str, Any] = {'latency_n': int(lat.size), 'overruns': overruns,
                               'ticks': int(ages.size)}
        if lat.size:
            p50, p99 = np.percentile(lat, (50, 99))         # one partition for both
            out.update(latency_p50_ms=float(p50 * 1e3), latency_p99_ms=float(p99 * 1e3),
                       latency_max_ms=float(lat.max() * 1e3))
        if valid.size:
            out.update(share_age_ge_1=float(np.mean(valid >= 1)),
                       share_age_ge_2=float(np.mean(valid >= 2)),
                       max_age_samples=int(valid.max()))
        if self.t_run0 is not None and k > 1:
            k0 = 1 if self.lockstep else self.warmup_samples
            out['steps_per_s'] = (k - k0) / max(self._wall() - self.t_run0, 1e-9)
        if self.lockstep and k > 1:
            n = k - 1
            p = self.step_s
            out.update(step_publish_us=p[0] / n * 1e6, step_wait_command_us=p[1] / n * 1e6,
                       step_apply_us=p[2] / n * 1e6, step_backend_us=p[3] / n * 1e6)
        return out
