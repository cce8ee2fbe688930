//! A request's deadline: when it must be answered, and the earlier instants the server answers
//! by so its own DEADLINE_EXCEEDED arrives before the transport's timer fires.

use std::time::Duration;

use tokio::time::Instant;

/// When a request must be answered.
#[derive(Debug, Clone, Copy)]
pub struct Deadline {
    pub at: Instant,
    pub budget: Duration,
}

impl Deadline {
    pub fn after(start: Instant, budget: Duration) -> Self {
        Self {
            at: start + budget,
            budget,
        }
    }

    pub fn budget_ms(&self) -> u64 {
        self.budget.as_millis().try_into().unwrap_or(u64::MAX)
    }

    /// Gives up a little before the deadline, so our DEADLINE_EXCEEDED reaches the client
    /// before the transport's own timer (tonic's grpc-timeout) cancels the call.
    pub fn reply_by(&self) -> Instant {
        // A tenth of the budget (1..=100 ms), so even a busy machine answers first.
        let margin = (self.budget / 10).clamp(Duration::from_millis(1), Duration::from_millis(100));
        self.at.checked_sub(margin).unwrap_or(self.at)
    }

    /// When the gate answers for a call whose handler has not (its message still arriving):
    /// after the handler's own reply-by time, still before the transport's timer.
    pub fn cut_off(&self) -> Instant {
        let reply_by = self.reply_by();
        reply_by + (self.at - reply_by) / 2
    }
}
