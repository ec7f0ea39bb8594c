//! Timing of the control loop: a monotonic clock with UNIX-epoch stamps, an absolute-deadline
//! ticker (deadline k = start + k·period, so errors never accumulate) and jitter statistics.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Monotonic time as u64 nanoseconds since the UNIX epoch: the wall clock read once at
/// creation plus the monotonic time elapsed since, so stamps never go backwards.
#[derive(Clone, Copy, Debug)]
pub struct Clock {
    origin: Instant,
    origin_unix_ns: u64,
}

impl Default for Clock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock {
    /// A clock anchored at the current wall-clock time.
    pub fn new() -> Self {
        let unix = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        Self {
            origin: Instant::now(),
            origin_unix_ns: unix,
        }
    }

    /// Stamp of `t` in nanoseconds.
    pub fn stamp(&self, t: Instant) -> u64 {
        self.origin_unix_ns + t.saturating_duration_since(self.origin).as_nanos() as u64
    }

    /// Stamp of now.
    pub fn now_ns(&self) -> u64 {
        self.stamp(Instant::now())
    }

    /// The stamp of the clock's origin.
    pub fn origin_ns(&self) -> u64 {
        self.origin_unix_ns
    }
}

/// How the control loop is paced.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pacing {
    /// Wall-clock pacing at the control rate (teleoperation, real robots). The default.
    RealTime,
    /// Simulation only: no sleeping; stamps advance by exactly one period per tick (simulated
    /// time), and cameras render in lockstep with the ticks they are due on.
    Simulated,
}

/// Timing of one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickTiming {
    /// Tick number since the ticker started (0-based), counting skipped deadlines.
    pub index: u64,
    /// Stamp of the tick (ns): when the loop woke up (real time) or `start + index·period`.
    pub stamp_ns: u64,
    /// Measured time since the previous tick (s); the period for the first tick.
    pub period_s: f64,
    /// How late the loop woke up after its deadline (s, ≥ 0).
    pub lateness_s: f64,
}

/// Absolute-deadline ticker.
#[derive(Debug)]
pub struct Ticker {
    clock: Clock,
    pacing: Pacing,
    period: Duration,
    start: Instant,
    next: u64,
    last_stamp: Option<u64>,
    /// Deadlines skipped because the loop overran by more than a period.
    pub skipped: u64,
}

impl Ticker {
    /// A ticker at `hz` whose first deadline is now.
    pub fn new(clock: Clock, hz: f64, pacing: Pacing) -> Self {
        Self {
            clock,
            pacing,
            period: Duration::from_secs_f64(1.0 / hz),
            start: Instant::now(),
            next: 0,
            last_stamp: None,
            skipped: 0,
        }
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// Waits for the next deadline and returns the tick's timing. A loop that is more than a
    /// whole period late skips the missed deadlines (counted in [`Ticker::skipped`]) instead
    /// of firing a burst.
    pub fn wait(&mut self) -> TickTiming {
        let period_ns = self.period.as_nanos() as u64;
        let (index, stamp_ns, lateness_s) = match self.pacing {
            Pacing::Simulated => {
                let stamp = self.clock.stamp(self.start) + self.next * period_ns;
                (self.next, stamp, 0.0)
            }
            Pacing::RealTime => {
                let deadline = self.start + self.period * self.next as u32;
                let now = Instant::now();
                if now < deadline {
                    std::thread::sleep(deadline - now);
                } else {
                    let behind = (now - deadline).as_nanos() as u64 / period_ns;
                    if behind >= 1 {
                        self.skipped += behind;
                        self.next += behind;
                    }
                }
                let deadline = self.start + self.period * self.next as u32;
                let woke = Instant::now();
                let late = woke.saturating_duration_since(deadline).as_secs_f64();
                (self.next, self.clock.stamp(woke), late)
            }
        };
        self.next += 1;
        let period_s = match self.last_stamp {
            Some(prev) => stamp_ns.saturating_sub(prev) as f64 / 1e9,
            None => self.period.as_secs_f64(),
        };
        self.last_stamp = Some(stamp_ns);
        TickTiming {
            index,
            stamp_ns,
            period_s,
            lateness_s,
        }
    }
}

/// Jitter of measured periods against the target: |period − target| per tick.
#[derive(Clone, Debug, Default)]
pub struct JitterStats {
    target_s: f64,
    jitter_s: Vec<f64>,
}

impl JitterStats {
    /// Empty statistics for a loop at `hz`.
    pub fn new(hz: f64) -> Self {
        Self {
            target_s: 1.0 / hz,
            jitter_s: Vec::new(),
        }
    }

    /// Adds one measured period (s).
    pub fn push(&mut self, period_s: f64) {
        self.jitter_s.push((period_s - self.target_s).abs());
    }

    /// Number of periods measured.
    pub fn len(&self) -> usize {
        self.jitter_s.len()
    }

    /// Whether nothing was measured.
    pub fn is_empty(&self) -> bool {
        self.jitter_s.is_empty()
    }

    /// Jitter quantile `q` in 0…1 (s), 0 when empty.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.jitter_s.is_empty() {
            return 0.0;
        }
        let mut v = self.jitter_s.clone();
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    }

    /// Largest jitter (s).
    pub fn worst(&self) -> f64 {
        self.jitter_s.iter().copied().fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulated_ticks_advance_exactly_one_period() {
        let mut t = Ticker::new(Clock::new(), 50.0, Pacing::Simulated);
        let a = t.wait();
        let b = t.wait();
        assert_eq!(b.stamp_ns - a.stamp_ns, 20_000_000);
        assert_eq!((a.index, b.index), (0, 1));
        assert!((b.period_s - 0.02).abs() < 1e-12);
    }

    #[test]
    fn real_time_ticks_do_not_drift() {
        let mut t = Ticker::new(Clock::new(), 200.0, Pacing::RealTime);
        let first = t.wait();
        let mut last = first;
        for _ in 0..20 {
            last = t.wait();
        }
        // 20 periods of 5 ms after the first deadline, however late each wake-up was.
        let expected = 20 * 5_000_000 + (last.index - 20) * 5_000_000;
        let elapsed = last.stamp_ns - first.stamp_ns;
        assert!(elapsed + 1_000 >= expected - (first.lateness_s * 1e9) as u64);
        assert_eq!(last.index, 20 + t.skipped);
    }

    #[test]
    fn jitter_quantiles() {
        let mut j = JitterStats::new(50.0);
        for p in [0.02, 0.021, 0.019, 0.025] {
            j.push(p);
        }
        assert!((j.worst() - 0.005).abs() < 1e-12);
        assert!((j.quantile(0.0)).abs() < 1e-12);
    }
}
