"""Real-time statistics of the plant: freshness of the applied control, latency, jitter.

Pure Python (no rclpy): the plant node feeds it wall times; tests feed it synthetic ones.

Definitions (step k covers [t_k, t_{k+1}]):

* the control applied over step k is *fresh* when it was computed from the state of t_k
  (its stamp is t_k), *stale* otherwise (older, or none yet);
* latency = wall time from publishing x(t_k) to receiving the /control stamped t_k;
* period jitter = |actual time between two plant ticks − dt|;
* an overrun is a tick that came so late that one or more whole periods were skipped
  (their steps are integrated, but their states are never published).
"""

import numpy as np

__all__ = ['RealtimeStats', 'TIMING_NAMES']

#: Labels of the live /plant/timing message, in order.
TIMING_NAMES = ('steps', 'fresh_control_ratio', 'stale_steps', 'latency_p50_us',
                'latency_p99_us', 'latency_max_us', 'jitter_p99_us', 'overruns')


class RealtimeStats:
    """Accumulate the real-time statistics of one run.

    Parameters
    ----------
    period_s : float
        Nominal step period dt [s].
    """

    def __init__(self, period_s):
        self.period_s = period_s
        self._published = {}
        self.latencies = []
        self.fresh = 0
        self.stale = 0
        self.overruns = 0
        self.last_fresh = None  # k of the last step applied with its own control
        self._ticks = []
        self._live_from = (0, 0)  # (latency index, tick index) where the live window starts

    def state_published(self, k, wall):
        """x(t_k) left the plant at ``wall`` [s]."""
        self._published[k] = wall

    def control_received(self, k, wall):
        """The /control stamped t_k arrived at ``wall`` [s]; returns its latency or None."""
        sent = self._published.pop(k, None)
        if sent is None:
            return None
        latency = wall - sent
        self.latencies.append(latency)
        for old in [j for j in self._published if j < k]:
            del self._published[old]  # never answered: counted as stale where applied
        return latency

    def step_applied(self, k, control_k):
        """Step k was integrated with the control stamped t_{control_k} (None: no control)."""
        if control_k == k:
            self.fresh += 1
            self.last_fresh = k
        else:
            self.stale += 1

    def tick(self, wall, skipped=0):
        """A plant tick at ``wall`` [s] that skipped ``skipped`` whole periods."""
        self._ticks.append(wall)
        self.overruns += skipped

    @property
    def steps(self):
        """Steps integrated so far."""
        return self.fresh + self.stale

    def summary(self):
        """The statistics of the whole run as a dict (latencies and jitter in µs)."""
        return self._summary(self.latencies, self._ticks)

    def live_summary(self):
        """As :meth:`summary`, but latency and jitter over the samples since the previous
        call only, so a call costs the same at any run length (the counts are the run's)."""
        latency_from, tick_from = self._live_from
        self._live_from = (len(self.latencies), max(len(self._ticks) - 1, 0))
        return self._summary(self.latencies[latency_from:], self._ticks[tick_from:])

    def brief(self):
        """The run's statistics so far in one short line (for a fault line)."""
        s = self.summary()
        return (f"{s['steps']} steps, fresh {100 * s['fresh_control_ratio']:.1f} %, "
                f"latency p50 {s['latency_p50_us']:.0f} us, p99 {s['latency_p99_us']:.0f} us, "
                f"max {s['latency_max_us']:.0f} us, overruns {s['overruns']}")

    def _summary(self, latencies, ticks):
        latencies = np.asarray(latencies) * 1e6
        periods = np.diff(np.asarray(ticks))
        jitter = np.abs(periods - self.period_s) * 1e6

        def percentile(values, q):
            return float(np.percentile(values, q)) if values.size else float('nan')
        return {
            'steps': self.steps,
            'fresh_control_ratio': self.fresh / self.steps if self.steps else float('nan'),
            'stale_steps': self.stale,
            'latency_p50_us': percentile(latencies, 50),
            'latency_p99_us': percentile(latencies, 99),
            'latency_max_us': float(latencies.max()) if latencies.size else float('nan'),
            'jitter_p99_us': percentile(jitter, 99),
            'overruns': self.overruns,
        }
