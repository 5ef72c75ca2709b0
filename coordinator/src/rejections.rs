//! Rejections in the log, rate-limited: a flood of bad payloads must not fill the disk
//! (measured before: 100,000 fuzzed payloads wrote 22 MB of WARN lines). Every rejection
//! is still counted (`rejected_total` in the status) and published on the rejection key;
//! the log gets the first rejection of each reason in an interval in full, and at the end
//! of an interval with rejections one line with the counts by reason.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use ntm_wire::{RejectReason, Rejection};

/// The interval of the summary lines.
pub const LOG_INTERVAL: Duration = Duration::from_secs(10);

/// What the log has said in the current interval.
#[derive(Debug)]
pub struct RejectionLog {
    /// When the current interval began (wall).
    since: Instant,
    /// Rejections in the current interval, by reason (sorted, for a stable line).
    counts: BTreeMap<RejectReason, u64>,
}

impl RejectionLog {
    /// An empty log whose first interval begins at `now`.
    pub fn new(now: Instant) -> Self {
        Self { since: now, counts: BTreeMap::new() }
    }

    /// Counts `rejection` at `now`; logs it in full (and returns `true`) when it is the
    /// first of its reason in the interval.
    pub fn record(&mut self, rejection: &Rejection, now: Instant) -> bool {
        self.flush_if_due(now);
        let count = self.counts.entry(rejection.reason).or_default();
        *count += 1;
        let first = *count == 1;
        if first {
            tracing::warn!(key = %rejection.key, reason = ?rejection.reason, "rejected: {}", rejection.detail);
        }
        first
    }

    /// Ends the interval if [`LOG_INTERVAL`] has passed by `now`: one line with its counts
    /// (none if it had no rejection). Returns the counts it logged.
    pub fn flush_if_due(&mut self, now: Instant) -> Option<BTreeMap<RejectReason, u64>> {
        if now.saturating_duration_since(self.since) < LOG_INTERVAL {
            return None;
        }
        self.since = now;
        let counts = std::mem::take(&mut self.counts);
        if counts.is_empty() {
            return None;
        }
        let total: u64 = counts.values().sum();
        tracing::warn!(
            total,
            ?counts,
            "rejections in the last {LOG_INTERVAL:?} (the first of each reason logged above)"
        );
        Some(counts)
    }
}
