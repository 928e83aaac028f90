//! Per-tick timing: compute time of each tick (state received → command sent) in a
//! fixed-size histogram, deadline misses, and the time between robot states.
//!
//! The histogram has [`TIMING_BINS`] bins of [`TIMING_BIN_S`] (1 µs, so up to 20 ms; longer
//! ticks land in the last bin and are counted exactly in `max_s`). Recording never
//! allocates: the bins are allocated once in [`TickTiming::new`]. Quantiles are the upper
//! edge of the bin holding them (1 µs resolution).

use serde::{Deserialize, Serialize};

/// Width of one histogram bin (s).
pub const TIMING_BIN_S: f64 = 1e-6;
/// Number of histogram bins (covers 0..20 ms).
pub const TIMING_BINS: usize = 20_000;

/// Timing summary.
#[derive(Copy, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimingSummary {
    /// Ticks measured.
    pub ticks: u64,
    /// Median compute time (s).
    pub median_s: f64,
    /// 99th percentile compute time (s).
    pub p99_s: f64,
    /// Longest compute time (s).
    pub max_s: f64,
    /// Mean compute time (s).
    pub mean_s: f64,
    /// Ticks whose compute time exceeded the deadline.
    pub deadline_misses: u64,
    /// Largest time between two consecutive ticks' starts (s).
    pub max_period_s: f64,
}

/// Tick time recorder.
#[derive(Clone, Debug)]
pub struct TickTiming {
    bins: Vec<u64>,
    ticks: u64,
    sum_s: f64,
    max_s: f64,
    deadline_misses: u64,
    last_start_s: Option<f64>,
    max_period_s: f64,
}

impl Default for TickTiming {
    fn default() -> Self {
        Self::new()
    }
}

impl TickTiming {
    /// An empty recorder (allocates its bins once).
    pub fn new() -> Self {
        Self {
            bins: vec![0; TIMING_BINS],
            ticks: 0,
            sum_s: 0.0,
            max_s: 0.0,
            deadline_misses: 0,
            last_start_s: None,
            max_period_s: 0.0,
        }
    }

    /// Record one tick that started at `start_s` (any monotonic clock) and took
    /// `compute_s`; returns whether it missed `deadline_s`.
    pub fn record(&mut self, start_s: f64, compute_s: f64, deadline_s: f64) -> bool {
        let c = if compute_s.is_finite() {
            compute_s.max(0.0)
        } else {
            0.0
        };
        let bin = ((c / TIMING_BIN_S) as usize).min(TIMING_BINS - 1);
        if let Some(b) = self.bins.get_mut(bin) {
            *b += 1;
        }
        self.ticks += 1;
        self.sum_s += c;
        self.max_s = self.max_s.max(c);
        if let Some(prev) = self.last_start_s {
            self.max_period_s = self.max_period_s.max(start_s - prev);
        }
        self.last_start_s = Some(start_s);
        let missed = c > deadline_s;
        if missed {
            self.deadline_misses += 1;
        }
        missed
    }

    /// Deadline misses so far.
    pub fn deadline_misses(&self) -> u64 {
        self.deadline_misses
    }

    /// Ticks recorded.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    fn quantile_s(&self, q: f64) -> f64 {
        if self.ticks == 0 {
            return 0.0;
        }
        let rank = ((q * self.ticks as f64).ceil() as u64).clamp(1, self.ticks);
        let mut seen = 0;
        for (i, n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return ((i + 1) as f64 * TIMING_BIN_S).min(self.max_s.max(TIMING_BIN_S));
            }
        }
        self.max_s
    }

    /// Summary so far.
    pub fn summary(&self) -> TimingSummary {
        TimingSummary {
            ticks: self.ticks,
            median_s: self.quantile_s(0.5),
            p99_s: self.quantile_s(0.99),
            max_s: self.max_s,
            mean_s: if self.ticks > 0 {
                self.sum_s / self.ticks as f64
            } else {
                0.0
            },
            deadline_misses: self.deadline_misses,
            max_period_s: self.max_period_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_and_misses() {
        let mut t = TickTiming::new();
        for i in 0..100 {
            // 1..=100 µs
            let c = (i + 1) as f64 * 1e-6 - 0.5e-6;
            assert!(!t.record(i as f64 * 0.012, c, 1e-3));
        }
        assert!(t.record(1.2, 0.05, 1e-3));
        let s = t.summary();
        assert_eq!(s.ticks, 101);
        assert_eq!(s.deadline_misses, 1);
        assert!((s.median_s - 51e-6).abs() < 1.5e-6, "{s:?}");
        assert!((s.p99_s - 100e-6).abs() < 1.5e-6, "{s:?}");
        assert_eq!(s.max_s, 0.05);
        assert!((s.max_period_s - 0.012).abs() < 1e-9, "{s:?}");
    }
}
